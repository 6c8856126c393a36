"""Faults of the senders, against a daemon process: clock jumps (forward and back, huge, past
what the daemon can represent), out-of-order timestamps, a sender switching rig or frame rate
mid-stream, and a garbage flood on one stream and from one OSC sender. Each time the faulty
stream's recognition resumes, and a reference stream beside it loses nothing: every hop is
ranked and its top-1 stays right. Latency figures are printed, never asserted.
"""

from __future__ import annotations

import itertools
import os
import random
import socket
import struct
import threading
import time

import msgpack
import numpy as np
import pytest
import zmq
from faults_support import Collector, DaemonProcess, Motion, PacedSender, hop_gaps, percentile, top_label

from motionwords.protocol import osc, wire
from motionwords.protocol.messages import PROTOCOL_VERSION, Frame, Rank

pytestmark = pytest.mark.integration

HOP_S = 0.1
DT = 1 / 30
#: Recognition of a stream its sender broke must be back within this much stream time (the
#: window refills to min_fill 0.3 x 2.5 s = 0.75 s after a reset; a clock step back needs a
#: few frames more before it counts as a restart).
RESUME_S = 2.0
#: The faulty streams are sent at this multiple of real time (the daemon goes by the frames'
#: clock); the reference stream alike, so both see the same load.
SPEED = 3.0


def _resumed_after(ranks: list[Rank], t_fault: float) -> float:
    """Stream time from a fault to the first ranking at or after it."""
    later = [r.t for r in ranks if r.t >= t_fault - 1e-9]
    assert later, f"no ranking after the fault at t={t_fault}"
    return min(later) - t_fault


def _label_majority(ranks: list[Rank], label: str) -> bool:
    labels = [top_label(r) for r in ranks]
    return bool(labels) and labels.count(label) > len(labels) / 2


@pytest.fixture
def walk(demo_library) -> Motion:
    return Motion.from_bvh(demo_library / "walk_0.bvh")


@pytest.fixture
def wave(demo_library) -> Motion:
    return Motion.from_bvh(demo_library / "wave_1.bvh")


def _run(daemon: DaemonProcess, streams: dict[str, list[Frame]], rate: float) -> Collector:
    """Send every stream's frames at ``rate`` (its own PUB each), collect results until all are ranked."""
    ctx = zmq.Context()
    collector = Collector(ctx, daemon.endpoint("results"))
    collector.start()
    senders = [PacedSender(ctx, daemon.endpoint("frames"), iter(frames), rate, name)
               for name, frames in streams.items()]
    try:
        for s in senders:
            s.start()
        for s in senders:
            s.join(60)
        # The last hop of every stream ranked (its last frame's time, one hop and a frame before).
        last = {name: frames[-1].t - HOP_S - DT for name, frames in streams.items()}
        collector.wait_for(lambda: all(any(r.t >= last[n] for r in collector.ranks(n)) for n in last), 10.0,
                           "the last rankings")
    finally:
        for s in senders:
            s.stop()
        collector.stop()
        ctx.destroy(linger=0)
    return collector


def test_clock_jumps_and_out_of_order_times(demo_index, walk, wave, tmp_path, capsys):
    times: list[float] = []
    faults: dict[str, float] = {}
    offset = 0.0
    for i in range(300):
        if i == 45:
            offset += 100.0
            faults["forward 100 s"] = offset + i * DT
        elif i == 90:
            offset += 1e9
            faults["forward 1e9 s"] = offset + i * DT
        elif i == 135:
            offset = 50.0
            faults["back 1e9 s, seq rising"] = offset + i * DT
        elif i == 225:
            offset -= 10.0
            faults["back 10 s, seq rising"] = offset + i * DT
        times.append(offset + i * DT)
    # Past the daemon's clock range: three frames at t = 1e21 in the middle of the stream.
    times[260:260] = [1e21, 1e21 + 1, 1e21 + 2]
    frames = [walk.frame("jumper", i, t=t) for i, t in enumerate(times)]
    # Out of order: from frame 180 on, pairs arrive swapped (seq and t together).
    for i in range(180, 200, 2):
        frames[i], frames[i + 1] = frames[i + 1], frames[i]
    reference = [wave.frame("reference", i) for i in range(len(frames))]
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    try:
        before = daemon.ctl("status").result
        got = _run(daemon, {"jumper": frames, "reference": reference}, rate=30.0 * SPEED)
        after = daemon.ctl("status").result
        assert daemon.alive() and daemon.ctl("ping").ok
    finally:
        daemon.stop()

    ranks = got.ranks("jumper")
    delays = {what: _resumed_after(ranks, t) for what, t in faults.items()}
    for what, delay in delays.items():
        assert delay <= RESUME_S, (what, delay)
        t = faults[what]
        assert _label_majority([r for r in ranks if t <= r.t <= t + delay + 1.0], "walk"), what
    # Noticed and counted, not silently absorbed: each clock fault, each frame past the clock range.
    def grew(section: str, *keys: str) -> int:
        return sum(after[section].get(k, 0) - before[section].get(k, 0) for k in keys)

    assert grew("counts", "time_jumps", "clock_steps", "stream_restarts") >= len(faults)
    assert grew("drops", "time_out_of_range") == 3
    assert grew("drops", "out_of_order", "time_not_increasing") >= 1
    ref = got.ranks("reference")
    assert not hop_gaps(ref, HOP_S, DT) and _label_majority(ref, "wave")
    changed = {k: v for k, v in after["counts"].items() if v != before["counts"].get(k, 0)}
    dropped = {k: v - before["drops"].get(k, 0) for k, v in after["drops"].items() if v != before["drops"].get(k, 0)}
    with capsys.disabled():
        print("\n[faults/clock] resumed after (stream s): " + ", ".join(f"{k} {v:.2f}" for k, v in delays.items()))
        print(f"[faults/clock] counts {changed}; drops {dropped}; reference: {len(ref)} rankings, no hop missed")


