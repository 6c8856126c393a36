"""Benchmark (not a test): query-by-example time as the library grows, against DTW (issue 14.2).

The bandai1 clips (``--library``; the demo library when absent) are parsed once (parse cache
in a temporary folder), then for each scale S in ``--scales`` a library of S x the clips is
made in memory: the originals plus S - 1 copies whose features carry Gaussian jitter of
``--jitter`` x each column's standard deviation (so the copies are near, not equal, and the
vocabulary and the stop list see an honest spread), and the index is fitted on it (no BVH is written): the
vocabularies are ``build.fit_engine``'s on the first scale's library, and the larger ones
assign their words with them and fit ``MotionIndex`` with ``fit_engine``'s very calls
(k-means fits a sample of at most ``build.max_fit_frames`` frames whatever the size, and
takes minutes per fit on this machine; ``--refit`` fits them again at every scale). Then
``--queries`` original clips query it through the public API ``motionwords eval`` uses:

- word assignment: ``build.word_counts(vocabulary, features, config)`` (the soft words of
  the three vocabularies; eval starts its clock after it, the issue's target includes it);
- scoring: ``index.score_counts(counts)`` + ``index.hits_from_scores(scores, top_k, own clip)``
  with ``top_k`` None (every clip ranked, as eval does) and 10 (what a live ranking needs).

Prints median and p99 of each part, the ratio of every scale to 1x, the index's memory per
1,000 library clips (its arrays' bytes), and DTW (dtaidistance's C ``dtw_matrix`` against the
1x library, z-scored features, band 0.1, as ``eval --baseline dtw``) on the first
``--dtw-queries`` queries. ``--profile`` prints cProfile's top entries of the query loop at
16x (``--profile-scale``).

    python tests/bench/bench_query_scaling.py [--scales 1,4,16] [--queries 40] [--profile]
    python tests/bench/bench_query_scaling.py --scales 1,4,16,64      # the issue's full table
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
from motionwords.daemon.build import find_bvh_files, fit_engine, load_clips, read_labels, word_counts  # noqa: E402
from motionwords.daemon.config import load_config  # noqa: E402
from motionwords.daemon.engine.documents import make_documents  # noqa: E402
from motionwords.daemon.engine.index import MotionIndex  # noqa: E402

BANDAI = Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1"


@dataclass
class _Clip:
    id: str
    label: str | None
    features: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])


def _library(path: Path | None, work: Path, config) -> list[_Clip]:
    library = path if path is not None else BANDAI
    if not library.is_dir():
        library = work / "demo"
        synth.write_library(library, synth.library_specs(4))
    labels_csv = library / "labels.csv"
    labels = read_labels(labels_csv) if labels_csv.is_file() else None
    clips, _ = load_clips(find_bvh_files([library]), config, labels=labels, progress=None)
    print(f"library {library}: {len(clips)} clips, {sum(c.n_frames for c in clips):,} frames at {config.rate_hz:g} Hz")
    return [_Clip(c.id, c.label, c.features) for c in clips]


def _scaled(clips: list[_Clip], scale: int, jitter: float, seed: int) -> list[_Clip]:
    std = np.concatenate([c.features for c in clips]).std(axis=0)
    rng = np.random.default_rng(seed)
    out = list(clips)
    for r in range(1, scale):
        for c in clips:
            noise = rng.normal(size=c.features.shape) * (jitter * std)
            out.append(_Clip(f"{c.id}~{r}", c.label, (c.features + noise).astype(np.float32)))
    return out


def _fit_index(vocabulary, clips: list[_Clip], config) -> MotionIndex:
    """``build.fit_engine``'s index half with a given vocabulary (the same calls, same settings)."""
    documents = make_documents([c.n_frames for c in clips], config.rate_hz,
                               config.segment_window_s, config.segment_hop_s)
    index = MotionIndex(stop_share=config.stop_share, tf=config.doc_tf)
    if config.soft_words > 1 or not vocabulary.is_plain:
        soft = [vocabulary.transform_soft(c.features, config.soft_words, config.soft_width) for c in clips]
        return index.fit([w for w, _ in soft], vocabulary.n_words, documents, config.rate_hz,
                         clip_weights=[q for _, q in soft])
    words = [vocabulary.vocabularies[0].transform(c.features) for c in clips]
    return index.fit(words, config.n_words, documents, config.rate_hz)


def _index_bytes(index) -> int:
    return sum(a.nbytes for a in vars(index).values() if isinstance(a, np.ndarray))


def _time_queries(vocabulary, index, config, queries: list[_Clip], repeat: int) -> dict[str, np.ndarray]:
    words_us, all_us, top10_us = [], [], []
    for _ in range(repeat):
        for q, clip in enumerate(queries):
            t0 = time.perf_counter_ns()
            counts = word_counts(vocabulary, clip.features, config)
            t1 = time.perf_counter_ns()
            index.hits_from_scores(index.score_counts(counts), None, q)
            t2 = time.perf_counter_ns()
            index.hits_from_scores(index.score_counts(counts), 10, q)
            t3 = time.perf_counter_ns()
            words_us.append((t1 - t0) / 1e3)
            all_us.append((t2 - t1) / 1e3)
            top10_us.append((t3 - t2) / 1e3)
    return {"words": np.array(words_us), "score_all": np.array(all_us), "score_top10": np.array(top10_us)}


