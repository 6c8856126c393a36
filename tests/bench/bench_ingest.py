"""Benchmark (not a test): daemon ingest against the transport ceiling, latency, CPU and memory (issue 14.1).

Starts ``motionwords serve`` as a child process on free loopback ports (ZeroMQ and OSC in),
with an index built from ``../shared/data/bandai1`` (``--library``; the demo library when
absent) or ``--index``, and measures in one run:

1. the transport ceiling: a child process binds a SUB socket with the daemon's options
   (``RCVHWM``, ``MAXMSGSIZE``) and does nothing but ``recv_multipart`` + the daemon's frame
   decoder (``wire.decode_frame``) on the very frames (16 streams, 120 Hz poses) the daemon
   gets next, sent by the same XPUB/NODROP loop (flow-controlled: nothing dropped); frames/s
   and CPU us/frame; and the same loop without the decode (``recv_multipart`` alone: what
   ZeroMQ and one Python process give, the ceiling of any decoder); the ceiling is measured
   again after the daemon's run and the mean of the two taken (other load drifts);
2. the daemon's sustained frames/s on the same frames (features, words, scoring, ranking and
   publishing included, counted by its ``status``), its CPU us per frame (``/proc``: the
   service-loop thread and all threads), and both as a share of the ceiling's;
3. latency at 120 Hz for 1, 16 and 64 streams (``--streams``), frames paced in real time for
   ``--seconds``, over ZeroMQ and over OSC (UDP bundles, ``osc.frame_bundle``): p50/p99/max
   of the rank's ``latency_ms`` (daemon clock: frame taken off the socket -> rank encoded) and
   end to end (this process's clock: frame sent -> rank received), processed and dropped;
4. memory per stream: the daemon's RSS before and after the 64-stream run, / 64;
5. where the time goes, in this process without sockets (CPU time): ``wire.decode_frame``,
   ``StreamTable.handle_many`` over groups of 16 (one frame of each of 16 streams) and
   ``wire.encode`` of what it returns, us per frame; ``--profile`` adds cProfile's top
   entries of ``handle_many``.

Everything that depends on this (shared, noisy) machine is also printed as a ratio to a
figure of the same run. Usage::

    python tests/bench/bench_ingest.py [--index INDEX | --library DIR] [--seconds 4] [--profile]
    python tests/bench/bench_ingest.py --quick     # 2 s latency runs, 3 s throughput: ~1.5 min

Only public names are used; where a refactor moves one (the frame decoder, ``Engine``, the
frames socket's high-water mark), ``_api()`` below looks in the old and the new place.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_daemon  # noqa: E402
import machine  # noqa: E402
from bench_osc import udp_drops  # noqa: E402

from motionwords.clients.schedule import load_sources  # noqa: E402
from motionwords.daemon import service  # noqa: E402
from motionwords.protocol import osc, wire  # noqa: E402
from motionwords.protocol.limits import Limits  # noqa: E402
from motionwords.protocol.messages import Frame, Rank  # noqa: E402

TARGET_SHARE = 0.30
TARGET_P99_MS = 2.0


def frame_decoder():
    """The daemon's decoder for its frames socket, ``(parts, limits) -> Frame``."""
    fn = getattr(wire, "decode_frame", None)
    return fn if fn is not None else wire.decode


def frames_rcvhwm() -> int:
    """The daemon's frames socket RCVHWM (service.FRAMES_RCVHWM; 20,000 when it moves)."""
    return int(getattr(service, "FRAMES_RCVHWM", 20_000))


def engine_class():
    """``Engine`` (a loaded index): daemon/loaded_index.py (issue 13) or daemon/streams.py."""
    try:
        from motionwords.daemon.loaded_index import Engine
    except ImportError:
        from motionwords.daemon.streams import Engine  # type: ignore[no-redef]
    return Engine


def frames_of(sources, n_streams: int, n_frames: int, tag: str) -> list[list[Frame]]:
    """n_streams streams of n_frames 120 Hz Frames (``<tag><k>``), poses of the library's clips."""
    cache: dict[int, np.ndarray] = {}
    out = []
    for k in range(n_streams):
        j = k % len(sources)
        if j not in cache:
            cache[j] = bench_daemon.resample_to_120(sources[j])
        pos, joints = cache[j], sources[j].joints
        out.append([Frame(stream=f"{tag}{k}", seq=i, t=i / 120.0, positions=pos[i % len(pos)], joints=joints)
                    for i in range(n_frames)])
    return out