def test_rig_and_rate_switch_mid_stream(demo_index, walk, wave, tmp_path, capsys):
    other_rig = tuple(f"B:{j}" for j in walk.joints)  # same skeleton, another naming: a new rig
    fast = walk.at_rate(120.0)
    frames: list[Frame] = [walk.frame("switcher", i) for i in range(60)]
    t_rig = 60 * DT
    frames += [walk.frame("switcher", i, joints=other_rig) for i in range(60, 120)]
    t_rate = 120 * DT
    frames += [fast.frame("switcher", 120 + k, t=t_rate + k / 120.0, joints=other_rig) for k in range(240)]
    reference = [wave.frame("reference", i) for i in range(120)]
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    try:
        before = daemon.ctl("status").result
        got = _run(daemon, {"switcher": frames[:120], "reference": reference}, rate=30.0 * SPEED)
        got2 = _run(daemon, {"switcher": frames[120:]}, rate=120.0 * SPEED)
        after = daemon.ctl("status").result
    finally:
        daemon.stop()
    ranks = got.ranks("switcher") + got2.ranks("switcher")
    # The rate change is told apart after a few frames at the new rate; count from the switch.
    d_rig, d_rate = _resumed_after(ranks, t_rig), _resumed_after(got2.ranks("switcher"), t_rate + 0.1) + 0.1
    assert after["counts"]["rig_changes"] == before["counts"].get("rig_changes", 0) + 1
    assert after["counts"]["rate_changes"] == before["counts"].get("rate_changes", 0) + 1
    assert d_rig <= RESUME_S and d_rate <= RESUME_S, (d_rig, d_rate)
    assert _label_majority([r for r in ranks if r.t >= t_rig], "walk")
    ref = got.ranks("reference")
    assert not hop_gaps(ref, HOP_S, DT) and _label_majority(ref, "wave")
    with capsys.disabled():
        print(f"\n[faults/switch] rig change: rankings again {d_rig:.2f} s of stream time later; "
              f"30 -> 120 Hz: {d_rate:.2f} s after the switch")


