"""Benchmark: BVH read + forward kinematics against the ``np.fromstring`` ceiling.

``python tests/bench/bench_bvh.py [--dir DIR] [--rounds N]`` times, single-threaded,
every ``*.bvh`` in DIR (default ``../shared/data/bandai1``): the ceiling
(``np.fromstring(sep=" ")`` on the file's MOTION block, bytes already in memory),
``read_bvh`` alone, ``forward_kinematics`` alone and ``read_bvh`` + ``forward_kinematics``.
Each file's four timings are taken back to back in every round and the per-file minimum
over rounds is summed, so bursts from other processes on a shared machine cancel out.
``--cold`` empties the reader's hierarchy cache before every read (as if every file had
its own rig). Prints MB/s (of MOTION text), frames/s and the ratio to the ceiling;
asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from motionwords.protocol import bvh_hierarchy
from motionwords.protocol.bvh import read_bvh
from motionwords.protocol.kinematics import forward_kinematics

DEFAULT_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1"


def _motion_block(data: bytes) -> bytes:
    start = data.find(b"\n", data.find(b"Frame Time")) + 1
    return data[start:]


def _seconds(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="folder of .bvh files")
    parser.add_argument("--rounds", type=int, default=5, help="timings per file; the minimum is kept")
    parser.add_argument("--cold", action="store_true", help="clear the hierarchy cache before every read")
    args = parser.parse_args(argv)
    files = sorted(args.dir.glob("*.bvh"))
    if not files:
        print(f"no .bvh files in {args.dir}", file=sys.stderr)
        return 1
    blocks = [_motion_block(f.read_bytes()) for f in files]
    motions = [read_bvh(f) for f in files]  # also warms the page cache
    block_mb = sum(len(b) for b in blocks) / 1e6
    n_frames = sum(m.n_frames for m in motions)

    def ceiling(block: bytes) -> None:
        np.fromstring(block, dtype=np.float64, sep=" ")

    def read_fk(path: Path) -> None:
        forward_kinematics(read_bvh(path))

    def clear() -> None:
        if args.cold:
            bvh_hierarchy.parse_hierarchy.cache_clear()

    labels = ("ceiling np.fromstring", "read_bvh", "forward_kinematics", "read_bvh + FK")
    best = np.full((len(files), len(labels)), np.inf)
    for _ in range(args.rounds):
        for i, (path, block, motion) in enumerate(zip(files, blocks, motions)):
            t_ceiling = _seconds(ceiling, block)
            clear()
            t_read = _seconds(read_bvh, path)
            t_fk = _seconds(forward_kinematics, motion)
            clear()
            times = (t_ceiling, t_read, t_fk, _seconds(read_fk, path))
            best[i] = np.minimum(best[i], times)
    totals = best.sum(axis=0)
    print(f"{len(files)} files, {n_frames} frames, {block_mb:.1f} MB of MOTION text in {args.dir}"
          f"{' (hierarchy cache cleared before every read)' if args.cold else ''}")
    for label, seconds in zip(labels, totals):
        print(f"{label:24s} {seconds * 1e3:8.1f} ms {block_mb / seconds:8.1f} MB/s {n_frames / seconds:11.0f} frames/s")
    print(f"read_bvh + FK throughput = {totals[0] / totals[3]:.1%} of the ceiling "
          f"(read_bvh alone {totals[0] / totals[1]:.1%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
