"""Benchmark (not a test): library build time by stage, for bandai1 and its 4x and 16x copies (issue 14.3).

1. Parse + FK, one thread, bandai1 (``--library``): per file ``read_bvh`` + ``forward_kinematics``
   against the ceiling ``np.fromstring(sep=" ")`` of the same MOTION text already in memory, in
   the same run (per-file minimum of ``--rounds``), as MB/s and % of the ceiling; then the rig
   map + resampling + features (``parse_files.clip_features``) of the same clips.
2. Whole builds (``build.build_index``, the process pool of ``build.n_jobs``) for each scale in
   ``--scales``: the library's files copied S times into a temporary folder (each copy gets
   ``k`` trailing newlines so that its sha256, the parse cache's key, differs: symlinks would
   make every copy after the first a cache hit and the "cold" build a cached one), built
   cold (empty ``build.cache_dir`` in /tmp) then again with that parse cache (the fit caches
   cleared before each build, so that k-means runs every time). Each stage
   is timed: parse + features (the pool's wall time, and the workers' own seconds for parse
   and for features, summed over files: ``BuildSummary.worker_seconds``; clips whose features
   came from the cache too), the vocabularies' k-means (``build_fit.fit_vocabulary``, wall;
   and each vocabulary's ``Vocabulary.fit`` on its own thread: they run side by side), the
   library's words (``build_fit.clip_words``), the index fit (``MotionIndex.fit``), the order
   re-ranker's fit (as ``motionwords build`` does) and save, each timed by wrapping it in this
   process, where ``fit_library`` runs. ``--variant NAME:KEY=VALUE,...`` adds builds with other
   settings, each cold then cached, in the same run (e.g. the fast k-means settings).

``bench_build_trees.py`` runs the ``motionwords build`` command of two trees alternately.

Nothing is written in the project: every copy, cache and index lives in a temporary folder.

    python tests/bench/bench_build_scaling.py [--scales 1,4] [--rounds 2] [--quick]
    python tests/bench/bench_build_scaling.py --scales 1,4,16      # the issue's full table
    python tests/bench/bench_build_scaling.py --scales 1,16 \
        --variant fast:build.max_fit_frames=20000,build.kmeans_n_init=1   # today's against the fast k-means
    python tests/bench/bench_build_scaling.py --scales 16 --kmeans-caps 32000,64000,100000   # k-means CPU per cap
"""

from __future__ import annotations

import argparse
import functools
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402

from motionwords.daemon import build, build_fit, parse_files  # noqa: E402
from motionwords.daemon.config import load_config, parse_overrides  # noqa: E402
from motionwords.daemon.engine import index as index_module  # noqa: E402
from motionwords.daemon.engine import vocabulary  # noqa: E402
from motionwords.daemon.engine.order import OrderReranker  # noqa: E402
from motionwords.daemon.vocabulary_cache import FOLDER as VOCABULARY_FOLDER  # noqa: E402
from motionwords.protocol import rigs  # noqa: E402
from motionwords.protocol.bvh import read_bvh  # noqa: E402
from motionwords.protocol.kinematics import forward_kinematics  # noqa: E402

BANDAI = Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1"
#: The issue's build target: a library of this many analysis frames ...
TARGET_FRAMES = 400_000
#: ... in at most this many seconds cold, and with the parse cache.
TARGET_COLD_S, TARGET_CACHED_S = 15.0, 3.0

_timings: dict[str, list[float]] = defaultdict(list)


