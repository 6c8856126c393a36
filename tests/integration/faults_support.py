"""Shared by the fault tests (test_faults*.py) and the soak script: ``motionwords serve`` as a
real child process on loopback ports, paced senders, a results collector, and /proc readings.

Not a test module. Sockets are real (ZeroMQ on 127.0.0.1, LINGER 0), every receive polls with
a timeout, and the daemon's log goes to a file (a pipe nobody reads would fill and block it).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zmq

from motionwords.clients import synth
from motionwords.clients.control import NoAnswer, request
from motionwords.protocol import wire
from motionwords.protocol.bvh import read_bvh
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import ControlReply, Event, Frame, Rank

READY_TIMEOUT_S = 30.0


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port nothing listens on now (TCP or UDP); the daemon binds it a moment later."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class DaemonProcess:
    """``motionwords serve`` as a child process; the same ports across :meth:`start` calls."""

    index: Path
    workdir: Path
    settings: dict[str, str] = field(default_factory=dict)
    ports: dict[str, int] = field(default_factory=dict)
    proc: subprocess.Popen | None = None

    def __post_init__(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        if not self.ports:
            self.ports = {"frames": free_port(), "results": free_port(), "control": free_port(),
                          "osc": free_port(socket.SOCK_DGRAM)}
        self.log_path = self.workdir / "daemon.log"

    def endpoint(self, name: str) -> str:
        return f"tcp://127.0.0.1:{self.ports[name]}"

    @property
    def osc(self) -> tuple[str, int]:
        return "127.0.0.1", self.ports["osc"]

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def command(self) -> list[str]:
        sets = {"zmq.frames": f'"{self.endpoint("frames")}"', "zmq.results": f'"{self.endpoint("results")}"',
                "zmq.control": f'"{self.endpoint("control")}"', "osc.listen": f'"127.0.0.1:{self.ports["osc"]}"',
                "osc.destinations": "[]", "service.status_interval_s": "0.2", **self.settings}
        cmd = [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(self.index)]
        for key, value in sets.items():
            cmd += ["--set", f"{key}={value}"]
        return cmd

    def start(self) -> DaemonProcess:
        """Start the process and return once it answers ``ping``."""
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"the daemon exited {self.proc.returncode}:\n{self.log_text()[-3000:]}")
            try:
                if self.ctl("ping", timeout_ms=200).ok:
                    return self
            except NoAnswer:
                pass
        raise AssertionError(f"the daemon never answered ping:\n{self.log_text()[-3000:]}")

    def ctl(self, cmd: str, timeout_ms: int = 5000, **args) -> ControlReply:
        ctx = zmq.Context()
        try:
            return request(self.endpoint("control"), cmd, args, timeout_ms=timeout_ms, context=ctx)
        finally:
            ctx.destroy(linger=0)

    def kill(self) -> None:
        """SIGKILL: no cleanup, no end events, as a crash or the OOM killer would."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> int | None:
        """SIGTERM and wait; kills after 15 s. Returns the exit code (None if it was not running)."""
        if self.proc is None or self.proc.poll() is not None:
            return None if self.proc is None else self.proc.returncode
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def rss_kb(self) -> int:
        return proc_rss_kb(self.pid)

    def n_fds(self) -> int:
        return len(os.listdir(f"/proc/{self.pid}/fd"))


def proc_rss_kb(pid: int) -> int:
    """Resident set size of a process, KiB (Linux /proc)."""
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


# --------------------------------------------------------------------------- motion

@dataclass(frozen=True)
class Motion:
    """Joint positions of a clip, looped by :meth:`frame` (seq and t go on past its end)."""

    joints: tuple[str, ...]
    positions: np.ndarray  # float32 (n_frames, n_joints, 3)
    frame_time_s: float

    @classmethod
    def from_bvh(cls, path: Path) -> Motion:
        motion = read_bvh(path)
        return cls(tuple(motion.skeleton.names), forward_kinematics(motion).astype(np.float32), motion.frame_time_s)

    @classmethod
    def from_spec(cls, spec: synth.ClipSpec) -> Motion:
        motion = synth.generate(spec)
        return cls(tuple(motion.skeleton.names), forward_kinematics(motion).astype(np.float32), motion.frame_time_s)

    def frame(self, stream: str, i: int, *, seq: int | None = None, t: float | None = None,
              joints: tuple[str, ...] | None = None) -> Frame:
        return Frame(stream=stream, seq=i if seq is None else seq, t=i * self.frame_time_s if t is None else t,
                     positions=self.positions[i % len(self.positions)], joints=joints or self.joints)

    def at_rate(self, rate_hz: float) -> Motion:
        """The same motion resampled (linearly in time) to ``rate_hz``."""
        n = len(self.positions)
        t_src = np.arange(n) * self.frame_time_s
        t_new = np.arange(0.0, t_src[-1], 1.0 / rate_hz)
        flat = self.positions.reshape(n, -1)
        out = np.stack([np.interp(t_new, t_src, flat[:, j]) for j in range(flat.shape[1])], axis=1)
        return Motion(self.joints, out.reshape(len(t_new), *self.positions.shape[1:]).astype(np.float32),
                      1.0 / rate_hz)


