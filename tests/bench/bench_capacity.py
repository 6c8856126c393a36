"""Benchmark (not a test): how many 120 Hz streams one daemon holds at p99 <= 2 ms.

Starts ``motionwords serve`` as a child process (``limits.max_streams`` raised), then for each
stream count N sends N streams at 120 Hz in real time for ``--seconds`` and reports, over every
rank message:

- the daemon's own ``latency_ms`` (frame taken off its socket -> rank encoded), and
- the end-to-end latency on this machine's clock (frame sent by the sender -> rank received
  by the subscriber), which also counts the time frames wait in the socket when the daemon
  falls behind: the honest figure for "holds N streams".

A count is held when the end-to-end p99 is <= 2 ms and every frame sent was processed. The
sender, the subscriber and the daemon share the machine (2 cores here), so the sender's own
cost is included. Reuses ``bench_daemon.py``'s index and frame helpers.

    python tests/bench/bench_capacity.py [--counts 8,16,32,48,64,96] [--seconds 6]
    python tests/bench/bench_capacity.py --quick      # 16, 64 and 96 streams, 3 s each
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_daemon  # noqa: E402
import machine  # noqa: E402

from motionwords.clients.control import request  # noqa: E402
from motionwords.clients.schedule import load_sources  # noqa: E402
from motionwords.protocol import wire  # noqa: E402
from motionwords.protocol.messages import Rank  # noqa: E402

PORTS = {"frames": 26770, "results": 26771, "control": 26772}
P99_BUDGET_MS = 2.0


def start_daemon(index: Path, max_streams: int) -> subprocess.Popen:
    return machine.start_serve(index, PORTS, f"limits.max_streams={max_streams}", "streams.idle_timeout_s=2.0")


def run(ctx: zmq.Context, frames: list[list[list[bytes]]], seconds: float, tag: str, pid: int) -> dict[str, float]:
    """Send every stream's frames at 120 Hz; latencies of every rank (daemon's, end to end)."""
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, wire.RANK_TOPIC_PREFIX)
    sub.setsockopt(zmq.RCVHWM, 0)
    sub.connect(f"tcp://127.0.0.1:{PORTS['results']}")
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 0)
    pub.connect(f"tcp://127.0.0.1:{PORTS['frames']}")
    time.sleep(0.5)  # bench only: let both connections settle before the clock starts
    control = f"tcp://127.0.0.1:{PORTS['control']}"
    before = request(control, "status", timeout_ms=5000, context=ctx).result
    cpu_before = bench_daemon.cpu_s(pid)
    n = min(int(seconds * 120), len(frames[0]))
    sent_at = np.zeros(n)
    daemon_ms: list[float] = []
    e2e_ms: list[float] = []

    def take(wait_ms: int) -> None:
        if not sub.poll(wait_ms):
            return
        while True:
            try:
                parts = sub.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            now = time.perf_counter()
            msg = wire.decode(parts)
            if isinstance(msg, Rank) and msg.stream.startswith(tag):
                daemon_ms.append(msg.latency_ms)
                e2e_ms.append((now - sent_at[msg.seq]) * 1e3)

    t0 = time.perf_counter()
    wall_t0 = t0
    for i in range(n):
        due = t0 + i / 120.0
        while (now := time.perf_counter()) < due:
            take(max(0, int((due - now) * 1000)))
        # A rank answers the frame that completed its hop: all streams' frame i go out at once.
        sent_at[i] = time.perf_counter()
        for stream in frames:
            pub.send_multipart(stream[i])
    deadline = time.perf_counter() + 5.0
    while time.perf_counter() < deadline:
        take(200)
        after = request(control, "status", timeout_ms=5000, context=ctx).result
        if after["frames_in"] - before["frames_in"] >= n * len(frames):
            take(200)
            break
    cpu_after = bench_daemon.cpu_s(pid)
    wall_s = time.perf_counter() - wall_t0
    sub.close(0)
    pub.close(0)
    processed = after["frames_in"] - before["frames_in"]
    # The service loop's own CPU (its main thread), robust to other load on the machine: the
    # share of one core it used, and per frame.
    loop_cpu_s = (cpu_after[0] - cpu_before[0]) if cpu_before and cpu_after else float("nan")
    drops = sum(after["drops"].values()) - sum(before["drops"].values())
    q_d = np.percentile(daemon_ms, [50, 99]) if daemon_ms else [np.nan, np.nan]
    q_e = np.percentile(e2e_ms, [50, 99]) if e2e_ms else [np.nan, np.nan]
    return {"ranks": len(e2e_ms), "daemon_p50": q_d[0], "daemon_p99": q_d[1], "e2e_p50": q_e[0],
            "e2e_p99": q_e[1], "sent": n * len(frames), "processed": processed, "drops": drops,
            "loop_core_share": loop_cpu_s / wall_s, "loop_us_per_frame": loop_cpu_s / max(processed, 1) * 1e6}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--index")
    parser.add_argument("--library")
    parser.add_argument("--counts", default="8,16,32,48,64,96")
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--quick", action="store_true", help="--counts 16,64,96 --seconds 3")
    args = parser.parse_args()
    if args.quick:
        args.counts, args.seconds = "16,64,96", 3.0
    counts = [int(c) for c in args.counts.split(",")]
    print(machine.describe())
    PORTS.update(zip(("frames", "results", "control"), bench_daemon.free_ports(3)))
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        index = bench_daemon.build(args, work)
        library = bench_daemon.library_dir(args, work)
        sources = load_sources(sorted(library.glob("*.bvh"))[:16])
        ctx = zmq.Context()
        proc = start_daemon(index, sum(counts) + 8)
        rows = []
        try:
            for k, n_streams in enumerate(counts):
                tag = f"cap{k}-"
                frames = [[_retag(f, tag) for f in stream]
                          for stream in bench_daemon.encoded_frames(sources, n_streams, int(args.seconds * 120) + 1)]
                r = run(ctx, frames, args.seconds, tag, proc.pid)
                rows.append((n_streams, r))
                print(n_streams, r, file=sys.stderr, flush=True)
                time.sleep(3.0)  # the previous count's streams are evicted (idle 2 s)
        finally:
            proc.terminate()
            proc.wait(10)
            ctx.term()
    print("\n| streams x 120 Hz | frames/s | ranks | daemon p50 / p99 ms | end-to-end p50 / p99 ms | "
          "processed / sent | drops | service loop: share of a core, us/frame | held (e2e p99 <= 2 ms) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n_streams, r in rows:
        held = r["e2e_p99"] <= P99_BUDGET_MS and r["processed"] >= r["sent"] and r["drops"] == 0
        print(f"| {n_streams} | {n_streams * 120} | {r['ranks']} | {r['daemon_p50']:.2f} / {r['daemon_p99']:.2f} | "
              f"{r['e2e_p50']:.2f} / {r['e2e_p99']:.2f} | {r['processed']} / {r['sent']} | {r['drops']} | "
              f"{r['loop_core_share']:.2f}, {r['loop_us_per_frame']:.0f} | {'yes' if held else 'no'} |")
    print(machine.load_note() + " (at the end)")
    return 0


def _retag(parts: list[bytes], tag: str) -> list[bytes]:
    """Frames of ``bench-K`` renamed ``<tag>K`` (fresh streams for every count)."""
    msg = wire.decode(parts)
    from dataclasses import replace

    return wire.encode(replace(msg, stream=tag + msg.stream.split("-", 1)[1]))


if __name__ == "__main__":
    sys.exit(main())
