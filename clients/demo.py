"""``motionwords demo``: the out-of-the-box demonstration, end to end, with no data and no network.

It writes the embedded demo library (procedural clips from :mod:`motionwords.clients.synth`),
builds its index, starts ``motionwords serve`` as a child process on private IPC endpoints,
replays clips that are *not* in the library as live performers (one stream each, in parallel,
in real time), prints the match events as they happen and a summary of the rankings, then stops
the daemon with SIGTERM and checks it exited cleanly.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import MutableSequence
from pathlib import Path

from motionwords.clients import command, synth
from motionwords.clients.control import NoAnswer, request
from motionwords.clients.monitor import Monitor, format_event
from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import Source, load_sources
from motionwords.clients.signals import stop_on_signals
from motionwords.protocol.bvh import write_bvh
from motionwords.protocol.errors import MotionwordsError, UsageError
from motionwords.protocol.messages import Event, Rank

__all__ = ["add_arguments", "run", "main", "run_demo"]

DAEMON_START_TIMEOUT_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", metavar="DIR", help="keep the library, index and queries here "
                        "(default: a temporary folder, removed at the end)")
    parser.add_argument("--variations", type=int, default=4, metavar="N", help="library clips per action (default 4)")
    parser.add_argument("--performers", type=int, default=len(synth.ACTIONS), metavar="N",
                        help=f"held-out clips replayed at once (1..{len(synth.ACTIONS)}; default "
                        f"{len(synth.ACTIONS)}, one per action)")
    parser.add_argument("--speed", type=command.number_in(lo=0.0, lo_open=True), default=1.0, metavar="F",
                        help="replay speed (default 1: real time)")
    parser.add_argument("--write-library", metavar="DIR",
                        help="only write the demo library (BVH + labels.csv) to DIR and exit")
    parser.add_argument("--view", action="store_true",
                        help="also serve the stage view (prints its URL); the performers then loop until Ctrl-C")
    parser.add_argument("--listen", default="127.0.0.1:8765", metavar="HOST:PORT",
                        help="where --view serves the page (default 127.0.0.1:8765)")


def main(argv: list[str] | None = None) -> int:
    """``motionwords demo`` on its own; exit 0 (every performer recognised), 1 (not all, or the daemon
    failed) or 2 (usage)."""
    return command.run_main("motionwords demo", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Write the library only (``--write-library``) or run the whole demo (:func:`run_demo`)."""
    if args.write_library:
        paths = synth.write_library(args.write_library, synth.library_specs(args.variations, seed=0))
        print(f"demo library: {len(paths)} clips written to {args.write_library}")
        return 0
    # The demo's own lines tell the story; library/index/replay INFO logs would drown them (-v shows them).
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("motionwords").setLevel(logging.WARNING)
    if args.view:  # before any work: the view's package is an optional extra
        from motionwords.clients.view import require_websockets

        require_websockets()
    # SIGTERM ends the demo as Ctrl-C does, through the `finally` that stops its daemon
    # (the default action would leave the daemon running); the old handler comes back after.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return run_demo(workdir=args.workdir, n_variations=args.variations, n_performers=args.performers,
                        speed=args.speed, view=args.listen if args.view else None)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run_demo(*, workdir: str | None = None, n_variations: int = 4, n_performers: int = 8,
             speed: float = 1.0, out=sys.stdout, view: str | None = None,
             stop: threading.Event | None = None) -> int:
    """Run the demo; returns 0 when every performer's majority top-1 label was right.

    With ``view`` (``HOST:PORT``) the stage view is served there too and the performers
    loop until ``stop`` is set (by Ctrl-C or SIGTERM when ``stop`` is None): someone is
    watching the page, so the demo lasts as long as they do.

    Raises
    ------
    UsageError
        ``n_performers`` outside 1..8.
    MotionwordsError
        The daemon exited or did not answer before it was ready.
    """
    if not 1 <= n_performers <= len(synth.ACTIONS):
        raise UsageError(f"--performers must be in 1..{len(synth.ACTIONS)}, got {n_performers}")
    tmp = None if workdir else tempfile.mkdtemp(prefix="mw-demo-")
    root = Path(tmp) if tmp is not None else Path(str(workdir))
    t_start = time.perf_counter()
    try:
        root.mkdir(parents=True, exist_ok=True)
        index = _build_library(root, n_variations, out)
        truth, sources = _write_performers(root / "queries", n_performers)
        endpoints = {name: f"ipc://{root}/{name}.sock" for name in ("frames", "results", "control")}
        daemon = subprocess.Popen(_serve_command(index, endpoints), stdin=subprocess.DEVNULL)
        try:
            _wait_ready(daemon, endpoints["control"])
            print(f"[demo] daemon running (pid {daemon.pid}); replaying {len(sources)} held-out performers "
                  f"at {speed:g}x: {', '.join(sorted(truth))}", file=out)
            ranks, events = _perform(sources, endpoints, speed, out, index, view, stop)
        finally:
            code = _stop_daemon(daemon)
        n_right = _report(truth, ranks, events, out)
        print(f"[demo] daemon stopped (exit {code}); {n_right}/{len(truth)} performers recognised; "
              f"{time.perf_counter() - t_start:.1f} s in all", file=out)
        return 0 if code == 0 and n_right == len(truth) else 1
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def _build_library(root: Path, n_variations: int, out) -> Path:
    """Write the demo library under ``root/library`` and build its index in ``root/index``."""
    from motionwords.daemon.build import build_index
    from motionwords.daemon.config import load_config

    library, index = root / "library", root / "index"
    specs = synth.library_specs(n_variations, seed=0)
    synth.write_library(library, specs, overwrite=True)
    print(f"[demo] library: {len(specs)} clips of {len(synth.ACTIONS)} actions "
          f"({', '.join(synth.ACTIONS)}) in {library}", file=out)
    config = load_config(None, {"build.cache_dir": str(root / "cache")})
    summary = build_index([library], index, config.build, labels_csv=library / "labels.csv", progress=None)
    print(f"[demo] index: {summary.n_clips} clips, {summary.n_frames} frames, {summary.n_words} words, "
          f"{summary.n_docs} documents -> {index}", file=out)
    return index


