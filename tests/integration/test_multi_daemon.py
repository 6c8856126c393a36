"""Two daemons share one sender fleet by stream-id prefix; the proxy merges their results.

Daemon A subscribes to ``frame/a-`` and daemon B to ``frame/b-`` (``streams.prefixes``), one
PUB connected to both sends four streams (a-1, a-2, b-1, b-2), ``motionwords proxy``
(``zmq.proxy_steerable``, XSUB -> XPUB) merges both results sockets, and one monitor reads the
merged feed while a second monitor connects to both daemons directly. Every stream must be
answered, each ranking exactly once, by the daemon that owns its prefix; once B is stopped,
A's streams go on untouched and ``ctl status --all`` reports B unreachable.
"""

from __future__ import annotations

import time
from collections import Counter

import pytest
import zmq

from motionwords.clients.control import status_all
from motionwords.clients.monitor import Monitor
from motionwords.clients.proxy import Proxy, split_endpoints
from motionwords.clients.schedule import load_sources
from motionwords.protocol import wire
from motionwords.protocol.errors import MotionwordsError
from motionwords.protocol.messages import Frame, Rank, Status

pytestmark = pytest.mark.integration

STREAMS = {"a-1": "walk_0", "a-2": "run_0", "b-1": "wave_0", "b-2": "squat_0"}
DEADLINE_S = 20.0


class Fleet:
    """One PUB connected to every daemon's frames socket; streams loop their clip, seq and t go on."""

    def __init__(self, ctx: zmq.Context, endpoints: list[str], library) -> None:
        self.pub = ctx.socket(zmq.PUB)
        self.pub.setsockopt(zmq.LINGER, 0)
        for endpoint in endpoints:
            self.pub.connect(endpoint)
        self.sources = {sid: load_sources([library / f"{clip}.bvh"])[0] for sid, clip in STREAMS.items()}
        self.seq = dict.fromkeys(STREAMS, 0)
        self.sent: Counter[str] = Counter()

    def round(self) -> None:
        """The next frame of every stream."""
        for sid, src in self.sources.items():
            i = self.seq[sid]
            frame = Frame(stream=sid, seq=i, t=i * src.frame_time_s, positions=src.positions[i % src.n_frames],
                          joints=src.joints, units=src.units)
            self.pub.send_multipart(wire.encode(frame))
            self.seq[sid] += 1
            self.sent[sid[0]] += 1

    def close(self) -> None:
        self.pub.close(linger=0)


def _drain(monitors: dict[str, Monitor], ranks: dict[str, list[Rank]], quiet_s: float = 0.0) -> None:
    """Take every waiting message; with ``quiet_s``, until nothing came for that long."""
    last = time.monotonic()
    while True:
        got = False
        for name, mon in monitors.items():
            msg = mon.recv(0.0)
            while msg is not None:
                if isinstance(msg, Rank):
                    ranks[name].append(msg)
                got = True
                msg = mon.recv(0.0)
        if got:
            last = time.monotonic()
        elif time.monotonic() - last >= quiet_s:
            return
        else:
            time.sleep(0.01)


def _streams_of(ranks: list[Rank]) -> set[str]:
    return {r.stream for r in ranks}


