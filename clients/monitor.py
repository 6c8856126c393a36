"""``motionwords monitor``: watch a daemon's live rankings and match events.

A SUB socket subscribes to the daemon's results (``rank/<stream>``, ``event/<stream>``,
optionally ``status``) and shows them three ways: JSON lines for scripts (``--json``), a
terminal view redrawn in place at most 10 times a second, or plain event lines when stdout
is not a terminal. :class:`Monitor` is the reusable part (the tagger and the demo read
results through it). Everything goes through ``motionwords.protocol``: this module never
imports the daemon.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import shutil
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, TextIO

import zmq

from motionwords.clients import command
from motionwords.clients.control import DEFAULT_CONTROL_ENDPOINT, request
from motionwords.clients.curve import CurveClient
from motionwords.clients.curve import add_arguments as add_curve_arguments
from motionwords.clients.curve import from_args as curve_from_args
from motionwords.clients.proxy import split_endpoints
from motionwords.clients.signals import stop_on_signals
from motionwords.protocol import wire
from motionwords.protocol.errors import MotionwordsError, ProtocolError
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import Event, Message, Rank, Status

__all__ = ["DEFAULT_RESULTS_ENDPOINT", "Monitor", "check_daemon", "message_json", "format_event",
           "TerminalView", "add_arguments", "main"]

log = logging.getLogger(__name__)

DEFAULT_RESULTS_ENDPOINT = "tcp://127.0.0.1:5771"
#: The terminal view is redrawn at most this often (seconds): 10 Hz reads smoothly and
#: costs nothing, where redrawing per message (30 Hz x streams) would flicker.
REFRESH_S = 0.1
N_EVENTS_SHOWN = 10
SCORE_DECIMALS = 4
_BAR_WIDTH = 20


class Monitor:
    """A subscriber to a daemon's results channel.

    Parameters
    ----------
    endpoint : str or sequence of str
        The daemon's results endpoint (it binds a PUB; we connect a SUB), or several
        (a comma list or a sequence): one SUB connects to every daemon, and their
        messages arrive fair-queued as one feed (each stream comes from the daemon that
        holds it; see ``motionwords proxy`` for one merged endpoint instead).
    streams : iterable of str, optional
        Only these stream ids (exact match); default all.
    ranks, events, status : bool
        Which topics to subscribe to: ``rank/``, ``event/``, ``status``.
    limits : Limits
        Passed to ``wire.decode``.
    context : zmq.Context, optional
        Shared context; by default one is created and terminated by :meth:`close`.
    curve : CurveClient, optional
        Keys for a daemon with CURVE on (``security.curve``).

    Attributes
    ----------
    n_received : int
        Messages returned so far.
    n_refused : collections.Counter
        Messages that did not decode, by ``ProtocolError.reason``; they are skipped.
    """

    def __init__(self, endpoint: str | Sequence[str] = DEFAULT_RESULTS_ENDPOINT,
                 streams: Iterable[str] | None = None, *,
                 ranks: bool = True, events: bool = True, status: bool = False,
                 limits: Limits = DEFAULT_LIMITS, context: zmq.Context | None = None,
                 curve: CurveClient | None = None) -> None:
        self.endpoints = split_endpoints(endpoint)
        if not self.endpoints:
            raise MotionwordsError("monitor: no results endpoint given")
        self.endpoint = ",".join(self.endpoints)
        self.streams = frozenset(streams) if streams else None
        self.limits = limits
        self.n_received = 0
        self.n_refused: collections.Counter[str] = collections.Counter()
        self._own_context = context is None
        self._context = context or zmq.Context()
        self._sock = self._context.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        prefixes = [p for p, on in ((wire.RANK_TOPIC_PREFIX, ranks), (wire.EVENT_TOPIC_PREFIX, events)) if on]
        # A prefix "rank/walk" also matches "rank/walker": recv() filters exact ids after decoding.
        for prefix in prefixes:
            for stream in sorted(self.streams) if self.streams else [""]:
                self._sock.setsockopt(zmq.SUBSCRIBE, prefix + stream.encode("utf-8"))
        if status:
            self._sock.setsockopt(zmq.SUBSCRIBE, wire.STATUS_TOPIC)
        if curve is not None:
            curve.apply(self._sock)
        for one in self.endpoints:
            try:
                self._sock.connect(one)
            except zmq.ZMQError as exc:
                self.close()
                raise MotionwordsError(f"cannot connect to {one!r}: {exc}") from exc

    def recv(self, timeout_s: float) -> Message | None:
        """The next wanted message, or ``None`` if none arrives within ``timeout_s`` seconds."""
        deadline = time.perf_counter() + max(timeout_s, 0.0)
        while True:
            left_ms = max(math.ceil((deadline - time.perf_counter()) * 1000.0), 0)
            if not self._sock.poll(left_ms, zmq.POLLIN):
                return None
            parts = self._sock.recv_multipart(zmq.NOBLOCK)
            try:
                msg = wire.decode(parts, self.limits)
            except ProtocolError as exc:
                self.n_refused[exc.reason] += 1
                n = sum(self.n_refused.values())
                if n == 1 or n % 100 == 0:  # rate-limited: a broken publisher must not flood the log
                    log.warning("refused message from %s (%d so far): %s", self.endpoint, n, exc)
                msg = None
            stream = getattr(msg, "stream", None)
            if msg is not None and (self.streams is None or stream is None or stream in self.streams):
                self.n_received += 1
                return msg
            if time.perf_counter() >= deadline:  # a flood of unwanted messages must not hold us past it
                return None

    def messages(self, timeout_s: float | None = None, stop: threading.Event | None = None) -> Iterator[Message]:
        """Yield decoded messages until ``timeout_s`` seconds have passed (None: forever) or ``stop`` is set."""
        deadline = None if timeout_s is None else time.perf_counter() + timeout_s
        while stop is None or not stop.is_set():
            left_s = REFRESH_S if deadline is None else min(REFRESH_S, deadline - time.perf_counter())
            if left_s <= 0:
                return
            msg = self.recv(left_s)
            if msg is not None:
                yield msg

    def close(self) -> None:
        self._sock.close(linger=0)
        if self._own_context:
            self._context.term()

    def __enter__(self) -> Monitor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_daemon(control: str, timeout_ms: int = 1500, context: zmq.Context | None = None,
                 curve: CurveClient | None = None) -> None:
    """``ping`` the daemon's control endpoint.

    Raises
    ------
    NoAnswer
        Nothing answered within ``timeout_ms`` (the message names ``control``).
    MotionwordsError
        Something answered, but not as a motionwords daemon, or it refused the ping.
    """
    ctx = context or zmq.Context()  # not Context.instance(): leave no global context behind
    try:
        reply = request(control, "ping", timeout_ms=timeout_ms, context=ctx, curve=curve)
    except ProtocolError as exc:
        raise MotionwordsError(f"{control} answered, but not as a motionwords daemon: {exc}") from exc
    finally:
        if context is None:
            ctx.term()
    if not reply.ok:
        raise MotionwordsError(f"the daemon on {control} refused ping: {reply.error}")


# --------------------------------------------------------------------------- formatting


def message_json(msg: Message) -> dict[str, Any]:
    """The JSON-line form of a message: ``type``, ``stream`` and every field, scores rounded to 4 decimals."""
    out = wire.to_json(msg)
    if isinstance(msg, Rank):
        for entry in out["results"]:
            entry["score"] = round(entry["score"], SCORE_DECIMALS)
    elif isinstance(msg, Event):
        out["score"] = round(out["score"], SCORE_DECIMALS)
    return out


def _clip_text(name: str, label: str | None) -> str:
    return f"{label} ({name})" if label and label != name else name


def format_event(event: Event) -> str:
    """One line per event, e.g. ``12.3s stage-1 START walk (walk_3) 0.71``.

    >>> format_event(Event("stage-1", "end", 4, 2, "walk_3", "walk", 0.5, 14.04, duration_s=1.7))
    '14.0s stage-1 END walk (walk_3) 0.50 after 1.7s'
    """
    what = _clip_text(event.name, event.label)
    line = f"{event.t:.1f}s {event.stream} {event.kind.upper()} {what} {event.score:.2f}"
    return line if event.duration_s is None else f"{line} after {event.duration_s:.1f}s"


def _bar(score: float, full: str, empty: str) -> str:
    n = min(max(int(round(score * _BAR_WIDTH)), 0), _BAR_WIDTH)
    return full * n + empty * (_BAR_WIDTH - n)


class TerminalView:
    """The state the terminal view draws: last ranking per stream, last events, last status."""

    def __init__(self, endpoint: str, unicode: bool = True) -> None:
        self.endpoint = endpoint
        self.full, self.empty = ("\u2588", "\u00b7") if unicode else ("#", ".")
        self.ranks: dict[str, Rank] = {}
        self.events: collections.deque[str] = collections.deque(maxlen=N_EVENTS_SHOWN)
        self.status: Status | None = None
        self.n_messages = 0
        self.started = time.perf_counter()

    def update(self, msg: Message) -> None:
        self.n_messages += 1
        if isinstance(msg, Rank):
            self.ranks[msg.stream] = msg
        elif isinstance(msg, Event):
            self.events.append(format_event(msg))
        elif isinstance(msg, Status):
            self.status = msg

    def render(self, n_refused: int = 0) -> list[str]:
        """The screen as lines (no ANSI codes; the caller positions and clears)."""
        lines = [f"motionwords monitor  {self.endpoint}  {time.perf_counter() - self.started:.1f} s  "
                 f"{self.n_messages} messages  {n_refused} refused"]
        if self.status is not None:
            s = self.status
            lines.append(f"daemon: up {s.uptime_s:.0f} s, {s.n_streams} streams, {s.n_clips} clips, frames "
                         f"in {s.frames_in} out {s.frames_out}, {sum(s.drops.values())} dropped")
        if not self.ranks:
            lines += ["", "waiting for rankings..."]
        for stream, rank in self.ranks.items():
            lines += ["", f"{stream}  t {rank.t:.2f} s  seq {rank.seq}  window {rank.window_s:.1f} s  "
                          f"latency {rank.latency_ms:.1f} ms"]
            for i, e in enumerate(rank.results, 1):
                bar = _bar(e.score, self.full, self.empty)
                lines.append(f"  {i:2d} {e.name[:24]:24s} {(e.label or '')[:12]:12s} {bar} {e.score:.3f}  "
                             f"{e.start_s:.2f}-{e.end_s:.2f} s")
        if self.events:
            lines += ["", "events"] + [f"  {line}" for line in self.events]
        return lines


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``motionwords monitor`` flags."""
    parser.add_argument("--endpoint", type=command.zmq_endpoints, action="append", metavar="ENDPOINT",
                        help=f"daemon results endpoint (default {DEFAULT_RESULTS_ENDPOINT}); repeat it or give "
                        "a comma list to watch several daemons as one feed, or point it at `motionwords proxy`")
    parser.add_argument("--control", type=command.zmq_endpoints, action="append", metavar="ENDPOINT",
                        help=f"daemon control endpoint, pinged first (default {DEFAULT_CONTROL_ENDPOINT}); "
                        "repeatable or a comma list, one per daemon")
    parser.add_argument("--stream", dest="streams", nargs="+", action="extend", metavar="ID",
                        help="only these streams (repeatable)")
    parser.add_argument("--json", action="store_true", help="one JSON object per line, flushed per line")
    parser.add_argument("--count", type=command.positive_int, metavar="N", help="stop after N messages")
    parser.add_argument("--duration-s", type=command.number_in(lo=0.0, lo_open=True), metavar="S",
                        help="stop after S seconds")
    parser.add_argument("--no-events", action="store_true", help="rankings only")
    parser.add_argument("--status", action="store_true", help="also the daemon's status messages")
    parser.add_argument("--no-ping", action="store_true", help="skip the control ping (a non-daemon publisher)")
    parser.add_argument("--ping-timeout-ms", type=command.positive_int, default=1500, metavar="MS",
                        help="control ping timeout (default 1500)")
    add_curve_arguments(parser)


