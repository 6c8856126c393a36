"""Fault: subscribers that stop reading. The daemon neither blocks nor grows without bound: the
results PUB queues at most ``service.results_sndhwm`` messages per subscriber and drops the
rest for that subscriber only, so a stalled subscriber costs at most
``results_sndhwm x largest result message`` of memory (libzmq shares one copy of a message
among the subscribers it is queued for), and the others keep every result in real time.

The daemon is a real process; its memory is read from /proc (VmRSS).
"""

from __future__ import annotations

import threading
import time

import pytest
import zmq
from faults_support import Collector, DaemonProcess, Motion, PacedSender, hop_gaps, percentile, top_label

from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources

pytestmark = pytest.mark.integration

N_STALLED = 4
SNDHWM = 100
HOP_S = 0.1
N_PROBE_FRAMES = 75  # 2.5 s at 30 Hz
#: Slack on top of the queues: under this flood the daemon's RSS climbs in steps of 4-5 MiB
#: with no subscriber at all (allocator arenas, warm-up), up to ~20 MiB in a test's span.
SLACK_KB = 32 * 1024
#: The flood publishes at least this share of the allowed growth to each stalled subscriber.
#: Queued without bound, RSS grew by 2.5x what was published (measured with results_sndhwm
#: 1e6: +37 MiB for 15 MiB), so such a daemon would overshoot the bound by a quarter at least.
VOLUME_FACTOR = 0.5
FLOOD_TIMEOUT_S = 60.0


def _stalled_subscriber(ctx: zmq.Context, endpoint: str) -> zmq.Socket:
    sock = ctx.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVBUF, 1024)  # the kernel's smallest receive buffer: TCP backs up at once
    sock.setsockopt(zmq.RCVHWM, 1)
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    sock.connect(endpoint)
    return sock  # and never read


def test_stalled_subscribers_cost_bounded_memory_and_others_keep_real_time(demo_index, demo_library, tmp_path,
                                                                            capsys):
    # A ranking per frame (hop below the frame time), all 16 clips per ranking: the largest volume.
    daemon = DaemonProcess(demo_index, tmp_path / "daemon", settings={
        "window.hop_s": "0.01", "window.top_k": "16", "service.results_sndhwm": str(SNDHWM),
        "streams.max_frame_rate_hz": "1000000.0"}).start()
    ctx = zmq.Context()
    stalled = [_stalled_subscriber(ctx, daemon.endpoint("results")) for _ in range(N_STALLED)]
    good = Collector(ctx, daemon.endpoint("results"))
    good.start()
    stop = threading.Event()
    files = sorted(demo_library.glob("*.bvh"))
    flood = threading.Thread(target=lambda: Replayer(daemon.endpoint("frames"), context=ctx).run(
        load_sources(files, stream="flood"), loop=True, fast=True, stop=stop), daemon=True)
    probes: list[PacedSender] = []
    try:
        # 1. Flood: as many results as the daemon can make, to the stalled subscribers too.
        flood.start()
        good.wait_for(lambda: len(good.items) >= 6000, 30.0, "the flood's first results")  # warmed up
        rss0, bytes0, n0 = daemon.rss_kb(), good.n_bytes, len(good.items)
        rss_max = rss0
        deadline = time.monotonic() + FLOOD_TIMEOUT_S
        allowed_kb = None
        while True:
            time.sleep(0.2)
            rss_max = max(rss_max, daemon.rss_kb())
            n_msgs = len(good.items) - n0
            mean_kb = (good.n_bytes - bytes0) / max(n_msgs, 1) / 1024
            allowed_kb = N_STALLED * SNDHWM * mean_kb + SLACK_KB
            if (good.n_bytes - bytes0) / 1024 >= VOLUME_FACTOR * allowed_kb or time.monotonic() > deadline:
                break
        volume_kb = (good.n_bytes - bytes0) / 1024
        # Never blocked by its subscribers (a blocked one never answers).
        assert daemon.ctl("ping", timeout_ms=10_000).ok
        stop.set()
        flood.join(10)

        # 2. Real time, the stalled subscribers' queues full: four performers at 30 Hz, ranked
        # every 0.1 s (a ranking lost on the way would leave a two-hop gap).
        assert daemon.ctl("set_params", hop_s=HOP_S).ok
        t_probe = time.monotonic()
        for name, clip in (("p-walk", "walk_0"), ("p-wave", "wave_1"), ("p-kick", "kick_0"), ("p-squat", "squat_1")):
            motion = Motion.from_bvh(demo_library / f"{clip}.bvh")
            frames = [motion.frame(name, i) for i in range(N_PROBE_FRAMES)]
            probes.append(PacedSender(ctx, daemon.endpoint("frames"), iter(frames), rate=30.0, name=name))
        for p in probes:
            p.start()
        for p in probes:
            p.join(20)
        last_t = (N_PROBE_FRAMES - 1) / 30 - HOP_S - 1 / 30  # the last hop's ranking
        good.wait_for(lambda: all(any(r.t >= last_t for r in good.ranks(p.name)) for p in probes), 10.0,
                      "the last hop's ranking of every performer")
    finally:
        stop.set()
        for p in probes:
            p.stop()
        good.stop()
        for s in stalled:
            s.close(linger=0)
        daemon.stop()
        ctx.destroy(linger=0)

    growth_kb = rss_max - rss0
    assert volume_kb >= VOLUME_FACTOR * allowed_kb, "the flood was too small to tell a bound from none"
    assert growth_kb <= allowed_kb, (growth_kb, allowed_kb)
    latencies = []
    for p in probes:
        ranks = good.ranks(p.name, since_s=t_probe)
        assert not hop_gaps(ranks, HOP_S, 1 / 30), p.name  # every frame's ranking arrived
        labels = [top_label(r) for r in ranks]
        expected = p.name.split("-")[1]
        assert labels.count(expected) > len(labels) / 2, (p.name, labels)
        latencies += [r.latency_ms for r in ranks]
    arrivals = [r.at_s for p in probes for r in good.received(p.name) if r.at_s >= t_probe]
    with capsys.disabled():
        print(f"\n[faults/stalled] {N_STALLED} stalled subscribers, results_sndhwm {SNDHWM}: daemon RSS "
              f"{rss0 / 1024:.1f} -> max {rss_max / 1024:.1f} MiB (+{growth_kb / 1024:.2f}, bound "
              f"{allowed_kb / 1024:.2f}) while {volume_kb / 1024:.1f} MiB went to each subscriber; "
              f"real-time performers: latency p50 {percentile(latencies, 50):.2f} ms, p99 "
              f"{percentile(latencies, 99):.2f} ms over {len(latencies)} rankings "
              f"({len(arrivals)} arrivals)")
