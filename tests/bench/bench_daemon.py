"""Benchmark (not a test): the daemon's frame-in -> rank-out latency and sustained throughput.

Starts ``motionwords serve`` as a child process on loopback ports, then:

1. latency: N streams at 120 Hz, paced in real time for ``--seconds``; reports p50/p99 of
   the ``latency_ms`` field of every rank message (measured with the daemon's clock, from the
   frame's arrival to the rank's encoding), for N = 1 and 16;
2. throughput: 16 streams sent as fast as the daemon takes them (XPUB with NODROP: the sender
   is held back by ZeroMQ's flow control, nothing is dropped), reporting the frames per second
   the daemon processed according to its own ``status`` counters, and its drops; on Linux also
   the daemon's CPU time per frame (from ``/proc``), which other load on a shared machine
   disturbs far less than the wall-clock rate.

Usage::

    python tests/bench/bench_daemon.py [--index INDEX | --library DIR] [--seconds 10] [--quick]

(bench_ingest.py measures all of this and more against the transport ceiling; this older
script stays for its two quick figures, and its helpers serve the other scripts.)

Without ``--index`` it builds one from ``../shared/data/bandai1`` (or the demo library when
that is absent). Figures are printed, never asserted: this machine is noisy.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

from motionwords.clients import synth
from motionwords.clients.control import request
from motionwords.clients.schedule import load_sources
from motionwords.protocol import wire
from motionwords.protocol.messages import Frame, Rank

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _bandai() -> Path:
    """bandai1 beside the repository (../shared/data), else $MOTIONWORDS_DATA, else /work/shared/data."""
    for base in (ROOT.parent / "shared" / "data", Path(os.environ.get("MOTIONWORDS_DATA", "/nonexistent")),
                 Path("/work/shared/data")):
        if (base / "bandai1").is_dir():
            return base / "bandai1"
    return ROOT.parent / "shared" / "data" / "bandai1"


BANDAI = _bandai()
PORTS = {"frames": 25770, "results": 25771, "control": 25772}  # main() picks free ones


def free_ports(n: int) -> list[int]:
    """n loopback TCP ports free at the moment (bound, read, closed)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def build(args, work: Path) -> Path:
    from motionwords.daemon.build import build_index
    from motionwords.daemon.config import load_config

    if args.index:
        return Path(args.index)
    library = Path(args.library) if args.library else BANDAI
    labels = library / "labels.csv"
    if not library.is_dir():
        library = work / "demo"
        synth.write_library(library, synth.library_specs(4))
        labels = library / "labels.csv"
    index = work / "index"
    config = load_config(None, {"build.cache_dir": str(work / "cache")})
    build_index([library], index, config.build, labels_csv=labels, progress=None)
    print(f"index built from {library}")
    return index


def library_dir(args, work: Path) -> Path:
    """The clips the streams replay: ``--library``, else bandai1, else the demo library ``build`` wrote."""
    if args.library:
        return Path(args.library)
    return BANDAI if BANDAI.is_dir() else work / "demo"


def resample_to_120(source):
    """Positions of the source at 120 Hz (linear in time), so every stream is a 120 Hz sender."""
    n = source.n_frames
    t_src = np.arange(n) * source.frame_time_s
    t_new = np.arange(0, t_src[-1], 1 / 120)
    flat = source.positions.reshape(n, -1)
    out = np.empty((t_new.size, flat.shape[1]), np.float32)
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t_new, t_src, flat[:, j])
    return out.reshape(t_new.size, *source.positions.shape[1:])


def encoded_frames(sources, n_streams: int, n_frames: int) -> list[list[list[bytes]]]:
    per_stream = []
    for k in range(n_streams):
        src = sources[k % len(sources)]
        pos = resample_to_120(src)
        frames = []
        for i in range(n_frames):
            f = Frame(stream=f"bench-{k}", seq=i, t=i / 120.0, positions=pos[i % len(pos)], joints=src.joints)
            frames.append(wire.encode(f))
        per_stream.append(frames)
    return per_stream


def start_daemon(index: Path, work: Path, max_rate: float) -> subprocess.Popen:
    return machine.start_serve(index, PORTS, f"streams.max_frame_rate_hz={max_rate}")


def latency_run(ctx, frames, seconds: float) -> list[float]:
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, wire.RANK_TOPIC_PREFIX)
    sub.connect(f"tcp://127.0.0.1:{PORTS['results']}")
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 100_000)
    pub.connect(f"tcp://127.0.0.1:{PORTS['frames']}")
    time.sleep(0.5)  # bench only: let both connections settle before the clock starts
    n = min(int(seconds * 120), len(frames[0]))
    latencies: list[float] = []
    t0 = time.perf_counter()
    for i in range(n):
        due = t0 + i / 120.0
        while (now := time.perf_counter()) < due:
            if sub.poll(max(0, int((due - now) * 1000))):
                while True:
                    try:
                        msg = wire.decode(sub.recv_multipart(zmq.NOBLOCK))
                    except zmq.Again:
                        break
                    if isinstance(msg, Rank):
                        latencies.append(msg.latency_ms)
        for stream in frames:
            pub.send_multipart(stream[i])
    sub.close(0)
    pub.close(0)
    return latencies