class _ZmqGarbage(threading.Thread):
    """One PUB sending junk as fast as it can: undecodable bytes, bad fields, NaN, wrong shapes,
    a stream far over its rate, and one-frame streams with new ids."""

    def __init__(self, ctx: zmq.Context, endpoint: str, walk: Motion, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.sock = ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, 1000)
        self.sock.connect(endpoint)
        self.stop_event, self.n_sent = stop, 0
        base = {"v": PROTOCOL_VERSION, "type": "frame", "stream": "junk", "seq": 0, "t": 0.0,
                "joints": list(walk.joints), "pos": walk.positions[0].astype("<f4").tobytes()}
        nan = walk.positions[0].astype("<f4").copy()
        nan[3, 1] = np.nan
        self.junk = [
            [b"frame/junk", os.urandom(200)],
            [b"frame/junk", msgpack.packb([1, 2, 3])],
            [b"frame/junk", msgpack.packb({**base, "seq": "one"})],
            [b"frame/junk", msgpack.packb({**base, "pos": nan.tobytes()})],
            [b"frame/junk", msgpack.packb({**base, "pos": b"\0" * 12})],
            [b"frame/junk", msgpack.packb({**base, "v": "99.0"})],
            [b"frame/junk"],
            [b"nonsense", b"x"],
        ]
        self.walk = walk

    def run(self) -> None:
        try:
            for i in itertools.count():
                if self.stop_event.is_set():
                    return
                if i % 3 == 0:
                    parts = self.junk[i // 3 % len(self.junk)]
                elif i % 3 == 1:  # the same stream, far above streams.max_frame_rate_hz
                    parts = wire.encode(self.walk.frame("junk-rate", i))
                else:  # a new stream id per frame (fills the stream table with one-frame streams)
                    parts = wire.encode(self.walk.frame(f"junk-{i}", 0))
                try:
                    self.sock.send_multipart(parts, zmq.NOBLOCK)
                    self.n_sent += 1
                except zmq.Again:
                    time.sleep(0.0005)
        finally:
            self.sock.close(linger=0)


class _OscGarbage(threading.Thread):
    """One UDP sender: random bytes, truncated and malformed bundles, frames with NaN."""

    def __init__(self, address: tuple[str, int], walk: Motion, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.address, self.stop_event, self.n_sent = address, stop, 0
        good = osc.frame_bundle(walk.frame("osc-junk", 0))
        first = struct.pack(">f", float(walk.positions[0, 0, 0]))
        nan = good.replace(first, struct.pack(">f", float("nan")), 1)  # the same bundle, one coordinate NaN
        assert nan != good
        self.junk = [os.urandom(300), good[: len(good) // 2], b"#bundle\0" + os.urandom(64), good[:-7],
                     b"/mw/frame\0\0\0,s\0\0", nan]

    def run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            rng = random.Random(0)
            while not self.stop_event.is_set():
                try:
                    sock.sendto(rng.choice(self.junk), self.address)
                    self.n_sent += 1
                except OSError:
                    time.sleep(0.001)
                if self.n_sent % 50 == 0:
                    time.sleep(0.0005)  # leave the (shared) CPU to the daemon now and then


def test_garbage_flood_leaves_other_streams_latency_and_results(demo_index, walk, wave, tmp_path, capsys):
    floods = []
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    ctx = zmq.Context()
    collector = Collector(ctx, daemon.endpoint("results"))
    collector.start()
    stop = threading.Event()
    n_frames = 150  # 5 s at 30 Hz, real time: 2 s alone, then 3 s under the flood
    good = PacedSender(ctx, daemon.endpoint("frames"), iter([wave.frame("good", i) for i in range(n_frames)]),
                       30.0, "good")
    t_flood = None
    try:
        good.start()
        collector.wait_for(lambda: any(r.t >= 2.0 for r in collector.ranks("good")), 10.0, "2 s of the good stream")
        t_flood = time.monotonic()
        floods = [_ZmqGarbage(ctx, daemon.endpoint("frames"), walk, stop), _OscGarbage(daemon.osc, walk, stop)]
        for f in floods:
            f.start()
        good.join(30)
        collector.wait_for(lambda: any(r.seq >= n_frames - 4 for r in collector.ranks("good")), 10.0, "the last rank")
        stop.set()
        for f in floods:
            f.join(5)
        status = daemon.ctl("status").result
        assert daemon.alive()
    finally:
        stop.set()
        good.stop()
        collector.stop()
        daemon.stop()
        ctx.destroy(linger=0)

    received = collector.received("good")
    ranks = [r.msg for r in received]
    assert not hop_gaps(ranks, HOP_S, DT)  # its rankings kept arriving at its rate
    assert _label_majority([r.msg for r in received if r.at_s >= t_flood], "wave")
    calm = [r for r in received if r.at_s < t_flood]
    flood = [r for r in received if r.at_s >= t_flood]
    assert sum(status["drops"].values()) > 1000  # the flood did reach the daemon

    def figures(items) -> str:
        lat = [r.msg.latency_ms for r in items]
        gaps = [b.at_s - a.at_s for a, b in zip(items, items[1:])]
        return (f"{len(items)} rankings, daemon latency p50 {percentile(lat, 50):.2f} / p99 {percentile(lat, 99):.2f}"
                f" / max {max(lat):.2f} ms, arrival gaps p99 {1000 * percentile(gaps, 99):.0f} ms")

    top = sorted(((v, k) for k, v in status["drops"].items() if v), reverse=True)[:8]
    with capsys.disabled():
        print(f"\n[faults/flood] {floods[0].n_sent} ZeroMQ + {floods[1].n_sent} OSC junk messages in "
              f"{n_frames / 30 - 2:.0f} s; top drops {', '.join(f'{k} {v}' for v, k in top)}")
        print(f"[faults/flood] good stream before the flood: {figures(calm)}")
        print(f"[faults/flood] good stream during the flood: {figures(flood)}")


def test_sender_restart_with_seq_back_and_clock_ahead_resumes(demo_index, walk, wave, tmp_path, capsys):
    # A sender restarted on a fresh socket: its first frames are lost (seq resumes at 5, not 0)
    # and its clock goes on forward. Only seq went back, so each frame alone looks out of
    # order; the stream must not stay frozen until seq passes its old value.
    frames = [walk.frame("restarter", i) for i in range(300)]
    t_restart = 20.0
    frames += [walk.frame("restarter", i, seq=5 + i, t=t_restart + i * DT) for i in range(150)]
    reference = [wave.frame("reference", i) for i in range(len(frames))]
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    try:
        got = _run(daemon, {"restarter": frames, "reference": reference}, rate=30.0 * SPEED)
        status = daemon.ctl("status").result
    finally:
        daemon.stop()
    ranks = got.ranks("restarter")
    delay = _resumed_after(ranks, t_restart)
    assert delay <= RESUME_S, delay
    assert _label_majority([r for r in ranks if r.t >= t_restart], "walk")
    assert status["counts"]["stream_restarts"] >= 1
    ref = got.ranks("reference")
    assert not hop_gaps(ref, HOP_S, DT) and _label_majority(ref, "wave")
    with capsys.disabled():
        print(f"\n[faults/restart-seq] rankings again {delay:.2f} s of stream time after the sender restarted; "
              f"out_of_order drops {status['drops'].get('out_of_order', 0)}")