def start_daemon(index: Path, osc_port: int, max_streams: int, osc_buffer: int | None = None) -> subprocess.Popen:
    return machine.start_serve(index, bench_daemon.PORTS, "osc.enabled=true", f'osc.listen="127.0.0.1:{osc_port}"',
                               f"limits.max_streams={max_streams}", "streams.max_frame_rate_hz=1000000.0",
                               "streams.idle_timeout_s=2.0",
                               *((f"osc.receive_buffer_bytes={osc_buffer}",) if osc_buffer else ()))


# --------------------------------------------------------------------------- ceiling

def ceiling_receiver(endpoint: str, n: int, decode: bool = True) -> None:
    """Child process: bind a SUB like the daemon's frames socket, take n frames, print JSON."""
    limits = Limits()
    decoder = frame_decoder()
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.RCVHWM, frames_rcvhwm())
    sub.setsockopt(zmq.MAXMSGSIZE, 16 * limits.max_message_bytes)
    sub.setsockopt(zmq.SUBSCRIBE, wire.FRAME_TOPIC_PREFIX)
    sub.bind(endpoint)
    print("ready", flush=True)
    got = 0
    cpu0, wall0 = None, time.perf_counter()
    while got < n:
        if not sub.poll(20_000):
            break
        while got < n:
            try:
                parts = sub.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            if cpu0 is None:
                cpu0, wall0 = time.process_time(), time.perf_counter()
            if decode:
                decoder(parts, limits)
            got += 1
    cpu, wall = time.process_time() - (cpu0 or 0.0), time.perf_counter() - wall0
    print(json.dumps({"got": got, "cpu_s": cpu, "wall_s": wall}), flush=True)
    sub.close(0)
    ctx.term()


def _send_flow_controlled(pub: zmq.Socket, encoded: list[list[list[bytes]]], seconds: float) -> int:
    """bench_daemon.throughput_run's sender: one frame of every stream per turn, NOBLOCK + retry."""
    t0 = time.perf_counter()
    i = 0
    n = len(encoded[0])
    while time.perf_counter() - t0 < seconds and i < n:
        for stream in encoded:
            while True:
                try:
                    pub.send_multipart(stream[i], zmq.NOBLOCK)
                    break
                except zmq.Again:
                    time.sleep(0.0002)
        i += 1
    return i * len(encoded)