def _timed(name: str, fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            _timings[name].append(time.perf_counter() - t0)
    return wrapper


def _instrument() -> None:
    """Wrap the fit stages (bench only: they run in this process, inside build.fit_library)."""
    fit = vocabulary.Vocabulary.fit

    def timed_fit(self, features):  # each vocabulary on its own thread: keyed by its columns, in block order
        t0 = time.perf_counter()
        try:
            return fit(self, features)
        finally:
            _timings[f"kmeans {np.shape(features)[1]:03d}"].append(time.perf_counter() - t0)

    vocabulary.Vocabulary.fit = timed_fit
    build_fit.fit_vocabulary = _timed("vocabularies", build_fit.fit_vocabulary)
    build_fit.clip_words = _timed("words", build_fit.clip_words)
    index_module.MotionIndex.fit = _timed("index", index_module.MotionIndex.fit)
    OrderReranker.fit = _timed("order", OrderReranker.fit)
    build.save_index = _timed("save", build.save_index)


def _motion_block(data: bytes) -> bytes:
    return data[data.find(b"\n", data.find(b"Frame Time")) + 1:]


def parse_ceiling(files: list[Path], rounds: int, rate_hz: float) -> None:
    blocks = [_motion_block(f.read_bytes()) for f in files]
    mb = sum(len(b) for b in blocks) / 1e6
    best = np.full((len(files), 3), np.inf)
    n_frames = 0
    for r in range(rounds):
        for i, (path, block) in enumerate(zip(files, blocks)):
            t0 = time.perf_counter()
            np.fromstring(block, dtype=np.float64, sep=" ")
            t1 = time.perf_counter()
            motion = read_bvh(path)
            positions = forward_kinematics(motion)
            t2 = time.perf_counter()
            mapping = rigs.map_joints(motion.skeleton.names)
            canonical = rigs.to_y_up(positions[:, mapping.indices], rigs.detect_up_axis(positions[:, mapping.indices]))
            parse_files.clip_features(canonical.astype(np.float32), motion.frame_time_s, rate_hz)
            t3 = time.perf_counter()
            best[i] = np.minimum(best[i], (t1 - t0, t2 - t1, t3 - t2))
            if r == 0:
                n_frames += motion.n_frames
    ceiling, parse, features = best.sum(axis=0)
    print(f"one thread, {len(files)} files, {mb:.1f} MB of MOTION text, {n_frames:,} source frames "
          f"(per-file best of {rounds}):")
    print(f"  ceiling np.fromstring     {ceiling:6.2f} s {mb / ceiling:7.1f} MB/s")
    print(f"  read_bvh + FK             {parse:6.2f} s {mb / parse:7.1f} MB/s = {ceiling / parse:.0%} of the ceiling "
          f"({n_frames / parse:,.0f} frames/s)")
    print(f"  rig map + features        {features:6.2f} s ({n_frames / features:,.0f} source frames/s)")


def copies(files: list[Path], scale: int, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for k in range(scale):
        for f in files:
            dst = folder / f"{f.stem}~{k}.bvh"
            if k == 0:
                dst.symlink_to(f.resolve())
            else:
                dst.write_bytes(f.read_bytes() + b"\n" * k)
            out.append(dst)
    return out


def _build(paths: list[Path], work: Path, cache: Path, labels: Path | None,
           sets: dict[str, object]) -> tuple[float, dict[str, float], object]:
    _timings.clear()
    # "cached" here means the parse cache: the fit caches (vocabularies, index, order re-ranker,
    # file hashes: daemon/vocabulary_cache.py and its siblings) are cleared so every fit stage is
    # timed; bench_build_trees.py times the builds that read them back.
    shutil.rmtree(cache / VOCABULARY_FOLDER, ignore_errors=True)
    config = load_config(None, {"build.cache_dir": str(cache), **sets}).build
    t0 = time.perf_counter()
    summary = build.build_index(paths, work / "index", config, labels_csv=labels, progress=None,
                                rerank=load_config().rerank)  # as `motionwords build` does
    wall = time.perf_counter() - t0
    stages = {"parse+features": summary.seconds["parse+features"],
              "parse (workers)": summary.worker_seconds.get("parse", 0.0),
              "features (workers)": summary.worker_seconds.get("features", 0.0),
              "features cached": float(summary.n_features_cached),
              "k-means": sum(_timings["vocabularies"])}
    # Block order (all 41 columns, limbs 38, root 3): widest first.
    for i, key in enumerate(sorted((k for k in _timings if k.startswith("kmeans ")), reverse=True)):
        stages[f"k-means {i + 1}"] = sum(_timings[key])
    for name in ("words", "index", "order", "save"):
        stages[name] = sum(_timings[name])
    return wall, stages, summary


def kmeans_caps(files: list[Path], scale: int, caps: list[int]) -> int:
    """The vocabularies' k-means (``build_fit.fit_vocabulary``) on one thread, for each sample cap."""
    from threadpoolctl import threadpool_limits

    with tempfile.TemporaryDirectory(prefix="mw-caps-") as tmp:
        config = load_config(None, {"build.cache_dir": tmp}).build
        clips, _ = build.load_clips(files, config, progress=None)
    clips = clips * scale  # the k-means reads the frames only: exact copies, as the build's copies are
    n_frames = sum(c.n_frames for c in clips)
    for cap in caps:
        config = load_config(None, {"build.max_fit_frames": cap, "build.n_jobs": 1}).build
        with threadpool_limits(1):
            c0, t0 = time.process_time(), time.perf_counter()
            build_fit.fit_vocabulary(clips, config)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        print(f"{scale}x ({n_frames:,} frames), max_fit_frames {cap:,}: k-means on one thread {cpu:.1f} s CPU "
              f"({wall:.1f} s wall)", flush=True)
    print(machine.load_note() + " (at the end)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--library", type=Path, default=BANDAI, help="folder of .bvh files (default bandai1)")
    parser.add_argument("--scales", default="1,4", help="library copies to build (e.g. 1,4,16)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of the one-thread parse timing (0: skip it)")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                        help="also build with these settings (each its own cold + cached builds)")
    parser.add_argument("--no-default", action="store_true", help="build the variants only")
    parser.add_argument("--quick", action="store_true", help="bandai1 and 4 copies, one parse round")
    parser.add_argument("--kmeans-caps", default="", metavar="N,N,...",
                        help="instead of builds: CPU seconds of the vocabularies' k-means on one thread for each "
                             "build.max_fit_frames, on the largest --scales copy of the library's clips")
    args = parser.parse_args(argv)
    if args.quick:
        args.scales, args.rounds = "1,4", 1
    variants: list[tuple[str, dict[str, object]]] = [] if args.no_default else [("default", {})]
    for spec in args.variant:
        name, _, pairs = spec.partition(":")
        variants.append((name, parse_overrides([p for p in pairs.split(",") if p])))
    files = sorted(args.library.glob("*.bvh"))
    if not files:
        print(f"no .bvh files in {args.library}", file=sys.stderr)
        return 1
    labels = args.library / "labels.csv"
    print(machine.describe())
    if args.rounds:
        parse_ceiling(files, args.rounds, load_config(None, {}).build.rate_hz)
    if args.kmeans_caps:
        return kmeans_caps(files, max(int(s) for s in args.scales.split(",")),
                           [int(c) for c in args.kmeans_caps.split(",")])
    _instrument()
    rows = []
    names = ["k-means", "k-means 1", "k-means 2", "k-means 3"]
    for scale in (int(s) for s in args.scales.split(",")):
        with tempfile.TemporaryDirectory(prefix="mw-build-") as tmp:
            work = Path(tmp)
            paths = copies(files, scale, work / "lib")
            mb = sum(p.stat().st_size for p in paths) / 1e6
            for name, sets in variants:
                for kind in ("cold", "cached"):
                    wall, stages, summary = _build(paths, work, work / f"cache-{name}",
                                                   labels if labels.is_file() else None, sets)
                    rows.append((scale, name, kind, summary.n_clips, summary.n_frames, mb, wall, stages))
                    print(f"{scale:2d}x {name} {kind:6s}: {summary.n_clips} clips, {summary.n_frames:,} frames, "
                          f"{summary.n_cached} from cache, {wall:.1f} s  "
                          + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()), flush=True)
                    print("    " + machine.load_note(), flush=True)
    print("\n| library | settings | build | clips | frames | wall s | parse+features s (MB/s of BVH) | "
          "parse s (workers) | features s (workers) | "
          + " | ".join(f"{n} s" for n in names) + " | words s | index s | order s | save s | "
          "s per 400k frames (target) |")
    print("|---|---|---|---|---|---|---|---|---|" + "---|" * (len(names) + 5))
    for scale, name, kind, n_clips, n_frames, mb, wall, st in rows:
        pf = st["parse+features"]
        target = TARGET_COLD_S if kind == "cold" else TARGET_CACHED_S
        print(f"| {scale}x | {name} | {kind} | {n_clips:,} | {n_frames:,} | {wall:.1f} | {pf:.1f} ({mb / pf:.0f}) | "
              f"{st['parse (workers)']:.1f} | {st['features (workers)']:.1f} | "
              + " | ".join(f"{st.get(n, float('nan')):.1f}" for n in names)
              + f" | {st['words']:.1f} | {st['index']:.1f} | {st['order']:.1f} | {st['save']:.1f} | "
              f"{wall / n_frames * TARGET_FRAMES:.1f} (<= {target:g}) |")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
