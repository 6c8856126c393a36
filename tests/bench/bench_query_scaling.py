"""Benchmark (not a test): query-by-example time as the library grows, against DTW (issue 14.2).

The bandai1 clips (``--library``; the demo library when absent) are parsed once (parse cache
in a temporary folder), then for each scale S in ``--scales`` a library of S x the clips is
made in memory: the originals plus S - 1 copies whose features carry Gaussian jitter of
``--jitter`` x each column's standard deviation (so the copies are near, not equal, and the
vocabulary and the stop list see an honest spread), and the index is fitted on it (no BVH is written): the
vocabularies are ``build.fit_library``'s on the first scale's library, and the larger ones
assign their words with them and fit ``MotionIndex`` with ``fit_library``'s very calls
(k-means fits a sample of at most ``build.max_fit_frames`` frames whatever the size, and
takes minutes per fit on this machine; ``--refit`` fits them again at every scale). Then
``--queries`` original clips query it through the public API ``motionwords eval`` uses:

- word assignment: ``build.word_counts(vocabulary, features, config)`` (the soft words of
  the three vocabularies; eval starts its clock after it, the issue's target includes it);
- scoring: ``index.score_counts(counts)`` + ``index.rank(scores, None, own clip)`` (arrays;
  ``hits_from_scores`` on a tree without ``rank``): every clip ranked, as eval does; the top 10
  (what ``motionwords query`` and a live ranking need) by ``index.rank_counts(counts, 10, own
  clip)``, which prunes on a large library with the same answer (``score_counts`` + ``rank`` on a
  tree without it); and, as its own column, scoring with a ``Hit`` built for every clip
  (``hits_from_scores``, the starting tree's only way).

A second table gives a top-10 query (words + ``rank_counts``, timed in a loop of its own, query
after query as ``motionwords query`` runs them) at each scale and its ratio to 1x: a ranking of
every clip returns one row per scoring clip (11,000 at 64x), so only the top-K query can cost
less than in proportion to the library.

Prints median and p99 of each part (wall clock, and this thread's CPU time, which other load
moves much less), the ratio of every scale to 1x, the index's memory per 1,000 library clips
(``index.nbytes``: arrays and query caches; the arrays alone where it is absent), and DTW
(dtaidistance's C ``dtw_matrix`` against the 1x library, z-scored features, band 0.1, as
``eval --baseline dtw``) on the first ``--dtw-queries`` queries. ``--profile`` prints
cProfile's top entries of the query loop at 16x (``--profile-scale``).

    python tests/bench/bench_query_scaling.py [--scales 1,4,16] [--queries 40] [--profile]
    python tests/bench/bench_query_scaling.py --scales 1,4,16,64      # the issue's full table
    python tests/bench/bench_query_scaling.py --quick                 # 1x and 16x, 20 queries: ~1.5 min

Only public names are used; where a refactor renames one (``fit_engine`` -> ``fit_library``,
the soft-words rule), the helpers below look for the new name first and the old one after,
so the same script measures the starting tree and the current one.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402

from motionwords.clients import synth  # noqa: E402
from motionwords.daemon import build  # noqa: E402
from motionwords.daemon.build import find_bvh_files, load_clips, read_labels, word_counts  # noqa: E402
from motionwords.daemon.config import load_config  # noqa: E402
from motionwords.daemon.engine.documents import make_documents  # noqa: E402
from motionwords.daemon.engine.index import MotionIndex  # noqa: E402

BANDAI = next((p for p in (Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1",
                           Path("/work/shared/data/bandai1")) if p.is_dir()),
              Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1")


def fit_library(clips, config):
    """``build.fit_library`` (``fit_engine`` before issue 13): (vocabulary, index, clip words)."""
    fit = getattr(build, "fit_library", None) or build.fit_engine  # type: ignore[attr-defined]
    return fit(clips, config)


def _weighted(vocabulary, soft_words: int) -> bool:
    """The one rule "soft words or a multi-block vocabulary" (``uses_weighted_words``, or its old inline form)."""
    rule = getattr(vocabulary, "uses_weighted_words", None)
    return bool(rule(soft_words)) if rule is not None else (soft_words > 1 or not vocabulary.is_plain)


@dataclass
class Clip:
    id: str
    label: str | None
    features: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])


def library_clips(path: Path | None, work: Path, config) -> list[Clip]:
    library = path if path is not None else BANDAI
    if not library.is_dir():
        library = work / "demo"
        synth.write_library(library, synth.library_specs(4))
    labels_csv = library / "labels.csv"
    labels = read_labels(labels_csv) if labels_csv.is_file() else None
    clips, _ = load_clips(find_bvh_files([library]), config, labels=labels, progress=None)
    print(f"library {library}: {len(clips)} clips, {sum(c.n_frames for c in clips):,} frames at {config.rate_hz:g} Hz")
    return [Clip(c.id, c.label, c.features) for c in clips]


def scaled(clips: list[Clip], scale: int, jitter: float, seed: int) -> list[Clip]:
    std = np.concatenate([c.features for c in clips]).std(axis=0)
    rng = np.random.default_rng(seed)
    out = list(clips)
    for r in range(1, scale):
        for c in clips:
            noise = rng.normal(size=c.features.shape) * (jitter * std)
            out.append(Clip(f"{c.id}~{r}", c.label, (c.features + noise).astype(np.float32)))
    return out


def fit_index(vocabulary, clips: list[Clip], config) -> MotionIndex:
    """``build.fit_library``'s index half with a given vocabulary (the same calls, same settings)."""
    documents = make_documents([c.n_frames for c in clips], config.rate_hz,
                               config.segment_window_s, config.segment_hop_s)
    index = MotionIndex(stop_share=config.stop_share, tf=config.doc_tf)
    if _weighted(vocabulary, config.soft_words):
        soft = [vocabulary.transform_soft(c.features, config.soft_words, config.soft_width) for c in clips]
        return index.fit([w for w, _ in soft], vocabulary.n_words, documents, config.rate_hz,
                         clip_weights=[q for _, q in soft])
    words = [vocabulary.vocabularies[0].transform(c.features) for c in clips]
    return index.fit(words, config.n_words, documents, config.rate_hz)


