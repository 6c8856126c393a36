"""The real daemon on loopback: frames over ZeroMQ and OSC in, rankings and events out,
malformed input counted by reason while other streams keep their results."""

from __future__ import annotations

import socket
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
import zmq

from motionwords.clients import synth
from motionwords.protocol import osc, wire
from motionwords.protocol.bvh import read_bvh
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import PROTOCOL_VERSION, Event, Frame, Rank

pytestmark = pytest.mark.integration


def clip_frames(path, stream: str, seq0: int = 0, t0: float = 0.0) -> list[Frame]:
    motion = read_bvh(path)
    positions = forward_kinematics(motion)
    names = motion.skeleton.names
    return [Frame(stream=stream, seq=seq0 + i, t=t0 + i * motion.frame_time_s, positions=p, joints=names)
            for i, p in enumerate(positions)]


def spec_frames(spec: synth.ClipSpec, stream: str) -> list[Frame]:
    motion = synth.generate(spec)
    positions = forward_kinematics(motion)
    return [Frame(stream=stream, seq=i, t=i * motion.frame_time_s, positions=p, joints=motion.skeleton.names)
            for i, p in enumerate(positions)]


def publisher(daemon) -> zmq.Socket:
    """A PUB connected to the daemon, confirmed live by a probe stream the daemon has seen."""
    pub = daemon.context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 0)  # the test's own bursts must not be dropped on the sending side
    pub.connect(daemon.frames)
    probe = spec_frames(synth.ClipSpec("wave", duration_s=2.0), "probe")
    for frame in probe:
        pub.send_multipart(wire.encode(frame))
        if any(s["stream"] == "probe" for s in daemon.request("list_streams").result):
            daemon.request("reset_stream", stream="probe")
            return pub
    pub.close(linger=0)
    raise AssertionError("the daemon never saw the probe stream")


def collect(sub: zmq.Socket, until, timeout_s: float = 10.0) -> list:
    """Decode messages from ``sub`` until ``until(messages)`` is true (or fail on timeout)."""
    messages: list = []
    deadline = time.monotonic() + timeout_s
    while not until(messages):
        remaining_ms = int((deadline - time.monotonic()) * 1000)
        assert remaining_ms > 0, f"timed out; got {Counter(type(m).__name__ for m in messages)}"
        if sub.poll(min(remaining_ms, 200)):
            messages.append(wire.decode(sub.recv_multipart()))
    return messages


def ranks_of(messages, stream):
    return [m for m in messages if isinstance(m, Rank) and m.stream == stream]


def events_of(messages, stream):
    return [m for m in messages if isinstance(m, Event) and m.stream == stream]


def last_rank_reached(stream: str, last_seq: int, hop_frames: int):
    return lambda ms: any(r.seq >= last_seq - hop_frames for r in ranks_of(ms, stream))


def test_zmq_and_osc_streams_get_right_top_clip_and_one_event_pair(daemon, demo_library):
    library_clip = demo_library / "kick_0.bvh"
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX)
    pub = publisher(daemon)
    osc_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc_out.bind(("127.0.0.1", daemon.osc_out_port))
    try:
        zmq_frames = clip_frames(library_clip, "stage-zmq")
        held_out = synth.ClipSpec("squat", speed=1.1, size=0.9, style=1.05, heading_deg=135.0, seed=77)
        osc_frames = spec_frames(held_out, "stage-osc")
        for a, b in zip(zmq_frames, osc_frames):
            pub.send_multipart(wire.encode(a))
            osc_in.sendto(osc.frame_bundle(b), daemon.osc)
        messages = collect(sub, lambda ms: last_rank_reached("stage-zmq", zmq_frames[-1].seq, 4)(ms)
                           and last_rank_reached("stage-osc", osc_frames[-1].seq, 4)(ms))
        for stream in ("stage-zmq", "stage-osc"):
            assert daemon.request("reset_stream", stream=stream).ok
        messages += collect(sub, lambda ms: sum(e.kind == "end" for e in events_of(ms, "stage-zmq")) >= 1
                            and sum(e.kind == "end" for e in events_of(ms, "stage-osc")) >= 1)

        zmq_ranks = ranks_of(messages, "stage-zmq")
        top_names = Counter(r.results[0].name for r in zmq_ranks if r.results)
        assert top_names.most_common(1)[0][0] == "kick_0", top_names
        osc_ranks = ranks_of(messages, "stage-osc")
        top_labels = Counter(r.results[0].label for r in osc_ranks if r.results)
        assert top_labels.most_common(1)[0][0] == "squat", top_labels
        assert all(0.0 <= e.score <= 1.0 for r in zmq_ranks for e in r.results)

        for stream, label in (("stage-zmq", "kick"), ("stage-osc", "squat")):
            kinds = [(e.kind, e.label) for e in events_of(messages, stream)]
            assert kinds == [("start", label), ("end", label)], kinds
            start, end = events_of(messages, stream)
            assert start.event_id == end.event_id and end.duration_s > 0

        # OSC out: the daemon sent rank bundles and event messages to the configured destination.
        osc_out.settimeout(2.0)
        datagram = osc_out.recv(65536)
        assert datagram.startswith(b"#bundle") or datagram.startswith(b"/mw/")
    finally:
        for s in (sub, pub):
            s.close(linger=0)
        osc_in.close()
        osc_out.close()