def status(ctx) -> dict:
    return request(f"tcp://127.0.0.1:{PORTS['control']}", "status", timeout_ms=5000, context=ctx).result


def cpu_s(pid: int) -> tuple[float, float] | None:
    """User + system CPU seconds of process ``pid`` so far: its main thread (the service loop)
    and all its threads (libzmq's I/O thread too); Linux ``/proc`` only, else None."""
    def read(path: str) -> float:
        # After the ")" closing the command name: state is field 3, utime and stime 14 and 15.
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    try:
        return read(f"/proc/{pid}/task/{pid}/stat"), read(f"/proc/{pid}/stat")
    except OSError:
        return None


def throughput_run(ctx, frames, seconds: float, pid: int) -> tuple[float, dict, tuple[float, float] | None]:
    pub = ctx.socket(zmq.XPUB)
    pub.setsockopt(zmq.XPUB_NODROP, 1)
    pub.setsockopt(zmq.SNDHWM, 1000)
    pub.connect(f"tcp://127.0.0.1:{PORTS['frames']}")
    pub.recv()  # the daemon's subscription
    before = status(ctx)
    cpu_before = cpu_s(pid)
    t0 = time.perf_counter()
    i = 0
    n = len(frames[0])
    while time.perf_counter() - t0 < seconds and i < n:
        for stream in frames:
            while True:
                try:
                    pub.send_multipart(stream[i], zmq.NOBLOCK)
                    break
                except zmq.Again:
                    time.sleep(0.0002)
        i += 1
    # Wait for the daemon to finish what is queued, then read its counters.
    sent = i * len(frames)
    while status(ctx)["frames_in"] - before["frames_in"] < sent and time.perf_counter() - t0 < seconds + 30:
        time.sleep(0.05)
    elapsed = time.perf_counter() - t0
    after = status(ctx)
    cpu_after = cpu_s(pid)
    pub.close(0)
    processed = after["frames_in"] - before["frames_in"]
    drops = {k: v - before["drops"].get(k, 0) for k, v in after["drops"].items() if v - before["drops"].get(k, 0)}
    # The daemon idles (polls) while waiting for the last status: that CPU is counted too.
    cpu_us = None
    if cpu_before is not None and cpu_after is not None:
        cpu_us = tuple((a - b) / processed * 1e6 for a, b in zip(cpu_after, cpu_before))
    return processed / elapsed, drops, cpu_us


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--index")
    parser.add_argument("--library")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--quick", action="store_true", help="3 s runs (--seconds 3)")
    args = parser.parse_args()
    if args.quick:
        args.seconds = 3.0
    print(machine.describe())
    PORTS.update(zip(("frames", "results", "control"), free_ports(3)))
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        index = build(args, work)
        library = library_dir(args, work)
        sources = load_sources(sorted(library.glob("*.bvh"))[:16])
        ctx = zmq.Context()
        proc = start_daemon(index, work, max_rate=1e6)
        try:
            for n_streams in (1, 16):
                frames = encoded_frames(sources, n_streams, int(args.seconds * 120) + 1)
                lat = latency_run(ctx, frames, args.seconds)
                q = np.percentile(lat, [50, 99]) if lat else [float("nan")] * 2
                print(f"latency {n_streams:2d} x 120 Hz: {len(lat)} ranks, p50 {q[0]:.3f} ms, p99 {q[1]:.3f} ms, "
                      f"mean {statistics.fmean(lat) if lat else float('nan'):.3f} ms")
            frames = encoded_frames(sources, 16, 120 * 60)
            fps, drops, cpu_us = throughput_run(ctx, frames, args.seconds, proc.pid)
            cpu = "" if cpu_us is None else (f"; daemon CPU {cpu_us[0]:.1f} us/frame in the service loop "
                                             f"(= {1e6 / cpu_us[0]:,.0f} frames/CPU-s), {cpu_us[1]:.1f} in all threads")
            print(f"throughput 16 streams, as fast as taken: {fps:,.0f} frames/s processed{cpu}; "
                  f"drops {drops or 'none'}")
            print(machine.load_note() + " (at the end)")
        finally:
            proc.terminate()
            proc.wait(10)
            ctx.term()


if __name__ == "__main__":
    main()