def load_vocabulary(index_dir: str | None):
    """The vocabularies of a built index of the same library (``--index``: skips the k-means), or None."""
    if not index_dir:
        return None
    import bench_ingest

    vocabulary = bench_ingest.engine_class().load(index_dir).vocabulary
    print(f"vocabularies from {index_dir} (built from the same clips with the default settings): no k-means here")
    _print_kernel(vocabulary)
    return vocabulary


def _print_kernel(vocabulary) -> None:
    """Which word-search path the fused kernel takes (``FusedKernel.folded``, one flag per run of equal-sized
    blocks: True = its own product with the bias folded in; absent on a tree before it)."""
    folded = getattr(getattr(vocabulary, "kernel", None), "folded", None)
    if folded is not None:
        print(f"word kernel: folded bias per run of equal-sized blocks {folded} (False: the plain product's columns)")


def _index_bytes(index) -> int:
    """``index.nbytes`` (arrays + query caches) when the index has it, else its own arrays' bytes."""
    nbytes = getattr(index, "nbytes", None)
    if isinstance(nbytes, int):
        return nbytes
    return sum(a.nbytes for a in vars(index).values() if isinstance(a, np.ndarray))


def ranked(index, scores, top_k: int | None, exclude: int):
    """The query's ranking: ``index.rank`` (arrays, no object per clip) when the index has it, else
    ``hits_from_scores`` (a ``Hit`` per ranked clip; the starting tree's only way)."""
    rank = getattr(index, "rank", None)
    return rank(scores, top_k, exclude) if rank is not None else index.hits_from_scores(scores, top_k, exclude)