def _dtw_us(clips: list[_Clip], queries: list[_Clip]) -> np.ndarray | None:
    from motionwords.daemon.engine.dtw import dtw_matrix, has_fast_dtw
    from motionwords.daemon.engine.vocabulary import MIN_STD

    if not has_fast_dtw():
        print("DTW: dtaidistance is not installed (pip install 'motionwords[dtw]'); skipped")
        return None
    frames = np.concatenate([c.features for c in clips]).astype(np.float64)
    shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), MIN_STD)
    prepared = [np.ascontiguousarray((c.features.astype(np.float64) - shift) / scale) for c in clips]
    out = []
    for q in range(len(queries)):
        others = [p for i, p in enumerate(prepared) if i != q]
        t0 = time.perf_counter_ns()
        dtw_matrix([prepared[q]], 0.1, others=others)
        out.append((time.perf_counter_ns() - t0) / 1e3)
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", type=Path, help="folder of BVH files (default ../shared/data/bandai1)")
    parser.add_argument("--scales", default="1,4,16", help="library sizes as multiples of the library")
    parser.add_argument("--queries", type=int, default=40, help="original clips that query each library")
    parser.add_argument("--repeat", type=int, default=3, help="times each query is timed")
    parser.add_argument("--dtw-queries", type=int, default=8, help="queries timed by DTW at 1x (0: skip)")
    parser.add_argument("--jitter", type=float, default=0.05, help="noise of the copies, x each column's std")
    parser.add_argument("--profile", action="store_true", help="cProfile the query loop at --profile-scale")
    parser.add_argument("--profile-scale", type=int, default=16, help="scale profiled (default 16, else the largest)")
    parser.add_argument("--refit", action="store_true",
                        help="fit the vocabularies again at every scale (fit_engine; minutes per scale here)")
    parser.add_argument("--blas-threads", type=int, default=0,
                        help="limit BLAS threads (threadpoolctl; 0 = as numpy starts; 1 avoids oversubscription on "
                             "a loaded machine, which slows word assignment many times)")
    args = parser.parse_args(argv)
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
        base = _library(args.library, Path(tmp), config)
    queries = base[: args.queries]
    rows = []
    vocabulary = None
    for scale in scales:
        library = _scaled(base, scale, args.jitter, seed=scale)
        n_frames = sum(c.n_frames for c in library)
        rss0 = machine.rss_mb()
        t0 = time.perf_counter()
        if args.refit or vocabulary is None:
            vocabulary, index, _ = fit_engine(library, config)
        else:
            index = _fit_index(vocabulary, library, config)
        fit_s = time.perf_counter() - t0
        rss = machine.rss_mb() - rss0
        times = _time_queries(vocabulary, index, config, queries, args.repeat)
        stats = {k: (float(np.median(v)), float(np.percentile(v, 99))) for k, v in times.items()}
        total = np.median(times["words"] + times["score_all"])
        postings = index.docs_.shape[0]
        rows.append((scale, len(library), n_frames, index.n_docs_, postings, stats, float(total),
                     _index_bytes(index) / len(library) * 1000 / 1e6, fit_s, rss))
        print(f"{scale:3d}x: {len(library):,} clips, {n_frames:,} frames, {index.n_docs_:,} docs, "
              f"{postings:,} postings, {int(index.stop_.sum())} stop words; fit {fit_s:.1f} s; query p50 "
              f"words {stats['words'][0]:.0f} us + scoring {stats['score_all'][0]:.0f} us (top 10: "
              f"{stats['score_top10'][0]:.0f} us)", flush=True)
        if args.profile and scale == (args.profile_scale if args.profile_scale in scales else max(scales)):
            profiler = cProfile.Profile()
            profiler.enable()
            _time_queries(vocabulary, index, config, queries, 1)
            profiler.disable()
            print(f"\ncProfile of {len(queries)} queries at {scale}x (words + scoring, top_k None and 10), "
                  "top entries by own time:")
            pstats.Stats(profiler).sort_stats("tottime").print_stats(14)
        del index, library

    base_total = rows[0][6]
    print("\n| library | clips | frames | docs | postings | word assignment p50 / p99 us | "
          "scoring, all clips ranked p50 / p99 us | scoring, top 10 p50 / p99 us | words + scoring (all) p50 us | "
          "x the 1x time | index MB per 1,000 clips |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for scale, n_clips, n_frames, n_docs, postings, s, total, mb, _, _ in rows:
        print(f"| {scale}x | {n_clips:,} | {n_frames:,} | {n_docs:,} | {postings:,} | "
              f"{s['words'][0]:.0f} / {s['words'][1]:.0f} | {s['score_all'][0]:.0f} / {s['score_all'][1]:.0f} | "
              f"{s['score_top10'][0]:.0f} / {s['score_top10'][1]:.0f} | {total:.0f} | {total / base_total:.2f} | "
              f"{mb:.2f} |")
    print("targets: 1x words + scoring median <= 45 us; 64x <= 4x the 1x time")
    if args.dtw_queries:
        dtw = _dtw_us(base, queries[: args.dtw_queries])
        if dtw is not None:
            scoring = rows[0][5]["score_all"][0]
            print(f"DTW (dtaidistance C, band 0.1) at 1x, {dtw.size} queries against {len(base) - 1} clips: "
                  f"median {np.median(dtw) / 1e3:.1f} ms = {np.median(dtw) / base_total:,.1f}x the motion-word "
                  f"query (words + scoring, all ranked), {np.median(dtw) / scoring:,.1f}x its scoring alone "
                  "(eval's clock); target >= 1,000x")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
