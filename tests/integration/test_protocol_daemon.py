"""Protocol 1.1 rules the real daemon must keep on loopback (issue 10 items 3, 4, 5, 7, 11).

OSC out keeps its slot count when ``set_params`` changes ``top_k``; the control socket names
``wrong_message_type`` and ``bad_parts`` (with a ``reason`` code and no dump of the payload);
``declare_skeleton`` refuses what a frame would be refused for, with the frame's reason.
"""

from __future__ import annotations

import re
import socket

import pytest
import zmq
from pythonosc.osc_bundle import OscBundle

from motionwords.clients import synth
from motionwords.protocol import wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import ControlReply, ControlRequest, Frame, Status

pytestmark = pytest.mark.integration

RECV_TIMEOUT_MS = 5000


def dealer(daemon) -> zmq.Socket:
    sock = daemon.context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(daemon.control)
    return sock


def exchange(sock: zmq.Socket, parts: list[bytes]) -> ControlReply:
    sock.send_multipart(parts)
    assert sock.poll(RECV_TIMEOUT_MS), f"no control reply to {parts!r:.80}"
    got = sock.recv_multipart()
    reply = wire.decode([got[-1]])
    assert isinstance(reply, ControlReply)
    return reply


def test_control_socket_names_the_wrong_message_and_the_wrong_parts(daemon):
    frame = Frame("stage-1", 0, 0.0, [[0.0, 1.0, 0.0]], joints=("hips",))
    topic, payload = wire.encode(frame)
    status_payload = wire.encode(Status(1.0, 0, 0, 0, {}, "", "", 0))[1]
    ping = wire.encode(ControlRequest("ping", {}, 5))[0]
    sock = dealer(daemon)
    try:
        cases = [
            ([topic, payload], "wrong_message_type"),          # a frame, topic and all
            ([payload], "wrong_message_type"),                 # a frame without its topic
            ([status_payload], "wrong_message_type"),          # a status payload
            ([b"", ping, b"x"], "bad_parts"),                  # 3-part DEALER message: 2 after the delimiter
        ]
        for parts, reason in cases:
            reply = exchange(sock, parts)
            assert not reply.ok and reply.reason == reason, (parts[0][:20], reply)
            assert reply.error and len(reply.error) < 400
            # No raw dump of the payload: at most a short hex prefix of it.
            assert payload.hex() not in reply.error and repr(ping)[2:30] not in reply.error, reply.error
        assert exchange(sock, [b"", ping]).result == "pong"
    finally:
        sock.close(linger=0)


@pytest.mark.parametrize("skeleton, joints, reason", [
    ("rig-a", ["hips", "hips"], "bad_joints"),
    ("rig-a", ["hips", "he\x00ad"], "bad_joints"),
    ("r" * 129, ["hips"], "too_long"),
    ("rig\nb", ["hips"], "bad_value"),
    ("rig-a", [], "bad_joints"),
    ("rig-a", "hips", "bad_schema"),
])
def test_declare_skeleton_refuses_what_a_frame_would_be_refused_for(daemon, skeleton, joints, reason):
    reply = daemon.request("declare_skeleton", skeleton=skeleton, joints=joints)
    assert not reply.ok and reply.reason == reason, reply


def test_declare_skeleton_accepts_no_break_and_zero_width_spaces(daemon):
    reply = daemon.request("declare_skeleton", skeleton="rig\u00a0a", joints=["hips\u200b", "head"])
    assert reply.ok and reply.result["n_joints"] == 2, reply


def test_osc_slot_count_stays_the_configured_top_k_after_set_params(daemon):
    assert daemon.request("get_params").result["top_k"] == 5
    assert daemon.request("set_params", top_k=3).result["top_k"] == 3
    osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc_out.bind(("127.0.0.1", daemon.osc_out_port))
    osc_out.settimeout(RECV_TIMEOUT_MS / 1000)
    pub = daemon.context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 0)
    pub.connect(daemon.frames)
    motion = synth.generate(synth.ClipSpec("wave", duration_s=6.0, seed=3))
    try:
        # PUB/SUB drops what is sent before the connection is up: send until the daemon sees a probe.
        for i, positions in enumerate(forward_kinematics(motion)):
            pub.send_multipart(wire.encode(Frame("probe", i, i * motion.frame_time_s, positions,
                                                 joints=motion.skeleton.names)))
            if any(s["stream"] == "probe" for s in daemon.request("list_streams").result):
                break
        else:
            raise AssertionError("the daemon never saw the probe stream")
        for i, positions in enumerate(forward_kinematics(motion)):
            pub.send_multipart(wire.encode(Frame("slots", i, i * motion.frame_time_s, positions,
                                                 joints=motion.skeleton.names)))
        addresses: list[str] = []
        while "/mw/match" not in addresses:  # the first ranking bundle of the stream (timeout: fail)
            datagram = osc_out.recv(65536)
            if datagram.startswith(b"#bundle"):
                addresses = [m.address for m in OscBundle(datagram)]
        slots = {int(m[1]) for a in addresses if (m := re.fullmatch(r"/mw/slots/rank/(\d+)/score", a))}
        matches = addresses.count("/mw/match")
        assert slots == {0, 1, 2, 3, 4}, slots  # the channel set of the configuration, not of set_params
        assert matches <= 3
    finally:
        pub.close(linger=0)
        osc_out.close()


def test_why_a_stream_was_rig_unmapped_is_in_the_status_reply(daemon):
    pub = daemon.context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.connect(daemon.frames)
    names = tuple(f"bone{i}" for i in range(14)) + ("LeftHand",)
    frame = Frame("odd-rig", 0, 0.0, [[0.0, float(i), 0.0] for i in range(15)], joints=names)
    try:
        for seq in range(200):  # until the daemon has refused one (PUB/SUB may lose the first)
            pub.send_multipart(wire.encode(Frame("odd-rig", seq, seq / 30, frame.positions, joints=names)))
            status = daemon.request("status").result
            if status["drops"]["rig_unmapped"]:
                break
        why = status["last_drops"]["rig_unmapped"]
        assert "odd-rig" in why and "l_hip" in why, why  # names the stream and a missing canonical joint
    finally:
        pub.close(linger=0)