def _write_performers(queries: Path, n_performers: int) -> tuple[dict[str, str], list[Source]]:
    """The held-out clips as BVH in ``queries``: stream -> true action, and their sources."""
    queries.mkdir(exist_ok=True)
    truth = {}
    for spec in synth.query_specs(seed=1)[:n_performers]:
        stream = f"performer-{spec.action}"
        write_bvh(queries / f"{stream}.bvh", synth.generate(spec))
        truth[stream] = spec.action
    return truth, load_sources(sorted(queries.glob("*.bvh")))


def _serve_command(index: Path, endpoints: dict[str, str]) -> list[str]:
    """``motionwords serve`` on the demo's private IPC endpoints, OSC off, warnings only."""
    return [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(index),
            "--set", f'zmq.frames="{endpoints["frames"]}"', "--set", f'zmq.results="{endpoints["results"]}"',
            "--set", f'zmq.control="{endpoints["control"]}"', "--set", "osc.enabled=false",
            "--set", "osc.destinations=[]", "--set", "service.log_level=\"WARNING\""]


def _perform(sources: list[Source], endpoints: dict[str, str], speed: float, out, index: Path,
             view: str | None, stop: threading.Event | None) -> tuple[dict[str, MutableSequence[Rank]], list[Event]]:
    """Replay the performers and watch the results; with ``view``, serve the page and loop until ``stop``."""
    if view is None:
        return _replay_and_watch(sources, endpoints, speed, out)
    from motionwords.clients.view import ViewServer

    viewer = ViewServer(endpoints["results"], endpoints["control"], view, index)
    try:
        print(f"[demo] stage view: open {viewer.start()} (the performers loop; Ctrl-C ends the demo)",
              file=out, flush=True)
        stop = stop or threading.Event()
        with stop_on_signals(stop):
            return _replay_and_watch(sources, endpoints, speed, out, stop)
    finally:
        viewer.stop()