def _payload(**fields) -> bytes:
    base = {"v": PROTOCOL_VERSION, "type": "frame", "stream": "bad", "seq": 0, "t": 0.0,
            "joints": ["a", "b"], "pos": np.zeros(6, "<f4").tobytes()}
    base.update(fields)
    return msgpack.packb({k: v for k, v in base.items() if v is not ...})


def test_malformed_input_is_counted_by_reason_and_other_streams_keep_results(daemon_factory, demo_library):
    # The rate limit counts frames by the daemon's clock as it takes them; here the daemon shares
    # the test's interpreter, so keep the limit well below its speed and pace the good stream under it.
    daemon = daemon_factory(**{"streams.max_frame_rate_hz": 200.0})
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    pub = publisher(daemon)
    good = clip_frames(demo_library / "wave_1.bvh", "good")
    nan_pos = np.zeros(6, "<f4")
    nan_pos[3] = np.nan
    garbage = [
        [b"frame/bad", b"\xc1\xc1 not msgpack"],                                 # not_msgpack
        [b"frame/bad", msgpack.packb([1, 2, 3])],                               # bad_schema
        [b"frame/bad", _payload(seq="zero")],                                   # bad_schema
        [b"frame/bad", _payload(v="9.0")],                                      # bad_version
        [b"frame/bad", _payload(pos=np.zeros(9, "<f4").tobytes())],             # bad_shape
        [b"frame/bad", _payload(pos=nan_pos.tobytes())],                        # non_finite
        [b"frame/bad", b"\x00" * (daemon.service.limits.max_message_bytes + 10)],  # too_large
        [b"frame/bad", _payload(joints=["a", "b"], pos=np.zeros(6, "<f4").tobytes())],  # rig_unmapped
        [b"frame/other", _payload()],                                           # bad_topic
    ]
    flood = clip_frames(demo_library / "walk_0.bvh", "flood")
    # The flooding stream: 600 frames encoded beforehand and sent at once, far above
    # max_frame_rate_hz (200/s, burst 100), then more of them between the good frames.
    n_burst = 600
    flood_parts = [wire.encode(Frame(stream="flood", seq=k, t=k / 30.0, positions=flood[k % len(flood)].positions,
                                     joints=flood[0].joints)) for k in range(n_burst + 2 * len(good))]
    try:
        for parts in flood_parts[:n_burst]:
            pub.send_multipart(parts)
        for i, frame in enumerate(good):
            pub.send_multipart(wire.encode(frame))
            pub.send_multipart(garbage[i % len(garbage)])
            pub.send_multipart(flood_parts[n_burst + 2 * i])
            pub.send_multipart(flood_parts[n_burst + 2 * i + 1])
            time.sleep(0.01)  # pacing the good stream at <= 100 frames/s, not synchronisation
        messages = collect(sub, last_rank_reached("good", good[-1].seq, 4))
        ranks = ranks_of(messages, "good")
        labels = Counter(r.results[0].label for r in ranks if r.results)
        assert labels.most_common(1)[0][0] == "wave", labels
        drops = daemon.request("status").result["drops"]
        for reason in ("not_msgpack", "bad_schema", "bad_version", "bad_shape", "non_finite",
                       "rig_unmapped", "bad_topic", "rate_limited"):
            assert drops.get(reason, 0) > 0, (reason, drops)
        # libzmq cuts the oversize message itself (MAXMSGSIZE) or decode refuses it; either way
        # it never reaches a stream, and the good stream above kept its results.
    finally:
        sub.close(linger=0)
        pub.close(linger=0)


def test_control_commands(daemon, demo_index):
    assert daemon.request("ping").result == "pong"
    clips = daemon.request("list_clips").result
    assert {c["label"] for c in clips} >= {"walk", "wave", "kick"}
    params = daemon.request("set_params", top_k=3, enter=0.6).result
    assert params["top_k"] == 3 and params["enter"] == 0.6
    assert daemon.request("get_params").result["top_k"] == 3
    # Every match setting is a live parameter, the vote width included.
    assert daemon.request("set_params", vote_width=0.0).result["vote_width"] == 0.0
    assert daemon.request("set_params", vote_width=0.25).result["vote_width"] == 0.25
    assert not daemon.request("set_params", vote_width=-1.0).ok
    bad = daemon.request("set_params", exit=0.9)
    assert not bad.ok and "exit" in bad.error
    assert not daemon.request("no_such_command").ok
    reloaded = daemon.request("reload").result
    assert reloaded["n_clips"] == len(clips)
    assert not daemon.request("reload", path="/nonexistent/index").ok
    assert daemon.request("ping").result == "pong"  # the failed reload kept the old index
    declared = daemon.request("declare_skeleton", skeleton="rig1", joints=list(synth.JOINT_NAMES)).result
    assert declared["n_joints"] == len(synth.JOINT_NAMES)