def ranked_counts(index, counts, top_k: int | None, exclude: int):
    """The query's ranking from its word counts: ``index.rank_counts`` (pruned exact top-K since issue 14)
    when the index has it, else :func:`ranked` of ``score_counts`` (every document scored)."""
    rank_counts = getattr(index, "rank_counts", None)
    if rank_counts is not None:
        return rank_counts(counts, top_k, exclude)
    return ranked(index, index.score_counts(counts), top_k, exclude)


PARTS = ("words", "score_all", "score_top10", "hits_all")


def _time_queries(vocabulary, index, config, queries: list[Clip], repeat: int) -> dict[str, np.ndarray]:
    """us per query part, wall clock (``words`` ...) and this thread's CPU time (``cpu_words`` ...).

    Parts: word assignment; scoring with every clip ranked (:func:`ranked`) and with the top 10
    (:func:`ranked_counts`: pruned where the tree has ``rank_counts``);
    and scoring with a ``Hit`` built for every clip (``hits_from_scores``, as before ``rank``).
    The CPU time leaves out the time the thread waited for a core: on a loaded machine it stays
    nearer the quiet figure while the wall clock grows with the load.
    """
    wall: dict[str, list[float]] = {k: [] for k in PARTS}
    cpu: dict[str, list[float]] = {k: [] for k in PARTS}
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    for _ in range(repeat):
        for q, clip in enumerate(queries):
            t0, c0 = clock(), thread()
            counts = word_counts(vocabulary, clip.features, config)
            t1, c1 = clock(), thread()
            ranked(index, index.score_counts(counts), None, q)
            t2, c2 = clock(), thread()
            ranked_counts(index, counts, 10, q)
            t3, c3 = clock(), thread()
            index.hits_from_scores(index.score_counts(counts), None, q)
            t4, c4 = clock(), thread()
            ticks = ((t0, c0), (t1, c1), (t2, c2), (t3, c3), (t4, c4))
            for k, name in enumerate(PARTS):
                wall[name].append((ticks[k + 1][0] - ticks[k][0]) / 1e3)
                cpu[name].append((ticks[k + 1][1] - ticks[k][1]) / 1e3)
    return {**{n: np.array(v) for n, v in wall.items()}, **{f"cpu_{n}": np.array(v) for n, v in cpu.items()}}


def _time_top10(vocabulary, index, config, queries: list[Clip], repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """us per top-10 query (words + :func:`ranked_counts`), wall clock and thread CPU, in a loop of its own.

    What ``motionwords query`` does for each file, query after query; the per-part loop above
    interleaves every clip's full ranking, whose pass over every posting leaves the caches cold.
    """
    wall, cpu = [], []
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    for _ in range(repeat):
        for q, clip in enumerate(queries):
            t0, c0 = clock(), thread()
            ranked_counts(index, word_counts(vocabulary, clip.features, config), 10, q)
            wall.append((clock() - t0) / 1e3)
            cpu.append((thread() - c0) / 1e3)
    return np.array(wall), np.array(cpu)


def _dtw_us(clips: list[Clip], queries: list[Clip]) -> tuple[np.ndarray, np.ndarray] | None:
    """us per DTW query against every other clip: wall clock and this thread's CPU (one thread)."""
    from motionwords.daemon.engine.dtw import dtw_matrix, has_fast_dtw
    from motionwords.daemon.engine.vocabulary import MIN_STD

    if not has_fast_dtw():
        print("DTW: dtaidistance is not installed (pip install 'motionwords[dtw]'); skipped")
        return None
    frames = np.concatenate([c.features for c in clips]).astype(np.float64)
    shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), MIN_STD)
    prepared = [np.ascontiguousarray((c.features.astype(np.float64) - shift) / scale) for c in clips]
    wall, cpu = [], []
    for q in range(len(queries)):
        others = [p for i, p in enumerate(prepared) if i != q]
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        dtw_matrix([prepared[q]], 0.1, others=others)
        wall.append((time.perf_counter_ns() - t0) / 1e3)
        cpu.append((time.thread_time_ns() - c0) / 1e3)
    return np.array(wall), np.array(cpu)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", type=Path, help="folder of BVH files (default ../shared/data/bandai1)")
    parser.add_argument("--index", help="take the vocabularies from this index of --library (saves the k-means fit)")
    parser.add_argument("--scales", default="1,4,16", help="library sizes as multiples of the library")
    parser.add_argument("--queries", type=int, default=40, help="original clips that query each library")
    parser.add_argument("--repeat", type=int, default=3, help="times each query is timed")
    parser.add_argument("--dtw-queries", type=int, default=8, help="queries timed by DTW at 1x (0: skip)")
    parser.add_argument("--jitter", type=float, default=0.05, help="noise of the copies, x each column's std")
    parser.add_argument("--profile", action="store_true", help="cProfile the query loop at --profile-scale")
    parser.add_argument("--profile-scale", type=int, default=16, help="scale profiled (default 16, else the largest)")
    parser.add_argument("--refit", action="store_true",
                        help="fit the vocabularies again at every scale (fit_library; minutes per scale here)")
    parser.add_argument("--blas-threads", type=int, default=0,
                        help="limit BLAS threads (threadpoolctl; 0 = as numpy starts; 1 avoids oversubscription on "
                             "a loaded machine, which slows word assignment many times)")
    parser.add_argument("--quick", action="store_true",
                        help="scales 1,16, 20 queries timed twice, 4 DTW queries (a few minutes when loaded)")
    args = parser.parse_args(argv)
    if args.quick:
        args.scales, args.queries, args.repeat, args.dtw_queries = "1,16", 20, 2, 4
    if args.blas_threads:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(args.blas_threads):
            return _main(args)
    return _main(args)


