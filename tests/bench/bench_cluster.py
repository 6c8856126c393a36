"""Build and tag time in one process, on the local process pool and on a 2-worker Dask LocalCluster.

For bandai1 (174 files) and for a library of 16 copies of it (2,784 files, symlinks in a
temporary folder outside the project), each run cold (``use_cache=False``: every file parsed).
The LocalCluster is started once per library and its start-up and shutdown are timed apart,
so the table shows both the steady-state cost of Dask's task hops and the fixed cost a
``--scheduler local`` (or the automatic LocalCluster) pays on top. Prints a Markdown table.

    python tests/bench/bench_cluster.py [--data ../shared/data/bandai1] [--copies 16] [--no-tag]
        [--serial-tag-max-files 500]
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from motionwords.daemon import cluster
from motionwords.daemon.build import build_index, find_bvh_files
from motionwords.daemon.config import load_config

ROOT = Path(__file__).resolve().parents[2]


def _library_copies(src: Path, n: int, tmp: Path) -> Path:
    out = tmp / f"lib{n}"
    for k in range(n):
        d = out / f"copy{k:02d}"
        d.mkdir(parents=True)
        for f in find_bvh_files([src]):
            os.symlink(f.resolve(), d / f.name)
    return out


def _run(label: str, lib: Path, tmp: Path, scheduler: str, tag: bool) -> dict[str, float]:
    config = load_config(None, {})
    out = tmp / f"{label}-{scheduler.replace(':', '_').replace('/', '_')}.index"
    t0 = time.perf_counter()
    summary = build_index([lib], out, config.build, progress=None, use_cache=False, scheduler=scheduler)
    row = {"build_s": time.perf_counter() - t0, "parse_s": summary.seconds["parse+features"],
           "fit_s": summary.seconds["vocabulary+index"], "n_files": summary.n_files}
    if tag:
        t0 = time.perf_counter()
        tags, total_s, n = cluster.tag_recordings([str(lib)], str(out), config, scheduler=scheduler)
        row["tag_s"] = time.perf_counter() - t0
        row["n_tags"] = len(tags)
        row["motion_s"] = total_s
    shutil.rmtree(out, ignore_errors=True)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "bandai1"))
    parser.add_argument("--copies", type=int, default=16)
    parser.add_argument("--no-tag", action="store_true")
    parser.add_argument("--serial-tag-max-files", type=int, default=500,
                        help="skip the one-process tag run of larger libraries (it is linear: ~copies x bandai1's)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from distributed import LocalCluster

    src = Path(args.data)
    if not src.is_dir():
        print(f"no data at {src}", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="mw-bench-cluster-") as tmpname:
        tmp = Path(tmpname)
        libraries = [("bandai1", src), (f"bandai1 x{args.copies}", _library_copies(src, args.copies, tmp))]
        for name, lib in libraries:
            for mode in ("serial", "pool"):
                n_files = len(find_bvh_files([lib]))
                tag = not args.no_tag and (mode != "serial" or n_files <= args.serial_tag_max_files)
                rows.append((name, mode, _run(name, lib, tmp, mode, tag)))
                print(name, mode, rows[-1][2], file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, **cluster.LOCAL_CLUSTER_OPTIONS)
            start_s = time.perf_counter() - t0
            try:
                row = _run(name, lib, tmp, lc.scheduler_address, not args.no_tag)
            finally:
                t0 = time.perf_counter()
                lc.close()
                stop_s = time.perf_counter() - t0
            row["cluster_start_s"], row["cluster_stop_s"] = start_s, stop_s
            rows.append((name, "dask LocalCluster, 2 workers", row))
            print(name, "dask", row, file=sys.stderr, flush=True)
    print(f"\n{os.cpu_count()} cores; every build cold (no parse cache); times in seconds\n")
    print("| library | runner | build | of which parse+features | tag | cluster start + stop |")
    print("|---|---|---|---|---|---|")
    for name, mode, r in rows:
        tag = f"{r['tag_s']:.1f} ({r['motion_s'] / r['tag_s']:.0f}x real time)" if "tag_s" in r else "-"
        extra = f"{r['cluster_start_s']:.1f} + {r['cluster_stop_s']:.1f}" if "cluster_start_s" in r else "-"
        print(f"| {name} ({r['n_files']} files) | {mode} | {r['build_s']:.1f} | {r['parse_s']:.1f} | {tag} | {extra} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
