"""``motionwords replay``: stream BVH files to a daemon as live motion sources, over ZeroMQ or OSC.

Each file becomes one stream (one performer) whose joints' world positions are sent frame
by frame, paced in real time from the file's frame time, or faster. The pure part (reading
files into sources, and the time-ordered schedule of ``(due_s, Frame)`` with seq, stream
time, drops and jitter) lives in :mod:`motionwords.clients.schedule`; here the
:class:`Replayer` only waits and sends (an XPUB, so it can wait for the daemon's
subscription, or a UDP socket for OSC), plus the ``replay`` command line. Everything
crosses the wire through ``motionwords.protocol``: this module never imports the daemon.
"""

from __future__ import annotations

import argparse
import logging
import math
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import zmq

from motionwords.clients import command
from motionwords.clients.control import request
from motionwords.clients.curve import CurveClient
from motionwords.clients.curve import add_arguments as add_curve_arguments
from motionwords.clients.curve import from_args as curve_from_args
from motionwords.clients.schedule import FrameSchedule, Source, frame_schedule, load_sources
from motionwords.clients.signals import stop_on_signals
from motionwords.protocol import endpoints, osc, wire
from motionwords.protocol.errors import MotionwordsError, ProtocolError, UsageError
from motionwords.protocol.messages import Frame

__all__ = ["DEFAULT_FRAMES_ENDPOINT", "ReplayStats", "Replayer", "parse_host_port", "add_arguments", "run",
           "main"]

log = logging.getLogger(__name__)

DEFAULT_FRAMES_ENDPOINT = "tcp://127.0.0.1:5770"
#: Real time: a live source never waits; past this many queued messages the PUB drops
#: (about 2 s of four 120 Hz performers), as a mocap system would on a congested link.
REALTIME_SNDHWM = 1000
#: ``--fast``: the in-flight window. The socket is set to XPUB_NODROP, so a full queue
#: makes the send wait instead of dropping: at most this many frames queue here, plus
#: the kernel's TCP buffers, plus the daemon's receive HWM (1000 by default).
FAST_SNDHWM = 100
#: ``--fast``: a send blocked this long (daemon hung) is given up and counted as lost.
FAST_STALL_S = 5.0
#: ``--fast`` over OSC: UDP has no backpressure, so frames are capped at this rate.
FAST_OSC_FRAMES_PER_S = 2000.0
#: On close, queued frames get this long to reach the daemon before they are discarded.
FLUSH_LINGER_MS = 2000
_MAX_UDP_BYTES = 65_507


@dataclass(slots=True)
class ReplayStats:
    """What a replay did. ``n_dropped`` were left out on purpose (``--drop``); ``n_lost``
    could not be sent (OSC socket error, or a ``--fast`` send stalled past FAST_STALL_S);
    ``max_late_ms`` is the worst lag of a real-time send behind its due time."""

    n_streams: int = 0
    n_sent: int = 0
    n_dropped: int = 0
    n_lost: int = 0
    elapsed_s: float = 0.0
    max_late_ms: float = 0.0
    subscribed: bool | None = None

    def summary(self) -> str:
        rate = self.n_sent / self.elapsed_s if self.elapsed_s > 0 else 0.0
        line = (f"replay: {self.n_streams} stream{'s' * (self.n_streams != 1)}, {self.n_sent} frames sent, "
                f"{self.n_dropped} dropped on purpose, {self.n_lost} lost, {self.elapsed_s:.2f} s "
                f"({rate:.0f} frames/s, max {self.max_late_ms:.1f} ms late)")
        return line + (" [no subscriber seen]" if self.subscribed is False else "")


# --------------------------------------------------------------------------- sending


def parse_host_port(text: str) -> tuple[str, int]:
    """An OSC destination ``"HOST:PORT"`` (``"[::1]:5773"`` for IPv6) -> ``(host, port)``, port 1..65535.

    >>> parse_host_port("127.0.0.1:5773")
    ('127.0.0.1', 5773)
    """
    return endpoints.parse_host_port(text, key="OSC destination", port_zero=False, error=MotionwordsError)