def test_two_daemons_disjoint_prefixes_through_the_proxy(demo_index, demo_library, daemon_tools):
    ctx = zmq.Context()
    started = []
    try:
        for prefix in ("a-", "b-"):
            config = daemon_tools.config(daemon_tools.free_udp_port(), **{"streams.prefixes": [prefix],
                                                                          "osc.enabled": False})
            started.append(daemon_tools.start(demo_index, config, ctx))
        (svc_a, _), (svc_b, thread_b) = started
        proxy = Proxy([svc_a.endpoints["results"], svc_b.endpoints["results"]], "tcp://127.0.0.1:*",
                      context=ctx).start()
        monitors = {
            "proxy": Monitor(proxy.backend_endpoint, context=ctx),
            "direct": Monitor([svc_a.endpoints["results"], svc_b.endpoints["results"]], context=ctx),
        }
        fleet = Fleet(ctx, [svc_a.endpoints["frames"], svc_b.endpoints["frames"]], demo_library)
        ranks: dict[str, list[Rank]] = {name: [] for name in monitors}
        try:
            # Publish until both subscribers have heard every stream (ZeroMQ's slow joiner:
            # the first frames may go before the subscriptions arrived; streams start on
            # their first frame taken, so nothing else depends on it).
            deadline = time.monotonic() + DEADLINE_S
            while not all(_streams_of(r) == set(STREAMS) for r in ranks.values()):
                assert time.monotonic() < deadline, {n: sorted(_streams_of(r)) for n, r in ranks.items()}
                fleet.round()
                time.sleep(0.002)  # ~500 frames/s per stream, under streams.max_frame_rate_hz
                _drain(monitors, ranks)
            for _ in range(30):
                fleet.round()
                time.sleep(0.002)
            _drain(monitors, ranks, quiet_s=0.5)

            # Each ranking once, in both views; each stream held by the daemon of its prefix.
            for name, got in ranks.items():
                dup = [k for k, n in Counter((r.stream, r.seq) for r in got).items() if n > 1]
                assert not dup, f"{name}: rankings answered twice: {dup[:5]}"
            assert Counter((r.stream, r.seq) for r in ranks["proxy"]) == \
                Counter((r.stream, r.seq) for r in ranks["direct"])
            listed_a = {s["stream"] for s in _control(ctx, svc_a, "list_streams")}
            listed_b = {s["stream"] for s in _control(ctx, svc_b, "list_streams")}
            assert (listed_a, listed_b) == ({"a-1", "a-2"}, {"b-1", "b-2"})
            # ZeroMQ filtered: A never took one of B's frames off its socket (and the other way).
            assert 0 < svc_a.frames_in <= fleet.sent["a"] and 0 < svc_b.frames_in <= fleet.sent["b"]
            total = status_all([svc_a.endpoints["control"], svc_b.endpoints["control"]])
            assert (total["n_daemons"], total["n_streams"]) == (2, 4)
            assert total["frames_in"] == svc_a.frames_in + svc_b.frames_in

            # Stop B: A's streams go on, unbroken; B's stop.
            last_seq = {sid: max(r.seq for r in ranks["proxy"] if r.stream == sid) for sid in STREAMS}
            n_before = len(ranks["proxy"])
            svc_b.request_stop()
            thread_b.join(10)
            assert not thread_b.is_alive()
            for _ in range(60):
                fleet.round()
                time.sleep(0.002)
            _drain(monitors, ranks, quiet_s=0.5)
            after = ranks["proxy"][n_before:]
            assert _streams_of(after) == {"a-1", "a-2"}
            for sid in ("a-1", "a-2"):
                seqs = [r.seq for r in after if r.stream == sid]
                assert seqs and min(seqs) > last_seq[sid] and seqs == sorted(seqs)
            streams_a = {s["stream"]: s for s in _control(ctx, svc_a, "list_streams")}
            assert set(streams_a) == {"a-1", "a-2"}
            assert all(s["last_seq"] == fleet.seq[sid] - 1 for sid, s in streams_a.items())
            total = status_all([svc_a.endpoints["control"], svc_b.endpoints["control"]], timeout_ms=300)
            assert total["n_daemons"] == 1 and list(total["unreachable"]) == [svc_b.endpoints["control"]]
        finally:
            fleet.close()
            for mon in monitors.values():
                mon.close()
            proxy.stop()
    finally:
        for svc, thread in started:
            svc.request_stop()
            thread.join(10)
        ctx.destroy(linger=0)


def _control(ctx: zmq.Context, svc, cmd: str):
    from motionwords.clients.control import request

    reply = request(svc.endpoints["control"], cmd, timeout_ms=3000, context=ctx)
    assert reply.ok, reply.error
    return reply.result


def test_split_endpoints_and_proxy_refuses_remote_backend():
    assert split_endpoints("tcp://a:1, tcp://b:2,") == ["tcp://a:1", "tcp://b:2"]
    with pytest.raises(MotionwordsError, match="not loopback"):
        Proxy(["tcp://127.0.0.1:5771"], "tcp://0.0.0.0:5781")
    with pytest.raises(MotionwordsError, match="no --frontend"):
        Proxy([], "tcp://127.0.0.1:5781")


def test_proxy_command_forwards_and_stops_on_sigterm(daemon):
    """``motionwords proxy`` as a process: the daemon's status reaches a subscriber of the
    backend, and SIGTERM ends it with exit 0."""
    import signal
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    backend = f"tcp://127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "motionwords.daemon.cli", "proxy", "--frontend", daemon.results,
                             "--backend", backend], stderr=subprocess.PIPE, text=True)
    try:
        assert "->" in proc.stderr.readline()  # bound and forwarding
        with Monitor(backend, status=True, ranks=False, events=False, context=daemon.context) as mon:
            deadline = time.monotonic() + DEADLINE_S
            msg = None
            while msg is None and time.monotonic() < deadline:
                msg = mon.recv(0.5)
            assert isinstance(msg, Status)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc.stderr.close()


def test_prefixes_are_validated():
    from motionwords.daemon.config import load_config
    from motionwords.protocol.errors import ConfigError

    assert load_config(None, {"streams.prefixes": ["a-", "b-"]}).streams.prefixes == ["a-", "b-"]
    for bad in ([""], ["x" * 129], ["tab\there"]):
        with pytest.raises(ConfigError, match=r"streams\.prefixes\[0\]"):
            load_config(None, {"streams.prefixes": bad})
