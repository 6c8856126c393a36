"""Protocol 1.1 field rules: the public validators, the Skeleton message and the reply's reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from motionwords.protocol import fields, wire
from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded, ProtocolError
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import ControlReply, Frame, Skeleton


@pytest.mark.parametrize("skeleton, joints, cls, reason", [
    (None, ["hips"], DecodeError, "bad_schema"),
    ("", ["hips"], DecodeError, "bad_value"),
    ("rig\x7f", ["hips"], DecodeError, "bad_value"),
    ("r" * 129, ["hips"], LimitExceeded, "too_long"),
    ("rig", ("hips",) * 0, InvalidFrame, "bad_joints"),
    ("rig", {"hips": 1}, DecodeError, "bad_schema"),
    ("rig", ["j"] * 513, LimitExceeded, "too_many_joints"),
    ("rig", ["hips", "hips"], InvalidFrame, "bad_joints"),
    ("rig", ["hips", 3], InvalidFrame, "bad_joints"),
    ("rig", ["hips", "a\u2029b"], InvalidFrame, "bad_joints"),
    ("rig", ["hips", "n" * 129], LimitExceeded, "too_long"),
])
def test_validate_skeleton_refuses_with_the_frame_reasons(skeleton, joints, cls, reason):
    with pytest.raises(cls) as info:
        fields.validate_skeleton(skeleton, joints)
    assert info.value.reason == reason


def test_validate_skeleton_and_frames_agree_on_every_name():
    # The same names through declare_skeleton's validator and through a frame: same verdict.
    for names in (["hips", "head"], ["hips", "hips"], ["hips", ""], ["a\u00a0b", "c\u200bd"], ["a\x85b", "c"]):
        try:
            fields.validate_skeleton("rig", names)
            declared = None
        except ProtocolError as exc:
            declared = exc.reason
        try:
            wire.decode_frame(wire.encode(Frame("s", 0, 0.0, np.zeros((len(names), 3)), joints=tuple(names))))
            framed = None
        except ProtocolError as exc:
            framed = exc.reason
        assert declared == framed, names


def test_validate_stream_id_counts_code_points():
    limits = Limits(max_stream_id_len=2)
    assert fields.validate_stream_id("\U0001f600\U0001f600", limits) == "\U0001f600\U0001f600"
    with pytest.raises(LimitExceeded):
        fields.validate_stream_id("abc", limits)


def test_skeleton_message_is_read_only_and_checks_its_pose():
    pose = np.ones((15, 3))
    sk = Skeleton("s", 1, 0.5, pose, body_size=0.3)
    assert sk.positions.dtype == np.float32 and not sk.positions.flags.writeable
    pose[0, 0] = 7.0
    assert sk.positions[0, 0] == 1.0  # a copy of the caller's array
    assert wire.topic_of(sk) == b"skeleton/s"
    back = wire.decode(wire.encode(sk))
    assert isinstance(back, Skeleton) and np.array_equal(back.positions, sk.positions) and back.body_size == 0.3
    for bad, reason in ((np.ones((14, 3)), "bad_shape"), (np.full((15, 3), np.inf), "non_finite")):
        with pytest.raises(InvalidFrame) as info:
            Skeleton("s", 1, 0.5, bad)
        assert info.value.reason == reason
    with pytest.raises(DecodeError) as info:
        Skeleton("s", 1, 0.5, np.ones((15, 3)), body_size=0.0)
    assert info.value.reason == "bad_value"


def test_reply_reason_is_nil_when_ok_and_optional_on_input():
    with pytest.raises(DecodeError):
        ControlReply(True, "pong", None, 1, "bad_args")
    old = wire.to_map(ControlReply(False, None, "no", 1))
    del old["reason"]  # a 1.0 daemon's reply
    assert wire.decode([msgpack.packb(old)]).reason is None
    assert wire.decode(wire.encode(ControlReply(False, None, "no", 1, "unknown_command"))).reason == "unknown_command"
