"""A daemon restarted in the middle of a replay resumes recognising it, the sender doing nothing."""

from __future__ import annotations

import threading
import time

import pytest
import zmq

from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.protocol import wire
from motionwords.protocol.messages import Rank

pytestmark = pytest.mark.integration


def _first_rank(sub: zmq.Socket, stream: str, timeout_s: float) -> Rank:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sub.poll(100):
            msg = wire.decode(sub.recv_multipart())
            if isinstance(msg, Rank) and msg.stream == stream:
                return msg
    raise AssertionError(f"no rank for {stream} within {timeout_s} s")


def test_restarted_daemon_resumes_a_running_replay(demo_index, demo_library, daemon_tools, capsys):
    ctx = zmq.Context()
    osc_port = daemon_tools.free_udp_port()
    first, thread = daemon_tools.start(demo_index, daemon_tools.config(osc_port), ctx)
    endpoints = {k: first.endpoints[k] for k in ("frames", "results", "control")}
    stop = threading.Event()
    source = load_sources([demo_library / "walk_0.bvh"], stream="performer")
    replay = threading.Thread(target=lambda: Replayer(endpoints["frames"], context=ctx).run(
        source, loop=True, speed=1.0, stop=stop), daemon=True)
    second = None
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"rank/performer")
    sub.connect(endpoints["results"])
    try:
        replay.start()
        before = _first_rank(sub, "performer", 10.0)
        first.request_stop()
        thread.join(10)
        while sub.poll(200):  # what the first daemon published before it stopped
            sub.recv_multipart()
        # Same endpoints, a new process-like start: the sender's and subscriber's sockets reconnect by themselves.
        config = daemon_tools.config(osc_port, **{"zmq.frames": endpoints["frames"],
                                                  "zmq.results": endpoints["results"],
                                                  "zmq.control": endpoints["control"]})
        t_restart = time.monotonic()
        second, thread = daemon_tools.start(demo_index, config, ctx)
        after = _first_rank(sub, "performer", 10.0)
        elapsed = time.monotonic() - t_restart
        assert after.seq > before.seq and after.results
        assert after.results[0].label == "walk"
        with capsys.disabled():
            print(f"\n[restart] first rank {elapsed:.2f} s after the new daemon bound its sockets")
    finally:
        stop.set()
        replay.join(5)
        if second is not None:
            second.request_stop()
            thread.join(10)
        sub.close(linger=0)
        ctx.destroy(linger=0)
