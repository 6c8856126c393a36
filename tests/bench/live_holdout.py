"""Live recognition on a cross-style split of bandai1 (a measurement script, not a test).

For each held-out style: the index is built from the clips of every other style, and the
held-out clips are streamed as live performers, then scored against their labels:

- window accuracy: share of ``rank`` messages whose top-1 label is the clip's label;
- event precision: share of ``start`` events whose label is the clip's label;
- event recall: share of clips with at least one correct ``start`` event;
- time share: share of the clips' duration covered by a tag (tagger timeline) of the right label.

Two modes over the very same engine: ``--mode inprocess`` (the tagger's path, as fast as the
machine goes; also reports the speed-up over real time) and ``--mode daemon`` (``motionwords
serve`` in a child process, all held-out clips replayed in parallel at real-time rate over
ZeroMQ, results read by the monitor client).

``--set rerank.method='"order"' --set rerank.live=true`` also writes the order re-ranker's
file beside each index (``engine/order_store.py``), and the live window re-orders each hop's
candidates by it (``engine/order_live.py``); ``rerank.live_events`` says whether the events
follow the re-ordered ranking or the cosine's. ``--live-modes off,cosine,reranked`` (in
process, ``rerank.method = "order"``) streams every style's index once per mode, in the same
run: ``off`` without the re-ranker, ``cosine`` / ``reranked`` re-ordered with the events
following that order, and prints one ALL line per mode with its speed.

Usage::

    python tests/bench/live_holdout.py [--mode inprocess|daemon] [--styles a,b] [--set key=value ...]
        [--live-modes off,cosine,reranked]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

from motionwords.clients import tagger
from motionwords.clients.control import NoAnswer, request
from motionwords.clients.monitor import Monitor
from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.daemon.build import fit_library, load_clips, read_labels
from motionwords.daemon.config import config_to_dict, load_config, parse_overrides
from motionwords.daemon.engine.features import FEATURE_NAMES
from motionwords.daemon.engine.order import OrderReranker
from motionwords.daemon.engine.order_store import save_order
from motionwords.daemon.engine.store import save_index
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.messages import Event, Rank

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai1"


@dataclass
class Tally:
    n_ranks: int = 0
    n_ranks_right: int = 0
    n_starts: int = 0
    n_starts_right: int = 0
    n_clips: int = 0
    n_clips_found: int = 0
    duration_s: float = 0.0
    right_s: float = 0.0
    wall_s: float = 0.0
    per_style: dict = field(default_factory=dict)

    def add_clip(self, label: str, ranks: list[Rank], events: list[Event], tags, duration_s: float) -> None:
        self.n_clips += 1
        tops = [r.results[0].label for r in ranks if r.results]
        self.n_ranks += len(tops)
        self.n_ranks_right += sum(t == label for t in tops)
        starts = [e for e in events if e.kind == "start"]
        self.n_starts += len(starts)
        self.n_starts_right += sum(e.label == label for e in starts)
        self.n_clips_found += any(e.label == label for e in starts)
        self.duration_s += duration_s
        self.right_s += sum(t.end_s - t.start_s for t in tags if t.label == label)

    def merge(self, other: Tally) -> None:
        for k in ("n_ranks", "n_ranks_right", "n_starts", "n_starts_right", "n_clips", "n_clips_found",
                  "duration_s", "right_s", "wall_s"):
            setattr(self, k, getattr(self, k) + getattr(other, k))

    def row(self) -> dict:
        def div(a, b):
            return a / b if b else float("nan")
        return {"window_acc": div(self.n_ranks_right, self.n_ranks),
                "event_precision": div(self.n_starts_right, self.n_starts),
                "event_recall": div(self.n_clips_found, self.n_clips),
                "time_share": div(self.right_s, self.duration_s),
                "n_clips": self.n_clips, "n_ranks": self.n_ranks, "n_starts": self.n_starts}


def _print_row(name: str, tally: Tally, extra: bool = False) -> None:
    r = tally.row()
    more = f"   ({r['n_ranks']} ranks, {r['n_starts']} starts)" if extra else (
        f"   counts {tally.n_ranks_right}/{r['n_ranks']} {tally.n_starts_right}/{r['n_starts']} "
        f"{tally.n_clips_found}/{r['n_clips']}")
    print(f"{name:<14} {r['window_acc']:8.3f} {r['event_precision']:8.3f} {r['event_recall']:8.3f} "
          f"{r['time_share']:6.3f} {r['n_clips']:6d}{more}", flush=True)


def build_holdout_index(clips, style: str, config, out: Path) -> list:
    """Index the other styles; return the held-out clips whose label the library knows."""
    library = [c for c in clips if c.meta.get("style") != style]
    vocabulary, index, _ = fit_library(library, config.build)
    save_index(out, vocabulary, index, feature_names=list(FEATURE_NAMES),
               clips=[c.describe(config.build.rate_hz) for c in library], config=config_to_dict(config.build))
    if config.rerank.method == "order":  # the order re-ranker's file beside the index (order.py)
        save_order(out, OrderReranker(config.rerank, config.build.rate_hz).fit([c.features for c in library]))
    known = {c.label for c in library}
    return [c for c in clips if c.meta.get("style") == style and c.label in known]


def run_inprocess(index: Path, sources, labels, config, tally: Tally, order: bool = True,
                  live_events: str | None = None) -> None:
    engine = Engine.load(index)
    if not order:  # the same index without its order re-ranker (order.npz)
        engine = replace(engine, order=None)
    if live_events is not None:
        config = replace(config, rerank=replace(config.rerank, live_events=live_events))
    for source in sources:
        t0 = time.perf_counter()
        ranks, events = tagger.stream_in_process(source, engine, config)
        tally.wall_s += time.perf_counter() - t0
        tags = tagger.timeline_from_events(source.stream, events, window_s=config.window.window_s,
                                           duration_s=source.duration_s)
        tally.add_clip(labels[source.stream], ranks, events, tags, source.duration_s)


def run_daemon(index: Path, sources, labels, config_args: list[str], work: Path, tally: Tally) -> None:
    endpoints = {n: f"ipc://{work}/{n}.sock" for n in ("frames", "results", "control")}
    cmd = [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(index),
           "--set", f'zmq.frames="{endpoints["frames"]}"', "--set", f'zmq.results="{endpoints["results"]}"',
           "--set", f'zmq.control="{endpoints["control"]}"', "--set", "osc.enabled=false",
           "--set", "osc.destinations=[]", "--set", 'service.log_level="WARNING"']
    for item in config_args:
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    try:
        for _ in range(200):
            try:
                if request(endpoints["control"], "ping", timeout_ms=200).ok:
                    break
            except NoAnswer:
                pass
        ranks, events = defaultdict(list), defaultdict(list)
        done = threading.Event()

        def replay():
            try:
                Replayer(endpoints["frames"], control=endpoints["control"]).run(sources)
                for s in sources:
                    request(endpoints["control"], "reset_stream", {"stream": s.stream})
            finally:
                done.set()

        t0 = time.perf_counter()
        with Monitor(endpoints["results"]) as mon:
            thread = threading.Thread(target=replay, daemon=True)
            thread.start()
            quiet = None
            while True:
                msg = mon.recv(0.2)
                if msg is None:
                    if done.is_set():
                        quiet = quiet or time.perf_counter()
                        if time.perf_counter() - quiet > 0.6:
                            break
                    continue
                quiet = None
                if isinstance(msg, Rank):
                    ranks[msg.stream].append(msg)
                elif isinstance(msg, Event):
                    events[msg.stream].append(msg)
            thread.join()
        tally.wall_s += time.perf_counter() - t0
        window_s = request(endpoints["control"], "get_params").result["window_s"]
        for s in sources:
            tags = tagger.timeline_from_events(s.stream, events[s.stream], window_s=window_s,
                                               duration_s=s.duration_s)
            tally.add_clip(labels[s.stream], ranks[s.stream], events[s.stream], tags, s.duration_s)
    finally:
        proc.terminate()
        proc.wait(10)


#: ``--live-modes``: no re-ranker; re-ordered rankings with the events following the cosine or the new order.
LIVE_MODES = ("off", "cosine", "reranked")


def run_modes(clips, styles: list[str], config, modes: list[str]) -> None:
    """Every style's index built once and streamed in process once per mode; one ALL line per mode."""
    live = replace(config, rerank=replace(config.rerank, live=True))
    totals = {m: Tally() for m in modes}
    print(f"{'style / mode':<14} {'win acc':>8} {'ev prec':>8} {'ev rec':>8} {'time':>6} {'clips':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for style in styles:
            work = Path(tmp) / style
            held = build_holdout_index(clips, style, config, work / "index")
            sources = load_sources([c.file for c in held])
            labels = {s.stream: c.label for s, c in zip(sources, held)}
            for mode in modes:
                one = Tally()
                run_inprocess(work / "index", sources, labels, live, one, order=mode != "off",
                              live_events=None if mode == "off" else mode)
                _print_row(f"{style[:8]} {mode[:5]}", one)
                totals[mode].merge(one)
    for mode, total in totals.items():
        _print_row(f"ALL {mode}", total, extra=True)
        print(f"  {mode}: motion {total.duration_s:.1f} s in {total.wall_s:.1f} s wall "
              f"({total.duration_s / total.wall_s:.1f}x real time)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=str(DATA))
    parser.add_argument("--mode", choices=("inprocess", "daemon"), default="inprocess")
    parser.add_argument("--styles", help="comma-separated held-out styles (default: every style)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--compare-order", action="store_true", help="inprocess, with rerank.method "
                        "\"order\": also stream every style without the re-ranker (same indexes), 2nd line")
    parser.add_argument("--live-modes", default="", help="inprocess, rerank.method \"order\": comma-separated "
                        "off (no re-ranker), cosine, reranked (re-ordered rankings, events following that order); "
                        "one ALL line each, same indexes")
    args = parser.parse_args()
    data = Path(args.data)
    if not data.is_dir():
        raise SystemExit(f"no data at {data}")
    config = load_config(None, parse_overrides(args.overrides))
    labels_csv = read_labels(data / "labels.csv")
    clips, failures = load_clips(sorted(data.glob("*.bvh")), config.build, labels=labels_csv, progress=None)
    styles = args.styles.split(",") if args.styles else sorted({c.meta["style"] for c in clips})
    modes = [m for m in args.live_modes.split(",") if m]
    if modes:
        if args.mode != "inprocess" or config.rerank.method != "order" or not set(modes) <= set(LIVE_MODES):
            raise SystemExit(f"--live-modes needs --mode inprocess, rerank.method \"order\" and modes of "
                             f"{', '.join(LIVE_MODES)}")
        run_modes(clips, styles, config, modes)
        return
    total, plain = Tally(), Tally()
    compare = args.compare_order and args.mode == "inprocess" and config.rerank.method == "order"
    print(f"{'style':<14} {'win acc':>8} {'ev prec':>8} {'ev rec':>8} {'time':>6} {'clips':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for style in styles:
            work = Path(tmp) / style
            held = build_holdout_index(clips, style, config, work / "index")
            files = [c.file for c in held]
            sources = load_sources(files)
            labels = {s.stream: c.label for s, c in zip(sources, held)}
            tally, tally_plain = Tally(), Tally()
            if args.mode == "inprocess":
                run_inprocess(work / "index", sources, labels, config, tally)
                if compare:
                    run_inprocess(work / "index", sources, labels, config, tally_plain, order=False)
            else:
                run_daemon(work / "index", sources, labels, args.overrides, work, tally)
            for name, one, acc in ((style, tally, total), ("  no order", tally_plain, plain))[: 1 + compare]:
                _print_row(name, one)
                acc.merge(one)
    _print_row("ALL", total, extra=True)
    if compare:
        _print_row("ALL no order", plain, extra=True)
    print(f"motion {total.duration_s:.1f} s processed in {total.wall_s:.1f} s wall "
          f"({total.duration_s / total.wall_s:.1f}x real time, mode {args.mode})")


if __name__ == "__main__":
    main()