def _main(args: argparse.Namespace) -> int:
    scales = [int(s) for s in args.scales.split(",")]
    print(machine.describe())
    with tempfile.TemporaryDirectory() as tmp:
        config = load_config(None, {"build.cache_dir": str(Path(tmp) / "cache")}).build
        base = library_clips(args.library, Path(tmp), config)
    queries = base[: args.queries]
    rows = []
    vocabulary = load_vocabulary(args.index)
    for scale in scales:
        library = scaled(base, scale, args.jitter, seed=scale)
        n_frames = sum(c.n_frames for c in library)
        rss0 = machine.rss_mb()
        t0 = time.perf_counter()
        if args.refit or vocabulary is None:
            vocabulary, index, _ = fit_library(library, config)
            _print_kernel(vocabulary)
        else:
            index = fit_index(vocabulary, library, config)
        fit_s = time.perf_counter() - t0
        rss = machine.rss_mb() - rss0
        times = _time_queries(vocabulary, index, config, queries, args.repeat)
        stats = {k: (float(np.median(v)), float(np.percentile(v, 99))) for k, v in times.items()}
        total = np.median(times["words"] + times["score_all"])
        cpu_total = float(np.median(times["cpu_words"] + times["cpu_score_all"]))
        top10_wall, top10_cpu = _time_top10(vocabulary, index, config, queries, args.repeat)
        top10, top10_p99, cpu_top10 = (float(np.median(top10_wall)), float(np.percentile(top10_wall, 99)),
                                       float(np.median(top10_cpu)))
        postings = index.docs_.shape[0]
        rows.append((scale, len(library), n_frames, index.n_docs_, postings, stats, float(total),
                     _index_bytes(index) / len(library) * 1000 / 1e6, fit_s, cpu_total, (top10, top10_p99, cpu_top10)))
        print(f"{scale:3d}x: {len(library):,} clips, {n_frames:,} frames, {index.n_docs_:,} docs, "
              f"{postings:,} postings, {int(index.stop_.sum())} stop words; fit {fit_s:.1f} s (RSS +{rss:.0f} MB, "
              f"{machine.rss_mb():.0f} MB in all); query p50 "
              f"words {stats['words'][0]:.0f} us + scoring {stats['score_all'][0]:.0f} us (top 10: "
              f"{stats['score_top10'][0]:.0f} us); thread CPU p50 words {stats['cpu_words'][0]:.0f} + scoring "
              f"{stats['cpu_score_all'][0]:.0f} us; a Hit per clip (hits_from_scores) {stats['hits_all'][0]:.0f} us",
              flush=True)
        if args.profile and scale == (args.profile_scale if args.profile_scale in scales else max(scales)):
            profiler = cProfile.Profile()
            profiler.enable()
            _time_queries(vocabulary, index, config, queries, 1)
            profiler.disable()
            print(f"\ncProfile of {len(queries)} queries at {scale}x (words + scoring, top_k None and 10), "
                  "top entries by own time:")
            pstats.Stats(profiler).sort_stats("tottime").print_stats(14)
        del index, library

    base_total, base_scoring, base_cpu = rows[0][6], rows[0][5]["score_all"][0], rows[0][9]
    base_top10, _, base_cpu_top10 = rows[0][10]
    how = "index.rank" if rows and hasattr(MotionIndex, "rank") else "hits_from_scores"
    print(f"\nscoring = score_counts + {how} (every clip ranked, or the top 10); the Hit column builds a Hit per "
          "clip (hits_from_scores)")
    print("\n| library | clips | frames | docs | postings | word assignment p50 / p99 us | "
          "scoring, all clips ranked p50 / p99 us | scoring, top 10 p50 / p99 us | "
          "scoring with a Hit per clip p50 us | "
          "words + scoring (all) p50 us, wall (thread CPU) | x the 1x time: words + scoring wall (CPU); scoring alone "
          "| index MB per 1,000 clips |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scale, n_clips, n_frames, n_docs, postings, s, total, mb, _, cpu_total, _ in rows:
        print(f"| {scale}x | {n_clips:,} | {n_frames:,} | {n_docs:,} | {postings:,} | "
              f"{s['words'][0]:.0f} / {s['words'][1]:.0f} | {s['score_all'][0]:.0f} / {s['score_all'][1]:.0f} | "
              f"{s['score_top10'][0]:.0f} / {s['score_top10'][1]:.0f} | {s['hits_all'][0]:.0f} | "
              f"{total:.0f} ({cpu_total:.0f}) | "
              f"{total / base_total:.2f} ({cpu_total / base_cpu:.2f}); {s['score_all'][0] / base_scoring:.2f} | "
              f"{mb:.2f} |")
    print("\nquery with the top 10 (what `motionwords query` and a live ranking ask; rank_counts where present),"
          " words + scoring timed together in a loop of their own:")
    print("| library | words + top-10 scoring p50 / p99 us, wall (thread CPU p50) | x the 1x time: wall (CPU) |")
    print("|---|---|---|")
    for row in rows:
        top10, top10_p99, cpu_top10 = row[10]
        print(f"| {row[0]}x | {top10:.0f} / {top10_p99:.0f} ({cpu_top10:.0f}) | "
              f"{top10 / base_top10:.2f} ({cpu_top10 / base_cpu_top10:.2f}) |")
    print("targets: 1x words + scoring median <= 45 us; 64x <= 4x the 1x time")
    if args.dtw_queries:
        got = _dtw_us(base, queries[: args.dtw_queries])
        if got is not None:
            dtw, dtw_cpu = got
            scoring = rows[0][5]["score_all"][0]
            print(f"DTW (dtaidistance C, band 0.1) at 1x, {dtw.size} queries against {len(base) - 1} clips: "
                  f"median {np.median(dtw) / 1e3:.1f} ms = {np.median(dtw) / base_total:,.1f}x the motion-word "
                  f"query (words + scoring, all ranked), {np.median(dtw) / scoring:,.1f}x its scoring alone "
                  f"(eval's clock); by thread CPU {np.median(dtw_cpu) / 1e3:.1f} ms = "
                  f"{np.median(dtw_cpu) / base_cpu:,.1f}x the query's CPU; target >= 1,000x")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
