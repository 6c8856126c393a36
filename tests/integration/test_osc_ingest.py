"""OSC ingest on a real daemon: bundles of several streams, garbage between them, against the table in process.

The daemon reads each OSC datagram in its own ``try`` and hands the frames of a socket turn to
the stream table in groups (``handle_many``); the rankings and events must be those of the
same frames handed over one at a time (``StreamTable.handle``), whatever the grouping, and the
malformed datagrams are counted by reason while the streams go on. The UDP inputs log the
receive buffer the kernel granted.
"""

from __future__ import annotations

import logging
import socket
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest
import zmq

from motionwords.clients import synth
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.service_sockets import ServiceSockets
from motionwords.daemon.stream_table import StreamTable
from motionwords.protocol import osc, wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Event, Frame, Rank

pytestmark = pytest.mark.integration

ACTIONS = ("wave", "kick", "squat", "jump")


def streams_frames() -> list[list[Frame]]:
    """Four streams of three seconds at 120 Hz, each a generated clip."""
    out = []
    for k, action in enumerate(ACTIONS):
        motion = synth.generate(synth.ClipSpec(action, duration_s=3.0, seed=40 + k))
        positions = forward_kinematics(motion)
        step = motion.frame_time_s
        out.append([Frame(stream=f"osc-{k}", seq=i, t=i * step, positions=p, joints=motion.skeleton.names)
                    for i, p in enumerate(positions)])
    return out


def junk(frame: Frame) -> list[tuple[bytes, str]]:
    """Malformed datagrams, each with the reason it is counted under."""
    good = osc.frame_bundle(frame)
    nan = bytearray(good)
    nan[-4:] = b"\x7f\xc0\x00\x00"  # the last joint's z: NaN
    return [(b"not osc", "osc_parse"), (good[:-4], "osc_parse"), (bytes(nan), "non_finite"),
            (osc.frame_messages(frame)[1], "osc_no_header"),
            (b"/mw/nothing\x00,\x00\x00\x00", "osc_address")]


def _status(daemon) -> dict:
    return daemon.request("status").result


def _wait_frames_in(daemon, n: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while _status(daemon)["frames_in"] < n:
        assert time.monotonic() < deadline, f"the daemon took {_status(daemon)['frames_in']} of {n} frames"


def test_osc_bundles_rank_as_the_table_does_one_frame_at_a_time(daemon_factory, demo_index: Path):
    daemon = daemon_factory(**{"streams.max_frame_rate_hz": 1e6, "streams.idle_timeout_s": 600.0,
                               "osc.destinations": []})
    streams = streams_frames()
    bad = junk(streams[0][0])
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    before = _status(daemon)
    messages: list = []
    try:
        n_frames = min(len(s) for s in streams)
        sent, n_bad = before["frames_in"], 0
        for i in range(n_frames):
            for s in streams:
                udp.sendto(osc.frame_bundle(s[i]), daemon.osc)
                sent += 1
            if i % 10 == 7:  # garbage between the frames, every reason in turn
                udp.sendto(bad[n_bad % len(bad)][0], daemon.osc)
                sent, n_bad = sent + 1, n_bad + 1
            if i % 16 == 15:  # in steps, so that no receive buffer can overflow (none is sized here)
                _wait_frames_in(daemon, sent)
                while sub.poll(0):
                    messages.append(wire.decode(sub.recv_multipart()))
                messages = [m for m in messages if isinstance(m, (Rank, Event))]  # not the status messages
        _wait_frames_in(daemon, sent)
        after = _status(daemon)
        expected = StreamTable(Engine.load(demo_index), daemon.service.config)
        outs = [expected.handle(s[i], 0.0) for i in range(n_frames) for s in streams]
        want = Counter(type(m).__name__ for o in outs for m in (*o.ranks, *o.events))
        deadline = time.monotonic() + 20.0
        while Counter(type(m).__name__ for m in messages) != want:
            assert time.monotonic() < deadline, (Counter(type(m).__name__ for m in messages), want)
            if sub.poll(200) and isinstance(m := wire.decode(sub.recv_multipart()), (Rank, Event)):
                messages.append(m)
    finally:
        udp.close()
        sub.close(linger=0)
    counted = Counter(reason for _, reason in (bad[k % len(bad)] for k in range(n_bad)))
    assert {r: after["drops"][r] - before["drops"][r] for r in counted} == dict(counted)
    assert after["frames_in"] - before["frames_in"] == n_frames * len(streams) + n_bad

    def per_stream(items) -> dict[str, list]:
        out: dict[str, list] = {}
        for m in items:
            out.setdefault(m.stream, []).append(replace(m, latency_ms=0.0) if isinstance(m, Rank) else m)
        return out

    got_ranks = per_stream(m for m in messages if isinstance(m, Rank))
    want_ranks = per_stream(r for o in outs for r in o.ranks)
    assert sorted(got_ranks) == sorted(want_ranks) == [f"osc-{k}" for k in range(len(ACTIONS))]
    for stream, ranks in want_ranks.items():
        assert len(got_ranks[stream]) == len(ranks) > 5
        for got, want_rank in zip(got_ranks[stream], ranks):
            assert (got.seq, got.t, [(e.clip, e.score, e.start_s, e.end_s) for e in got.results]) == \
                   (want_rank.seq, want_rank.t, [(e.clip, e.score, e.start_s, e.end_s) for e in want_rank.results])
    assert per_stream(m for m in messages if isinstance(m, Event)) == per_stream(e for o in outs for e in o.events)


def test_the_udp_inputs_log_the_receive_buffer_the_kernel_granted(caplog):
    from motionwords.daemon.config import load_config

    asked = 256 * 1_048_576  # the largest the config takes: no stock kernel grants it
    config = load_config(None, {"zmq.frames": "tcp://127.0.0.1:*", "zmq.results": "tcp://127.0.0.1:*",
                                "zmq.control": "tcp://127.0.0.1:*", "osc.listen": "127.0.0.1:0",
                                "vmc.listen": "127.0.0.1:0", "osc.receive_buffer_bytes": asked})
    context = zmq.Context()
    sockets = ServiceSockets(config, context, Counter(), vmc=True)
    try:
        with caplog.at_level(logging.INFO, logger="motionwords.daemon"):
            sockets.bind()
        granted = sockets.receive_buffer_bytes
        assert set(granted) == {"osc", "vmc"}
        assert granted["osc"] == sockets.osc_in.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) > 0
    finally:
        sockets.close()
        context.term()
    lines = [r for r in caplog.records if "receive buffer" in r.getMessage()]
    assert [r.getMessage().split()[0] for r in lines] == ["osc.listen", "vmc.listen"]
    assert all(str(granted["osc"]) in r.getMessage() for r in lines)
    rmem_max = Path("/proc/sys/net/core/rmem_max")
    if rmem_max.exists() and int(rmem_max.read_text()) < asked:
        assert all(r.levelno == logging.WARNING and "net.core.rmem_max" in r.getMessage() for r in lines)