class PacedSender(threading.Thread):
    """Sends ``frames()`` (an iterator of Frame or raw multipart lists) on a PUB, ``rate`` per second.

    Paced by absolute due times, so one late send never accumulates. ``n_sent`` counts sends.
    """

    def __init__(self, context: zmq.Context, endpoint: str, frames: Iterator[Frame | list[bytes]], rate: float,
                 name: str = "sender") -> None:
        super().__init__(name=name, daemon=True)
        self.sock = context.socket(zmq.PUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, 100_000)
        self.sock.connect(endpoint)
        self.frames = frames
        self.rate = rate
        self.stop_event = threading.Event()
        self.n_sent = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            t0 = time.perf_counter()
            for i, item in enumerate(self.frames):
                wait = t0 + i / self.rate - time.perf_counter()
                if wait > 0 and self.stop_event.wait(wait):
                    break
                if self.stop_event.is_set():
                    break
                parts = wire.encode(item) if isinstance(item, Frame) else item
                try:
                    self.sock.send_multipart(parts, zmq.NOBLOCK)
                    self.n_sent += 1
                except zmq.Again:
                    pass
        except BaseException as exc:  # surfaced by stop()
            self.error = exc
        finally:
            self.sock.close(linger=0)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(10)
        if self.error is not None:
            raise self.error


@dataclass
class Received:
    at_s: float  # time.monotonic() at arrival
    msg: Rank | Event


class Collector(threading.Thread):
    """A SUB on the daemon's results, keeping every rank and event with its arrival time."""

    def __init__(self, context: zmq.Context, endpoint: str, topics: tuple[bytes, ...] = (wire.RANK_TOPIC_PREFIX,
                 wire.EVENT_TOPIC_PREFIX)) -> None:
        super().__init__(name="collector", daemon=True)
        self.sock = context.socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, 0)
        for topic in topics:
            self.sock.setsockopt(zmq.SUBSCRIBE, topic)
        self.sock.connect(endpoint)
        self.items: list[Received] = []
        self.n_bytes = 0
        self.lock = threading.Lock()
        self.stop_event = threading.Event()

    def run(self) -> None:
        try:
            while not self.stop_event.is_set():
                if not self.sock.poll(50):
                    continue
                while True:
                    try:
                        parts = self.sock.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    now = time.monotonic()
                    self.n_bytes += sum(len(p) for p in parts)
                    msg = wire.decode(parts)
                    if isinstance(msg, (Rank, Event)):
                        with self.lock:
                            self.items.append(Received(now, msg))
        finally:
            self.sock.close(linger=0)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(10)

    def ranks(self, stream: str, since_s: float = -1e18) -> list[Rank]:
        with self.lock:
            return [r.msg for r in self.items if isinstance(r.msg, Rank) and r.msg.stream == stream
                    and r.at_s >= since_s]

    def received(self, stream: str) -> list[Received]:
        with self.lock:
            return [r for r in self.items if isinstance(r.msg, Rank) and r.msg.stream == stream]

    def events(self, stream: str) -> list[Event]:
        with self.lock:
            return [r.msg for r in self.items if isinstance(r.msg, Event) and r.msg.stream == stream]

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.02)


def top_label(rank: Rank) -> str | None:
    return rank.results[0].label if rank.results else None


def hop_gaps(ranks: list[Rank], hop_s: float, frame_time_s: float) -> list[tuple[float, float]]:
    """Pairs of consecutive ranking times (stream clock) further apart than one hop and a frame:
    the hops whose ranking never arrived."""
    ts = sorted(r.t for r in ranks)
    return [(a, b) for a, b in zip(ts, ts[1:]) if b - a > hop_s + frame_time_s + 1e-6]


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")
