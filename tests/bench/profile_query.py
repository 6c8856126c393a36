"""Profile (not a test): where one query by example spends its time, at 1x and at 64x bandai1 (issue 14).

The libraries are bench_query_scaling.py's (bandai1's clips plus jittered copies, vocabularies
fitted once on the 1x library, the index fitted at each scale with ``build.fit_library``'s
calls). One query is what ``motionwords eval`` and ``motionwords query`` do for a clip:
``build.word_counts`` (the three vocabularies' soft words) -> ``index.score_counts`` ->
``index.rank(scores, top_k, own clip)`` (``hits_from_scores`` on a tree without ``rank``), here
with ``--top-k`` None (every clip ranked, eval's way) unless given; with a ``--top-k`` the ranking is
``index.rank_counts(counts, top_k, own clip)`` (the pruned exact top-K) where the tree has it.

For each scale in ``--scales`` it prints the median time of the two halves, then:

- ``cprofile``: the ``--queries`` clips' queries ``--repeat`` times under cProfile, top
  ``--top`` functions by own time and by cumulative time, share and us per query;
- ``sample``: py-spy (``--py-spy`` or on PATH) samples this process while the same loop runs
  for ``--sample-seconds``: the same tables without cProfile's per-call inflation.

    python tests/bench/profile_query.py [--scales 1,64] [--mode cprofile,sample] [--blas-threads 1]
    python tests/bench/profile_query.py --quick       # 1x and 16x, cProfile only
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_query_scaling as bqs  # noqa: E402
import machine  # noqa: E402
import profile_live  # noqa: E402

from motionwords.daemon.build import word_counts  # noqa: E402
from motionwords.daemon.config import load_config  # noqa: E402


def _rank(index, counts, top_k, exclude):
    """Every clip ranked (``top_k`` None): dense; a ``top_k``: ``rank_counts`` (pruned) where the tree has it."""
    if top_k is None:
        return bqs.ranked(index, index.score_counts(counts), None, exclude)
    return bqs.ranked_counts(index, counts, top_k, exclude)


def _query_loop(vocabulary, index, config, queries, top_k, repeat: int) -> int:
    n = 0
    for _ in range(repeat):
        for q, clip in enumerate(queries):
            counts = word_counts(vocabulary, clip.features, config)
            _rank(index, counts, top_k, q)
            n += 1
    return n


def _halves(vocabulary, index, config, queries, top_k) -> tuple[float, float]:
    words, scoring = [], []
    for q, clip in enumerate(queries):
        t0 = time.perf_counter_ns()
        counts = word_counts(vocabulary, clip.features, config)
        t1 = time.perf_counter_ns()
        _rank(index, counts, top_k, q)
        t2 = time.perf_counter_ns()
        words.append((t1 - t0) / 1e3)
        scoring.append((t2 - t1) / 1e3)
    return float(np.median(words)), float(np.median(scoring))


def _sample(py_spy: str, seconds: float, rate: int, loop, work: Path) -> list[tuple[list[str], int]] | None:
    raw = work / "spy-query.txt"
    spy = subprocess.Popen([py_spy, "record", "--pid", str(os.getpid()), "--duration", str(int(seconds)),
                            "--rate", str(rate), "--format", "raw", "--output", str(raw), "--nonblocking"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)  # py-spy attaches
    n = 0
    t_end = time.perf_counter() + seconds + 0.5
    while spy.poll() is None and time.perf_counter() < t_end + 30:
        n += loop()
    _, err = spy.communicate(timeout=30)
    if not raw.is_file():
        print(f"  py-spy wrote nothing: {err.strip().splitlines()[-1:] if err else ''}")
        return None
    return profile_live.read_spy(raw)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", type=Path)
    parser.add_argument("--index", help="take the vocabularies from this index of --library (saves the k-means fit)")
    parser.add_argument("--scales", default="1,64")
    parser.add_argument("--queries", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--top-k", type=int, default=None, help="hits kept (default: every clip ranked, as eval)")
    parser.add_argument("--jitter", type=float, default=0.05)
    parser.add_argument("--mode", default="cprofile,sample")
    parser.add_argument("--top", type=int, default=22)
    parser.add_argument("--rate", type=int, default=500)
    parser.add_argument("--sample-seconds", type=float, default=6.0)
    parser.add_argument("--py-spy", default=shutil.which("py-spy") or "")
    parser.add_argument("--blas-threads", type=int, default=1, help="BLAS threads (threadpoolctl; 0 = numpy's own)")
    parser.add_argument("--quick", action="store_true", help="scales 1,16, 20 queries, cProfile only")
    args = parser.parse_args(argv)
    if args.quick:
        args.scales, args.queries, args.repeat, args.mode = "1,16", 20, 2, "cprofile"
    if args.blas_threads:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(args.blas_threads):
            return _main(args)
    return _main(args)


def _main(args: argparse.Namespace) -> int:
    print(machine.describe())
    modes = args.mode.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        config = load_config(None, {"build.cache_dir": str(work / "cache")}).build
        base = bqs.library_clips(args.library, work, config)
        queries = base[: args.queries]
        vocabulary = bqs.load_vocabulary(args.index)
        for scale in (int(s) for s in args.scales.split(",")):
            library = bqs.scaled(base, scale, args.jitter, seed=scale)
            if vocabulary is None:
                vocabulary, index, _ = bqs.fit_library(library, config)
            else:
                index = bqs.fit_index(vocabulary, library, config)
            del library
            _query_loop(vocabulary, index, config, queries, args.top_k, 1)  # warm
            words_us, scoring_us = _halves(vocabulary, index, config, queries, args.top_k)
            print(f"\n== {scale}x bandai1: {index.n_clips_ if hasattr(index, 'n_clips_') else '?'} clips, "
                  f"{index.n_docs_:,} docs; median per query: word assignment {words_us:.0f} us, scoring "
                  f"(score_counts + rank, top_k {args.top_k}) {scoring_us:.0f} us "
                  f"({machine.load_note()})")
            if "cprofile" in modes:
                profiler = cProfile.Profile()
                t0 = time.perf_counter()
                n = profiler.runcall(_query_loop, vocabulary, index, config, queries, args.top_k, args.repeat)
                wall = time.perf_counter() - t0
                print(f"  cProfile: {n} queries in {wall:.2f} s under the profiler")
                profile_live.print_cprofile(pstats.Stats(profiler), n, args.top, unit="query",
                                            total=wall, what="the query loop")
            if "sample" in modes:
                if not args.py_spy:
                    print("  py-spy not found (pip install py-spy, or --py-spy PATH): sampling skipped")
                    continue
                counter = [0]

                def loop(index=index) -> int:
                    n = _query_loop(vocabulary, index, config, queries, args.top_k, 1)
                    counter[0] += n
                    return n

                t0 = time.perf_counter()
                stacks = _sample(args.py_spy, args.sample_seconds, args.rate, loop, work)
                if stacks:
                    per_s = counter[0] / (time.perf_counter() - t0)
                    print(f"  py-spy: {counter[0]} queries ({per_s:.0f}/s); table in us per query at that rate")
                    profile_live.print_samples(stacks, int(round(sum(c for _, c in stacks) / args.rate * per_s)),
                                               args.rate, args.top, unit="query", within="_query_loop (")
            del index
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