class _ZmqSender:
    """An XPUB connected to the daemon's frames SUB.

    XPUB rather than PUB because it sees subscriptions: ZeroMQ drops what a PUB sends before
    the subscriber's subscription has arrived (the slow joiner), and waiting for that
    subscription is exact where a fixed sleep only guesses.
    """

    def __init__(self, endpoint: str, fast: bool, context: zmq.Context | None,
                 curve: CurveClient | None = None) -> None:
        self.fast = fast
        self.own_context = context is None
        self.context = context or zmq.Context()
        self.sock = self.context.socket(zmq.XPUB)
        self.sock.setsockopt(zmq.LINGER, FLUSH_LINGER_MS)
        self.sock.setsockopt(zmq.SNDHWM, FAST_SNDHWM if fast else REALTIME_SNDHWM)
        if fast:
            self.sock.setsockopt(zmq.XPUB_NODROP, 1)  # a full window makes send raise Again: we wait
        if curve is not None:
            curve.apply(self.sock)
        try:
            self.sock.connect(endpoint)
        except zmq.ZMQError as exc:
            self.close()
            raise MotionwordsError(f"cannot connect to {endpoint!r}: {exc}") from exc
        self.endpoint = endpoint

    def wait_subscribed(self, wait_s: float, stop: threading.Event) -> bool:
        deadline = time.perf_counter() + wait_s
        while not stop.is_set():
            left_ms = (deadline - time.perf_counter()) * 1000.0
            if left_ms <= 0:
                return False
            if self.sock.poll(math.ceil(min(left_ms, 100.0)), zmq.POLLIN):
                note = self.sock.recv()  # b"\x01" + prefix; the daemon subscribes to b"frame/"
                prefix, frames = note[1:], wire.FRAME_TOPIC_PREFIX
                if note[:1] == b"\x01" and (frames.startswith(prefix) or prefix.startswith(frames)):
                    return True
        return False

    def send(self, frame: Frame, stop: threading.Event) -> bool:
        parts = wire.encode(frame)
        if not self.fast:
            try:
                self.sock.send_multipart(parts, zmq.NOBLOCK)  # a full PUB queue drops, never blocks
            except zmq.Again:
                return False
            return True
        blocked_since = None
        while True:
            try:
                self.sock.send_multipart(parts, zmq.NOBLOCK)
                return True
            except zmq.Again:
                # XPUB's POLLOUT is always set, so there is nothing to poll on: back off briefly.
                now = time.perf_counter()
                blocked_since = blocked_since or now
                if stop.is_set() or now - blocked_since > FAST_STALL_S:
                    return False
                time.sleep(0.0005)

    def close(self) -> None:
        self.sock.close(linger=FLUSH_LINGER_MS)
        if self.own_context:
            self.context.term()  # waits for the queued frames, at most FLUSH_LINGER_MS


class _OscSender:
    """A plain UDP socket sending each frame as one bundle (plain messages if it is too big)."""

    def __init__(self, destination: str | tuple[str, int]) -> None:
        host, port = parse_host_port(destination) if isinstance(destination, str) else destination
        try:
            family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as exc:
            raise MotionwordsError(f"cannot resolve OSC destination {host!r}: {exc}") from exc
        self.address: tuple[str, int] | tuple[str, int, int, int] | tuple[int, bytes] = address
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.endpoint = f"udp://{host}:{port}"
        self.n_errors = 0

    def send(self, frame: Frame, stop: threading.Event) -> bool:
        datagram = osc.frame_bundle(frame)
        datagrams = [datagram] if len(datagram) <= _MAX_UDP_BYTES else osc.frame_messages(frame)
        try:
            for d in datagrams:
                self.sock.sendto(d, self.address)
        except OSError as exc:
            self.n_errors += 1
            if self.n_errors == 1 or self.n_errors % 1000 == 0:
                log.warning("OSC send to %s failed (%d so far): %s", self.endpoint, self.n_errors, exc)
            return False
        return True

    def close(self) -> None:
        self.sock.close()


