"""Benchmark (not a test): ``motionwords build`` of two source trees, alternated, cold and cached (issue 14).

Each tree is run through its own virtual environment (``TREE/.venv/bin/python``), as the
``motionwords build`` command a user types (process start, imports, parse pool, vocabularies,
words, index, order re-ranker, save), on bandai1 and on copies of it (``--scales``; copies as in
``bench_build_scaling.py``: each with its own sha256, so "cold" is cold). For every scale and
round the trees take turns: tree A cold (an empty ``build.cache_dir``), A cached (the same cache
again), A with one clip changed, A cached again (:data:`KINDS`), then the same for B; the next
round starts with B. Printed: wall seconds, the CPU seconds of the build and its children, and
the build's own stage split (its ``time:`` line: parse+features, vocabulary+index split into
vocabulary / words / index, save, order, each marked ``cached`` when read from the build
cache), per tree, with the best of the rounds; then B / A. The two indexes of a scale must be
byte-identical (``arrays.npz``), which is checked and printed.

    python tests/bench/bench_build_trees.py --trees /tmp/base5,. [--scales 1,16] [--rounds 1]
    python tests/bench/bench_build_trees.py --trees .,. --set-b build.max_fit_frames=32768   # a setting on/off
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402
from bench_build_scaling import BANDAI, TARGET_CACHED_S, TARGET_COLD_S, TARGET_FRAMES, copies  # noqa: E402

CLI = "from motionwords.daemon.cli import main; raise SystemExit(main())"
#: Builds per tree and round: an empty cache; the same cache again (every clip, and with
#: session 6's fit caches the vocabularies, index and order re-ranker, from it); the same
#: cache with one clip changed (its last frame dropped: that clip parsed again and every
#: fit cache missed, so the vocabularies are fitted again). The index compared is the last
#: one (the unchanged clips, built after the changed one was restored).
KINDS = ("cold", "cached", "1 changed", "cached again")


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_build(tree: Path, lib: Path, out: Path, cache: Path, labels: Path | None, sets: list[str],
              scheduler: str) -> tuple[float, float, str]:
    """One ``motionwords build`` of ``tree``: wall s, CPU s (it and its children), its summary lines."""
    cmd = [str(tree / ".venv" / "bin" / "python"), "-c", CLI, "build", str(lib), "-o", str(out), "--quiet",
           "--set", f"build.cache_dir={cache}", *[a for s in sets for a in ("--set", s)]]
    if labels is not None:
        cmd += ["--labels", str(labels)]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    env = dict(os.environ, PYTHONPATH="")
    cpu0, t0 = _children_cpu(), time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tree, env=env)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if done.returncode != 0:
        raise SystemExit(f"{tree}: build failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return wall, cpu, (done.stdout + done.stderr).strip()


def _change_one_clip(lib: Path) -> Callable[[], None]:
    """Drop the last frame of one file (its features change; it stays a valid BVH); returns the undo."""
    path = sorted(lib.glob("*.bvh"))[0]
    link = os.readlink(path) if path.is_symlink() else None
    old = path.read_bytes()
    lines = old.rstrip(b"\n").split(b"\n")
    frames_at = next(i for i, line in enumerate(lines) if line.strip().startswith(b"Frames:"))
    lines[frames_at] = b"Frames: %d" % (int(lines[frames_at].split(b":")[1]) - 1)
    path.unlink()  # a copy of its own, not a write through the link into the data set
    path.write_bytes(b"\n".join(lines[:-1]) + b"\n")

    def undo() -> None:
        path.unlink()
        if link is not None:
            path.symlink_to(link)
        else:
            path.write_bytes(old)

    return undo


def _stages(summary: str) -> str:
    m = re.search(r"time: (.*)", summary)
    return m.group(1) if m else "?"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trees", default="/tmp/base5,.", help="two source trees A,B, each with its .venv")
    parser.add_argument("--library", type=Path, default=BANDAI, help="folder of .bvh files (default bandai1)")
    parser.add_argument("--scales", default="1,16", help="library copies to build (e.g. 1,4,16)")
    parser.add_argument("--rounds", type=int, default=1, help="rounds per scale (trees alternate their order)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="a setting for both trees' builds")
    parser.add_argument("--set-a", action="append", default=[], metavar="KEY=VALUE", help="for tree A only")
    parser.add_argument("--set-b", action="append", default=[], metavar="KEY=VALUE", help="for tree B only")
    parser.add_argument("--scheduler", default="", help="--scheduler of every build (default: the build's choice)")
    parser.add_argument("--quick", action="store_true", help="bandai1 and 4 copies, one round")
    args = parser.parse_args(argv)
    if args.quick:
        args.scales, args.rounds = "1,4", 1
    trees = [Path(t).resolve() for t in args.trees.split(",")]
    if len(trees) != 2 or not all((t / ".venv" / "bin" / "python").exists() for t in trees):
        print("--trees needs two source trees, each with .venv/bin/python", file=sys.stderr)
        return 1
    files = sorted(args.library.glob("*.bvh"))
    labels = args.library / "labels.csv"
    print(machine.describe())
    print(f"A = {trees[0]} {args.set_a or ''}\nB = {trees[1]} {args.set_b or ''}\nboth: {args.sets or 'defaults'}")
    table = []
    for scale in (int(s) for s in args.scales.split(",")):
        with tempfile.TemporaryDirectory(prefix="mw-trees-") as tmp:
            work = Path(tmp)
            lib = work / "lib"
            copies(files, scale, lib)
            best: dict[tuple[str, str], tuple[float, float, str]] = {}
            for rnd in range(args.rounds):
                for t in ((0, 1) if rnd % 2 == 0 else (1, 0)):
                    name, tree = "AB"[t], trees[t]
                    sets = args.sets + (args.set_a if t == 0 else args.set_b)
                    cache = work / f"cache-{name}-{rnd}"
                    for kind in KINDS:
                        undo = _change_one_clip(lib) if kind == "1 changed" else None
                        try:
                            wall, cpu, summary = run_build(tree, lib, work / f"index-{name}", cache,
                                                           labels if labels.is_file() else None, sets, args.scheduler)
                        finally:
                            if undo is not None:
                                undo()
                        print(f"{scale:2d}x {name} {kind:12s} round {rnd}: wall {wall:6.1f} s, cpu {cpu:6.1f} s | "
                              f"{_stages(summary)}", flush=True)
                        print("    " + machine.load_note(), flush=True)
                        if (name, kind) not in best or wall < best[(name, kind)][0]:
                            best[(name, kind)] = (wall, cpu, _stages(summary))
            same = (work / "index-A" / "arrays.npz").read_bytes() == (work / "index-B" / "arrays.npz").read_bytes()
            n_frames = re.search(r"frames (\d+)", summary)
            frames = int(n_frames.group(1)) if n_frames else 0
            for kind in KINDS:
                a, b = best[("A", kind)], best[("B", kind)]
                table.append((scale, kind, frames, a, b, same))
    print("\n| library | build | frames | A wall s (cpu) | B wall s (cpu) | B / A | B per 400k frames (target) | "
          "indexes identical | B stages |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scale, kind, frames, a, b, same in table:
        target = TARGET_COLD_S if kind == "cold" else TARGET_CACHED_S
        per = b[0] / frames * TARGET_FRAMES if frames else float("nan")
        print(f"| {scale}x | {kind} | {frames:,} | {a[0]:.1f} ({a[1]:.1f}) | {b[0]:.1f} ({b[1]:.1f}) | "
              f"{b[0] / a[0]:.2f} | {per:.1f} (<= {target:g}) | {'yes' if same else 'NO'} | {b[2]} |")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