def main(argv: list[str] | None = None) -> int:
    """``motionwords monitor`` on its own; exit 0 (done or interrupted), 1 (no daemon answers) or 2 (usage)."""
    return command.run_main("motionwords monitor", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Watch until ``--count``/``--duration-s`` or Ctrl-C (0); 1 when no daemon answers the ping."""
    curve = curve_from_args(args)
    endpoints = split_endpoints(args.endpoint) or [DEFAULT_RESULTS_ENDPOINT]
    if not args.no_ping:
        for control in split_endpoints(args.control) or [DEFAULT_CONTROL_ENDPOINT]:
            try:
                check_daemon(control, args.ping_timeout_ms, curve=curve)
            except MotionwordsError as exc:
                raise MotionwordsError(f"{exc}; results endpoint(s) {','.join(endpoints)}") from exc
    out = sys.stdout
    stop = threading.Event()
    with stop_on_signals(stop), Monitor(endpoints, args.streams, events=not args.no_events,
                                         status=args.status, curve=curve) as mon:
        if args.json or not out.isatty():
            _run_lines(mon, out, args, stop)
        else:
            _run_terminal(mon, out, args, stop)
    return 0


def _run_lines(mon: Monitor, out: TextIO, args: argparse.Namespace, stop: threading.Event) -> None:
    top: dict[str, str | None] = {}
    for n, msg in enumerate(mon.messages(args.duration_s, stop), 1):
        if args.json:
            print(json.dumps(message_json(msg), allow_nan=False), file=out, flush=True)
        elif isinstance(msg, Event):
            print(format_event(msg), file=out, flush=True)
        elif isinstance(msg, Rank):
            # Plain lines: a ranking only when its leader changes (30 lines/s per stream would drown events).
            best = msg.results[0] if msg.results else None
            name = best.name if best else None
            if top.get(msg.stream, "") != name:
                top[msg.stream] = name
                text = f"{_clip_text(best.name, best.label)} {best.score:.2f}" if best else "nothing"
                print(f"{msg.t:.1f}s {msg.stream} top {text}", file=out, flush=True)
        elif isinstance(msg, Status):
            print(f"status: up {msg.uptime_s:.0f} s, {msg.n_streams} streams, frames in {msg.frames_in} "
                  f"out {msg.frames_out}, {sum(msg.drops.values())} dropped", file=out, flush=True)
        if args.count is not None and n >= args.count:
            return


def _run_terminal(mon: Monitor, out: TextIO, args: argparse.Namespace, stop: threading.Event) -> None:
    encoding = (getattr(out, "encoding", None) or "").lower().replace("-", "")
    view = TerminalView(mon.endpoint, unicode=encoding == "utf8")
    deadline = None if args.duration_s is None else time.perf_counter() + args.duration_s
    last_draw, dirty = 0.0, True
    out.write("\x1b[?25l\x1b[2J")  # hide the cursor, clear once; later frames overwrite in place
    try:
        while not stop.is_set() and (deadline is None or time.perf_counter() < deadline):
            msg = mon.recv(REFRESH_S)
            if msg is not None:
                view.update(msg)
                dirty = True
            now = time.perf_counter()
            done = args.count is not None and view.n_messages >= args.count
            if dirty and (now - last_draw >= REFRESH_S or done):
                width, height = shutil.get_terminal_size()
                lines = [line[:width] for line in view.render(sum(mon.n_refused.values()))][: height - 1]
                out.write("\x1b[H" + "".join(f"{line}\x1b[K\n" for line in lines) + "\x1b[J")
                out.flush()
                last_draw, dirty = now, False
            if done:
                return
    finally:
        out.write("\x1b[?25h")
        out.flush()