def ceiling_run(ctx: zmq.Context, encoded: list[list[list[bytes]]], decode: bool = True) -> tuple[float, float]:
    """Frames/s and CPU us/frame of the bare receive + decode loop (sender here, receiver a child).

    Every frame is sent (flow-controlled); the child times its loop from its first frame to
    its last, so frames queued in the sockets' buffers do not flatter the rate.
    """
    endpoint = f"tcp://127.0.0.1:{bench_daemon.free_ports(1)[0]}"
    n_total = len(encoded) * len(encoded[0])
    child = subprocess.Popen([sys.executable, __file__, "--ceiling-receiver", endpoint, str(n_total),
                              "1" if decode else "0"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise SystemExit("ceiling receiver did not start")
        pub = ctx.socket(zmq.XPUB)
        pub.setsockopt(zmq.XPUB_NODROP, 1)
        pub.setsockopt(zmq.SNDHWM, 1000)
        pub.setsockopt(zmq.LINGER, 0)
        pub.connect(endpoint)
        pub.recv()  # its subscription
        _send_flow_controlled(pub, encoded, float("inf"))
        result = json.loads(child.stdout.readline())
        pub.close(0)
        return result["got"] / result["wall_s"], result["cpu_s"] / result["got"] * 1e6
    finally:
        child.wait(30)


# --------------------------------------------------------------------------- latency

def latency_run(ctx, frames: list[list[Frame]], seconds: float, pid: int, osc_addr=None) -> dict:
    """Pace every stream at 120 Hz over ZeroMQ (or OSC when osc_addr); latencies of every rank."""
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, wire.RANK_TOPIC_PREFIX)
    sub.setsockopt(zmq.RCVHWM, 0)
    sub.connect(f"tcp://127.0.0.1:{bench_daemon.PORTS['results']}")
    n = min(int(seconds * 120), len(frames[0]))
    if osc_addr is None:
        pub = ctx.socket(zmq.PUB)
        pub.setsockopt(zmq.SNDHWM, 0)
        pub.connect(f"tcp://127.0.0.1:{bench_daemon.PORTS['frames']}")
        payloads = [[wire.encode(f) for f in s[:n]] for s in frames]

        def send(k: int, i: int) -> None:
            pub.send_multipart(payloads[k][i])
    else:
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        payloads = [[osc.frame_bundle(f) for f in s[:n]] for s in frames]

        def send(k: int, i: int) -> None:
            udp.sendto(payloads[k][i], osc_addr)
    time.sleep(0.5)  # bench only: let the connections settle before the clock starts
    kernel_before = udp_drops(osc_addr[1]) if osc_addr is not None else None
    before = bench_daemon.status(ctx)
    cpu_before, wall_before = bench_daemon.cpu_s(pid), time.perf_counter()
    rss_before = machine.rss_mb(pid)
    tag = frames[0][0].stream[:-1]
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

    late_s = np.zeros(n)  # how late this sender starts each tick: is it the sender that cannot keep up?
    send_cpu_s = 0.0
    t0 = time.perf_counter()
    for i in range(n):
        due = t0 + i / 120.0
        while (now := time.perf_counter()) < due:
            take(max(0, int((due - now) * 1000)))
        sent_at[i] = time.perf_counter()
        late_s[i] = sent_at[i] - due
        cpu0 = time.process_time()
        for k in range(len(frames)):
            send(k, i)
        send_cpu_s += time.process_time() - cpu0
    deadline = time.perf_counter() + 5.0
    after = before
    while time.perf_counter() < deadline:
        take(200)
        after = bench_daemon.status(ctx)
        if after["frames_in"] - before["frames_in"] >= n * len(frames):
            take(200)
            break
    rss_after = machine.rss_mb(pid)
    kernel_after = udp_drops(osc_addr[1]) if osc_addr is not None else None
    cpu_after, wall_after = bench_daemon.cpu_s(pid), time.perf_counter()
    loop_cpu_s = cpu_after[0] - cpu_before[0] if cpu_before and cpu_after else float("nan")
    # A daemon that fell behind still has frames queued: let it drain (not timed) so that the
    # next run's counters and latencies are its own.
    catch_up_s = time.perf_counter()
    processed = after["frames_in"] - before["frames_in"]
    last = -1
    while processed < n * len(frames) and processed != last and time.perf_counter() - catch_up_s < 120.0:
        last = processed  # frames dropped (OSC over UDP) never arrive: stop once the count stands still
        take(1000)
        processed = bench_daemon.status(ctx)["frames_in"] - before["frames_in"]
    catch_up_s = time.perf_counter() - catch_up_s
    sub.close(0)
    if osc_addr is None:
        pub.close(0)
    else:
        udp.close()

    def q(values: list[float]) -> tuple[float, float, float]:
        return tuple(np.percentile(values, [50, 99, 100])) if values else (np.nan,) * 3

    return {"ranks": len(daemon_ms), "daemon": q(daemon_ms), "e2e": q(e2e_ms), "sent": n * len(frames),
            "processed": after["frames_in"] - before["frames_in"],
            "drops": sum(after["drops"].values()) - sum(before["drops"].values()),
            "rss_delta_mb": rss_after - rss_before, "catch_up_s": catch_up_s,
            "late_ms": tuple(np.percentile(late_s * 1e3, [99, 100])), "send_us": send_cpu_s / (n * len(frames)) * 1e6,
            "kernel_drops": None if kernel_before is None or kernel_after is None else kernel_after - kernel_before,
            "loop_us": loop_cpu_s / max(after["frames_in"] - before["frames_in"], 1) * 1e6,
            "loop_share": loop_cpu_s / (wall_after - wall_before)}


# --------------------------------------------------------------------------- in process

def in_process(index: Path, sources, n_frames: int, profile: bool) -> None:
    """decode / handle_many / encode us per frame, no sockets; cProfile of handle_many."""
    from motionwords.daemon.config import load_config
    from motionwords.daemon.stream_table import StreamTable

    engine = engine_class().load(index)
    config = load_config(None, {"limits.max_streams": 256, "streams.max_frame_rate_hz": 1e6})
    limits = Limits()
    streams = frames_of(sources, 16, n_frames, "prof-")
    encoded = [wire.encode(f) for i in range(n_frames) for f in (s[i] for s in streams)]
    total = len(encoded)

    decoder = frame_decoder()
    t0 = time.process_time()
    decoded = [decoder(parts, limits) for parts in encoded]
    decode_us = (time.process_time() - t0) / total * 1e6
    groups = [[(f, 0.0) for f in decoded[i:i + 16]] for i in range(0, total, 16)]

    def run(table: StreamTable) -> list:
        outs = []
        for group in groups:
            out, errors = table.handle_many(group)
            if errors:
                raise errors[0]
            outs.append(out)
        return outs

    t0 = time.process_time()
    outs = run(StreamTable(engine, config))
    handle_us = (time.process_time() - t0) / total * 1e6
    ranks = [r for o in outs for r in o.ranks]
    # The same frames one at a time (StreamTable.handle): the output must not differ (latency aside).
    single = StreamTable(engine, config)
    t0 = time.process_time()
    one_by_one = [single.handle(f, 0.0) for f in decoded]
    single_us = (time.process_time() - t0) / total * 1e6
    identical = ([replace(r, latency_ms=0.0) for r in ranks]
                 == [replace(r, latency_ms=0.0) for o in one_by_one for r in o.ranks]
                 and [e for o in outs for e in o.events] == [e for o in one_by_one for e in o.events])
    t0 = time.process_time()
    for o in outs:
        for r in o.ranks:
            wire.encode(r)
        for e in o.events:
            wire.encode(e)
    encode_us = (time.process_time() - t0) / total * 1e6
    print(f"\nin process, 16 streams x {n_frames} frames ({total:,} frames, {len(ranks):,} ranks, groups of 16), "
          "process CPU time (steady under other load):")
    print(f"  {decoder.__name__ + ' (wire)':<24} {decode_us:7.1f} us/frame")
    print(f"  StreamTable.handle_many  {handle_us:7.1f} us/frame (one frame at a time, StreamTable.handle: "
          f"{single_us:.1f} us/frame; same ranks and events: {'yes' if identical else 'NO'})")
    print(f"  wire.encode of outputs   {encode_us:7.1f} us/frame")
    print(f"  sum                      {decode_us + handle_us + encode_us:7.1f} us/frame "
          f"(= {1e6 / (decode_us + handle_us + encode_us):,.0f} frames/s on one core, no sockets)")
    datagrams = [osc.frame_bundle(f) for f in decoded[:2000]]
    assembler = osc.OscFrameAssembler(limits)
    t0 = time.process_time()
    for d in datagrams:
        assembler.feed(d, source=("127.0.0.1", 1))
    print(f"  OSC bundle -> Frame      {(time.process_time() - t0) / len(datagrams) * 1e6:7.1f} us/frame "
          f"(OscFrameAssembler.feed, {len(datagrams[0])} bytes a bundle; the ZeroMQ frame is "
          f"{sum(len(p) for p in encoded[0])} bytes)")
    print(f"  memory per stream        {_stream_bytes(engine, config, sources) / 1024:7.0f} kB "
          "(tracemalloc, 64 streams fed 130 frames each)")
    if profile:
        profiler = cProfile.Profile()
        table = StreamTable(engine, config)
        profiler.enable()
        run(table)
        profiler.disable()
        print(f"\ncProfile of handle_many over the {total:,} frames, top entries by own time "
              "(cProfile inflates many small calls):")
        pstats.Stats(profiler).sort_stats("tottime").print_stats(22)
        print("by cumulative time:")
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(18)


def _stream_bytes(engine, config, sources, n_streams: int = 64, n_frames: int = 130) -> float:
    """Python-tracked bytes a StreamTable holds per open stream (numpy reports to tracemalloc)."""
    import tracemalloc

    from motionwords.daemon.stream_table import StreamTable

    streams = frames_of(sources, n_streams, n_frames, "mem-")
    order = [s[i] for i in range(n_frames) for s in streams]
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    table = StreamTable(engine, config)
    for i in range(0, len(order), 16):
        table.handle_many([(f, 0.0) for f in order[i:i + 16]])
    used = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    assert len(table.streams) == n_streams, len(table.streams)
    return used / n_streams


# --------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--index")
    parser.add_argument("--library")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of each paced latency run")
    parser.add_argument("--throughput-seconds", type=float, default=6.0)
    parser.add_argument("--streams", default="1,16,64", help="stream counts of the latency runs")
    parser.add_argument("--transports", default="zmq,osc", help="inputs of the latency runs (zmq, osc)")
    parser.add_argument("--osc-buffer", type=int, help="the daemon's osc.receive_buffer_bytes (default: its own)")
    parser.add_argument("--profile", action="store_true", help="cProfile StreamTable.handle_many in process")
    parser.add_argument("--profile-frames", type=int, default=400, help="frames per stream in process")
    parser.add_argument("--quick", action="store_true",
                        help="2 s latency runs, 3 s throughput, 200 frames per stream in process")
    parser.add_argument("--ceiling-receiver", nargs=3, metavar=("ENDPOINT", "N", "DECODE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.ceiling_receiver:
        ceiling_receiver(args.ceiling_receiver[0], int(args.ceiling_receiver[1]), args.ceiling_receiver[2] == "1")
        return 0
    if args.quick:
        args.seconds, args.throughput_seconds, args.profile_frames = 2.0, 3.0, 200
    counts = [int(c) for c in args.streams.split(",")]
    print(machine.describe())
    frames_port, results_port, control_port, osc_port = bench_daemon.free_ports(4)
    bench_daemon.PORTS.update(frames=frames_port, results=results_port, control=control_port)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        index = bench_daemon.build(args, work)
        library = bench_daemon.library_dir(args, work)
        sources = load_sources(sorted(library.glob("*.bvh"))[:16])
        ctx = zmq.Context()
        n_tp = int(args.throughput_seconds * 120 * 8)
        tp_frames = [[wire.encode(f) for f in s] for s in frames_of(sources, 16, n_tp, "tp-")]
        recv_fps, recv_cpu = ceiling_run(ctx, tp_frames, decode=False)
        ceiling_fps, ceiling_cpu = ceiling_run(ctx, tp_frames)
        print(f"\ntransport ceiling (SUB recv + {frame_decoder().__name__}, 16 streams, same sender): "
              f"{ceiling_fps:,.0f} frames/s, {ceiling_cpu:.1f} us CPU/frame; receive alone (no decode) "
              f"{recv_fps:,.0f} frames/s, {recv_cpu:.1f} us CPU/frame", flush=True)
        proc = start_daemon(index, osc_port, max_streams=4 * max(counts) + 64, osc_buffer=args.osc_buffer)
        rows = []
        try:
            rss0 = machine.rss_mb(proc.pid)
            fps, drops, cpu_us = bench_daemon.throughput_run(ctx, tp_frames, args.throughput_seconds, proc.pid)
            loop_cpu, all_cpu = cpu_us if cpu_us else (float("nan"), float("nan"))
            # The ceiling again after the daemon's run: other load drifts, the mean of the two is the ceiling.
            c2_fps, c2_cpu = ceiling_run(ctx, tp_frames)
            print(f"transport ceiling again after the daemon's run: {c2_fps:,.0f} frames/s, {c2_cpu:.1f} us CPU/frame "
                  f"(the ceiling below is the mean of the two)")
            ceiling_fps, ceiling_cpu = (ceiling_fps + c2_fps) / 2, (ceiling_cpu + c2_cpu) / 2
            print(f"daemon, 16 streams as fast as taken: {fps:,.0f} frames/s = {fps / ceiling_fps:.1%} of the "
                  f"ceiling (target >= {TARGET_SHARE:.0%}); CPU {loop_cpu:.1f} us/frame service loop, "
                  f"{all_cpu:.1f} all threads = {ceiling_cpu / all_cpu:.1%} of the ceiling's CPU rate; "
                  f"drops {drops or 'none'}", flush=True)
            time.sleep(2.5)  # the throughput streams go idle and are evicted
            for transport in args.transports.split(","):
                for n_streams in counts:
                    frames = frames_of(sources, n_streams, int(args.seconds * 120) + 1, f"{transport}{n_streams}-")
                    r = latency_run(ctx, frames, args.seconds, proc.pid,
                                    None if transport == "zmq" else ("127.0.0.1", osc_port))
                    rows.append((transport, n_streams, r))
                    print(f"{transport} {n_streams:3d} x 120 Hz: {r['ranks']} ranks, daemon p50/p99/max "
                          f"{r['daemon'][0]:.2f}/{r['daemon'][1]:.2f}/{r['daemon'][2]:.2f} ms, end to end "
                          f"{r['e2e'][0]:.2f}/{r['e2e'][1]:.2f}/{r['e2e'][2]:.2f} ms, "
                          f"processed {r['processed']}/{r['sent']} within 5 s of the last frame "
                          f"(the rest {r['catch_up_s']:.1f} s later), drops {r['drops']}, "
                          f"RSS +{r['rss_delta_mb']:.1f} MB; daemon loop {r['loop_us']:.1f} us CPU per frame taken "
                          f"({r['loop_share']:.0%} of a core over the run); "
                          f"sender {r['send_us']:.1f} us CPU per frame sent, "
                          f"ticks late p99/max {r['late_ms'][0]:.2f}/{r['late_ms'][1]:.2f} ms"
                          + ("" if r["kernel_drops"] is None else
                             f"; UDP datagrams the kernel dropped (receive buffer full) {r['kernel_drops']}"),
                          flush=True)
                    time.sleep(2.5)
            rss_end = machine.rss_mb(proc.pid)
        finally:
            proc.terminate()
            proc.wait(10)
            ctx.term()
        in_process(index, sources, args.profile_frames, args.profile)
    print("\n| figure | measured | target |")
    print("|---|---|---|")
    print(f"| transport ceiling (bare SUB receive + decode, mean of 2 runs) | {ceiling_fps:,.0f} frames/s, "
          f"{ceiling_cpu:.1f} us CPU/frame | |")
    print(f"| receive alone (no decode), same sender | {recv_fps:,.0f} frames/s, {recv_cpu:.1f} us CPU/frame; "
          f"daemon = {fps / recv_fps:.1%} of it | |")
    print(f"| daemon sustained, 16 streams | {fps:,.0f} frames/s = **{fps / ceiling_fps:.1%}** of the ceiling; "
          f"by CPU per frame (less moved by other load) {ceiling_cpu / all_cpu:.1%} | >= {TARGET_SHARE:.0%} |")
    print(f"| daemon CPU per frame | {loop_cpu:.1f} us service loop, {all_cpu:.1f} us all threads "
          f"({all_cpu / ceiling_cpu:.1f}x the ceiling's) | |")
    for transport, n_streams, r in rows:
        target = f"p99 <= {TARGET_P99_MS:g} ms" if n_streams == 64 else ""
        print(f"| {transport} {n_streams} x 120 Hz latency p50 / p99 / max, daemon clock (end to end) | "
              f"{r['daemon'][0]:.2f} / {r['daemon'][1]:.2f} / {r['daemon'][2]:.2f} ms "
              f"({r['e2e'][0]:.2f} / {r['e2e'][1]:.2f} / {r['e2e'][2]:.2f}); {r['processed']}/{r['sent']} "
              f"processed, {r['drops']} drops | {target} |")
    per_stream = [r["rss_delta_mb"] / n for t, n, r in rows if t == "zmq" and n == max(counts)]
    if per_stream:
        print(f"| memory per stream (RSS delta of the {max(counts)}-stream run / streams) | "
              f"{per_stream[0] * 1024:.0f} kB (daemon RSS {rss0:.0f} MB idle, {rss_end:.0f} MB at the end) | |")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
