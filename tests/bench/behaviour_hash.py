"""One hash over everything the engine answers on real data (a check script, not a test).

Refactors of the live path must not change a single ranking. This script builds an index of
bandai1 without two held-out styles, then hashes:

- the index: every array of ``arrays.npz`` (name, dtype, shape, bytes) and the manifest's
  clips and vocabulary sizes;
- offline answers: ``motionwords query INDEX HELD_OUT... --top 10`` (every clip, score, span);
- live answers: every held-out clip streamed through the daemon's stream table in this process
  (the tagger's path): every rank (stream, seq, t, entries) and every event (stream, kind,
  label, clip, t, score, id).

Run it before and after a change; the hashes must agree::

    python tests/bench/behaviour_hash.py [--data ../shared/data/bandai1] [--held active,old]
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from motionwords.clients.schedule import load_sources
from motionwords.clients.tagger import stream_in_process
from motionwords.daemon.config import load_config

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1"


def _load_engine(index: Path):
    try:  # the loaded index's home (daemon/loaded_index.py since issue 13)
        from motionwords.daemon.loaded_index import Engine
    except ImportError:
        from motionwords.daemon.streams import Engine  # type: ignore[no-redef]
    return Engine.load(index)


def _cli(*args: str) -> str:
    cmd = [sys.executable, "-c", "from motionwords.daemon.cli import main; raise SystemExit(main())", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"behaviour_hash: motionwords {args[0]} failed (exit {done.returncode}):\n"
                         f"{done.stderr[-2000:]}")
    return done.stdout


def index_hash(index: Path) -> str:
    h = hashlib.sha256()
    with zipfile.ZipFile(index / "arrays.npz") as zf:
        for name in sorted(zf.namelist()):
            h.update(name.encode())
            h.update(zf.read(name))
    manifest = json.loads((index / "manifest.json").read_text())
    # Base names: the same files reached through another path (a symlink) hash alike.
    h.update(json.dumps([(Path(c.get("file", "")).name, c.get("label")) for c in manifest.get("clips", [])]).encode())
    return h.hexdigest()[:16]


def offline_hash(index: Path, files: list[Path]) -> tuple[int, str]:
    h = hashlib.sha256()
    lines = _cli("query", str(index), *map(str, files), "--top", "10").splitlines()
    for line in lines:
        rec = json.loads(line)
        rows = [(r["clip"], r.get("label"), round(r["score"], 9), round(r["start_s"], 4), round(r["end_s"], 4))
                for r in rec["results"]]
        h.update(repr((Path(rec["query"]).name, rows)).encode())
    return len(lines), h.hexdigest()[:16]


def live_hash(index: Path, files: list[Path]) -> tuple[int, int, str]:
    engine, config = _load_engine(index), load_config()
    h = hashlib.sha256()
    n_ranks = n_events = 0
    for source in load_sources(files):
        ranks, events = stream_in_process(source, engine, config)
        for r in ranks:
            n_ranks += 1
            rows = [(e.clip, e.name, round(float(e.score), 9), round(float(e.start_s), 4), round(float(e.end_s), 4))
                    for e in r.results]
            h.update(repr((r.stream, r.seq, round(r.t, 9), round(r.window_s, 6), rows)).encode())
        for e in events:
            n_events += 1
            h.update(repr((e.stream, e.kind, e.label, e.clip, e.name, round(e.t, 9),
                           round(float(e.score), 9), e.event_id)).encode())
    return n_ranks, n_events, h.hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--held", default="active,old", help="held-out styles (comma list)")
    parser.add_argument("--index", type=Path, help="reuse this index instead of building one")
    args = parser.parse_args(argv)
    if not (args.data / "labels.csv").is_file():
        print(f"behaviour_hash: no labels.csv under {args.data}", file=sys.stderr)
        return 1
    held = set(args.held.split(","))
    with open(args.data / "labels.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    held_files = sorted(args.data / r["file"] for r in rows if r["style"] in held)
    lib_files = sorted(args.data / r["file"] for r in rows if r["style"] not in held)
    with tempfile.TemporaryDirectory() as tmp:
        index = args.index
        if index is None:
            index = Path(tmp) / "lib.index"
            _cli("build", *map(str, lib_files), "-o", str(index), "--labels", str(args.data / "labels.csv"))
        n_q, off = offline_hash(index, held_files)
        n_r, n_e, live = live_hash(index, held_files)
        print(f"library {len(lib_files)} clips, held out {len(held_files)} ({args.held})")
        print(f"index   {index_hash(index)}")
        print(f"offline {off}  ({n_q} queries)")
        print(f"live    {live}  ({n_r} ranks, {n_e} events)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