def _stop_daemon(daemon: subprocess.Popen) -> int:
    """SIGTERM, then its exit code (killed after 10 s)."""
    daemon.send_signal(signal.SIGTERM)
    try:
        return daemon.wait(10)
    except subprocess.TimeoutExpired:
        daemon.kill()
        return daemon.wait()


def _wait_ready(daemon: subprocess.Popen, control: str) -> None:
    deadline = time.monotonic() + DAEMON_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise MotionwordsError(f"the daemon exited with code {daemon.returncode} before it was ready")
        try:
            if request(control, "ping", timeout_ms=300).ok:
                return
        except NoAnswer:
            pass
    raise MotionwordsError(f"the daemon did not answer on {control} within {DAEMON_START_TIMEOUT_S:.0f} s")


def _replay_and_watch(sources, endpoints, speed, out, stop: threading.Event | None = None,
                      ) -> tuple[dict[str, MutableSequence[Rank]], list[Event]]:
    # A demo watched on the page may run for hours: keep only its recent rankings then.
    def new_ranks() -> MutableSequence[Rank]:
        return [] if stop is None else deque(maxlen=3000)

    ranks: dict[str, MutableSequence[Rank]] = defaultdict(new_ranks)
    events: list[Event] = []
    done = threading.Event()
    errors: list[BaseException] = []

    def replay() -> None:
        try:
            # With a stop Event (demo --view) the performers loop until it is set.
            Replayer(endpoints["frames"], control=endpoints["control"]).run(
                sources, speed=speed, loop=stop is not None, stop=stop)
            # End every stream so that active matches publish their end events.
            for s in sources:
                request(endpoints["control"], "reset_stream", {"stream": s.stream})
        except BaseException as exc:  # reported by the main thread
            errors.append(exc)
        finally:
            done.set()

    with Monitor(endpoints["results"]) as monitor:
        thread = threading.Thread(target=replay, name="demo-replay", daemon=True)
        thread.start()
        last_line = time.monotonic()
        quiet_since = None
        while True:
            msg = monitor.recv(0.2)
            if msg is None:
                # After the replay, keep listening until the daemon has been quiet for a moment,
                # so the end events of the final resets are printed too.
                now = time.monotonic()
                if done.is_set():
                    quiet_since = quiet_since or now
                    if now - quiet_since > 0.6:
                        break
                continue
            quiet_since = None
            if isinstance(msg, Rank):
                ranks[msg.stream].append(msg)
                if time.monotonic() - last_line > 1.0:
                    # Once a second: every performer's current best library clip.
                    last_line = time.monotonic()
                    latest = {s: r[-1] for s, r in ranks.items() if r and r[-1].results}
                    cells = [f"{s.removeprefix('performer-')}->{r.results[0].name} {r.results[0].score:.2f}"
                             for s, r in sorted(latest.items())]
                    print(f"[rank]  t={msg.t:4.1f}s  " + "  ".join(cells), file=out)
            elif isinstance(msg, Event):
                events.append(msg)
                print(f"[event] {format_event(msg)}", file=out)
        thread.join(5)
    if errors:
        raise errors[0]
    return ranks, events


def _report(truth: dict[str, str], ranks: dict[str, MutableSequence[Rank]], events: list[Event], out) -> int:
    print("[demo] summary (share of rankings whose top-1 label is the performer's action):", file=out)
    n_right = 0
    for stream, action in sorted(truth.items()):
        tops = Counter(r.results[0].label for r in ranks.get(stream, []) if r.results)
        n = sum(tops.values())
        majority = tops.most_common(1)[0][0] if tops else None
        share = tops.get(action, 0) / n if n else 0.0
        starts = [e.label or e.name for e in events if e.stream == stream and e.kind == "start"]
        ok = majority == action
        n_right += ok
        print(f"        {stream:<20} truth {action:<6} top-1 {majority or '-':<6} {share:5.0%} of {n:3d} "
              f"rankings; events: {', '.join(starts) or 'none'}  {'ok' if ok else 'WRONG'}", file=out)
    return n_right