class Replayer:
    """Sends :class:`Source` frames to a daemon, paced by :func:`frame_schedule`.

    Parameters
    ----------
    endpoint : str
        The daemon's frames endpoint (it binds a SUB; we connect).
    osc : str or (str, int), optional
        ``"HOST:PORT"``: send OSC bundles over UDP there instead of ZeroMQ.
    control : str, optional
        The daemon's control endpoint: if given, ``ping`` it first and fail if nobody answers.
    connect_wait_s : float
        How long to wait for the daemon's subscription before sending anyway (ZeroMQ only;
        returns as soon as it arrives). Frames sent before it arrives are lost.
    control_timeout_ms : int
        Timeout of the ping.
    context : zmq.Context, optional
        Shared context (tests, the demo); by default one is created and terminated per run.
    curve : CurveClient, optional
        Keys for a daemon with CURVE on (``security.curve``), for the frames and control sockets.
    """

    def __init__(self, endpoint: str = DEFAULT_FRAMES_ENDPOINT, osc: str | tuple[str, int] | None = None, *,
                 control: str | None = None, connect_wait_s: float = 1.0, control_timeout_ms: int = 1500,
                 context: zmq.Context | None = None, curve: CurveClient | None = None) -> None:
        self.endpoint = endpoint
        self.curve = curve
        self.osc = osc
        self.control = control
        self.connect_wait_s = connect_wait_s
        self.control_timeout_ms = control_timeout_ms
        self.context = context

    def run(self, sources: Sequence[Source], *, speed: float = 1.0, fast: bool = False, loop: bool = False,
            duration_s: float | None = None, drop: float = 0.0, jitter_ms: float = 0.0, seed: int | None = None,
            stop: threading.Event | None = None) -> ReplayStats:
        """Replay ``sources`` until they end, ``duration_s`` passes, or ``stop`` is set.

        ``fast`` ignores due times (ZeroMQ: as fast as the in-flight window of FAST_SNDHWM
        frames allows; OSC: at most FAST_OSC_FRAMES_PER_S). Other parameters as in
        :func:`frame_schedule`.

        Raises
        ------
        motionwords.clients.control.NoAnswer
            ``control`` was given and no daemon answered the ping.
        MotionwordsError
            A parameter out of range.
        """
        schedule = frame_schedule(sources, speed, loop, duration_s, drop, jitter_ms, seed)
        stop = stop or threading.Event()
        if self.control is not None:
            self._ping()
        sender = (_OscSender(self.osc) if self.osc is not None
                  else _ZmqSender(self.endpoint, fast, self.context, self.curve))
        stats = ReplayStats(n_streams=len(sources))
        try:
            if isinstance(sender, _ZmqSender):
                stats.subscribed = sender.wait_subscribed(self.connect_wait_s, stop)
                if not stats.subscribed:
                    log.warning("no subscriber on %s after %.1f s (is the daemon running?); sending "
                                "anyway, frames are lost until it connects", self.endpoint, self.connect_wait_s)
            log.info("replaying %d streams to %s%s", len(sources), sender.endpoint, " (fast)" if fast else "")
            self._loop(schedule, sender, stats, fast, stop)
        finally:
            sender.close()
        stats.n_dropped = schedule.n_dropped
        return stats

    def _ping(self) -> None:
        assert self.control is not None  # run() pings only when a control endpoint is given
        ctx = self.context or zmq.Context()  # not Context.instance(): leave no global context behind
        try:
            reply = request(self.control, "ping", timeout_ms=self.control_timeout_ms, context=ctx, curve=self.curve)
        except ProtocolError as exc:
            raise MotionwordsError(f"{self.control} answered, but not as a motionwords daemon: {exc}") from exc
        finally:
            if self.context is None:
                ctx.term()
        if not reply.ok:
            raise MotionwordsError(f"the daemon on {self.control} refused ping: {reply.error}")

    def _loop(self, schedule: FrameSchedule, sender: _ZmqSender | _OscSender, stats: ReplayStats, fast: bool,
              stop: threading.Event) -> None:
        t0 = time.perf_counter()
        next_report = t0 + 10.0
        rate_cap = fast and isinstance(sender, _OscSender)
        for due_s, frame in schedule:
            if rate_cap:
                due_s = (stats.n_sent + stats.n_lost) / FAST_OSC_FRAMES_PER_S
            if not fast or rate_cap:
                # Due times are absolute from t0, so oversleeping once never accumulates.
                wait_s = t0 + due_s - time.perf_counter()
                if wait_s > 0 and stop.wait(wait_s):
                    break
                if not rate_cap:
                    stats.max_late_ms = max(stats.max_late_ms, (time.perf_counter() - t0 - due_s) * 1000.0)
            if stop.is_set():
                break
            if sender.send(frame, stop):
                stats.n_sent += 1
            else:
                stats.n_lost += 1
            now = time.perf_counter()
            if now >= next_report:
                log.info("%.0f s: %d frames sent, %d lost", now - t0, stats.n_sent, stats.n_lost)
                next_report = now + 10.0
        stats.elapsed_s = time.perf_counter() - t0


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``motionwords replay`` flags."""
    parser.add_argument("files", nargs="+", metavar="FILES_OR_DIRS", help="BVH files or folders (one stream each)")
    parser.add_argument("--endpoint", type=command.zmq_endpoints, default=DEFAULT_FRAMES_ENDPOINT,
                        help=f"daemon frames endpoint (default {DEFAULT_FRAMES_ENDPOINT})")
    parser.add_argument("--osc", metavar="HOST:PORT", help="send OSC bundles over UDP there instead of ZeroMQ")
    parser.add_argument("--control", type=command.zmq_endpoints, metavar="ENDPOINT",
                        help="ping the daemon's control endpoint first")
    parser.add_argument("--speed", type=command.number_in(lo=0.0, lo_open=True), default=1.0, metavar="F",
                        help="playback rate (default 1)")
    parser.add_argument("--fast", action="store_true", help="as fast as the daemon takes them (bounded window)")
    parser.add_argument("--loop", action="store_true", help="start each file over at its end (seq and t go on)")
    parser.add_argument("--start-s", type=command.number_in(lo=0.0), default=0.0, metavar="S",
                        help="skip the first S seconds")
    parser.add_argument("--stream", metavar="ID", help="stream id (one file) or prefix ID-1, ID-2... (several)")
    parser.add_argument("--units", default="auto", choices=("auto", "unknown", "m", "cm", "mm", "in"),
                        help="units to declare (default auto: guessed from body height, else unknown)")
    parser.add_argument("--drop", type=command.number_in(lo=0.0, hi=1.0, hi_open=True), default=0.0, metavar="P",
                        help="drop frames with probability P")
    parser.add_argument("--jitter-ms", type=command.number_in(lo=0.0), default=0.0, metavar="MS",
                        help="random send delay up to MS")
    parser.add_argument("--seed", type=command.non_negative_int, help="seed for --drop and --jitter-ms")
    parser.add_argument("--duration-s", type=command.number_in(lo=0.0, lo_open=True), metavar="S",
                        help="send S seconds of motion per stream")
    parser.add_argument("--connect-wait-s", type=command.number_in(lo=0.0), default=1.0, metavar="S",
                        help="wait up to S for the daemon's subscription (default 1)")
    parser.add_argument("--ping-timeout-ms", type=command.positive_int, default=1500, metavar="MS",
                        help="--control ping timeout (default 1500)")
    parser.add_argument("--quiet", action="store_true", help="no progress and no summary line")
    add_curve_arguments(parser)


def main(argv: list[str] | None = None) -> int:
    """``motionwords replay`` on its own; exit 0 (done or interrupted), 1 (no daemon answers ``--control``,
    a file that cannot be read) or 2 (usage)."""
    return command.run_main("motionwords replay", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Replay the files until they end (or ``--loop`` until Ctrl-C); 0, or raise for the exit code."""
    if args.osc is not None:  # a bad destination fails before the files are read
        endpoints.parse_host_port(args.osc, key="--osc", port_zero=False, error=UsageError)
    sources = load_sources(args.files, args.stream, args.start_s, args.units)
    replayer = Replayer(args.endpoint, osc=args.osc, control=args.control, connect_wait_s=args.connect_wait_s,
                        control_timeout_ms=args.ping_timeout_ms, curve=curve_from_args(args))
    stop = threading.Event()
    level = log.level
    if args.quiet:
        log.setLevel(logging.WARNING)
    try:
        with stop_on_signals(stop):
            stats = replayer.run(sources, speed=args.speed, fast=args.fast, loop=args.loop,
                                 duration_s=args.duration_s, drop=args.drop, jitter_ms=args.jitter_ms,
                                 seed=args.seed, stop=stop)
    finally:
        log.setLevel(level)
    if not args.quiet:
        print(stats.summary(), flush=True)
    return 0
