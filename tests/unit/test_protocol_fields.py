"""Protocol 1.1 field rules: the public validators, the Skeleton message and the reply's reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from motionwords.protocol import names, wire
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
        names.validate_skeleton(skeleton, joints)
    assert info.value.reason == reason


def test_validate_skeleton_and_frames_agree_on_every_name():
    # The same names through declare_skeleton's validator and through a frame: same verdict.
    for joints in (["hips", "head"], ["hips", "hips"], ["hips", ""], ["a\u00a0b", "c\u200bd"], ["a\x85b", "c"]):
        try:
            names.validate_skeleton("rig", joints)
            declared = None
        except ProtocolError as exc:
            declared = exc.reason
        try:
            wire.decode_frame(wire.encode(Frame("s", 0, 0.0, np.zeros((len(joints), 3)), joints=tuple(joints))))
            framed = None
        except ProtocolError as exc:
            framed = exc.reason
        assert declared == framed, joints


def test_validate_stream_id_counts_code_points():
    limits = Limits(max_stream_id_len=2)
    assert names.validate_stream_id("\U0001f600\U0001f600", limits) == "\U0001f600\U0001f600"
    with pytest.raises(LimitExceeded):
        names.validate_stream_id("abc", limits)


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


@pytest.mark.parametrize("value, kwargs, rule", [
    (0, {"lo": 1, "integer": True}, "must be an int >= 1, got 0"),
    (2.0, {"lo": 1, "integer": True}, "must be an int >= 1, got float 2.0"),
    (True, {"lo": 0, "hi": 5}, "must be a number in [0, 5], got bool True"),
    ("3", {"lo": 0}, "must be a number >= 0, got str '3'"),
    (0.0, {"lo": 0.0, "hi": 1.0, "lo_open": True}, "must be in (0.0, 1.0], got 0.0"),
    (1.0, {"lo": 0.0, "hi": 1.0, "hi_open": True}, "must be in [0.0, 1.0), got 1.0"),
    (float("nan"), {"lo": 0.0, "hi": 1.0}, "must be in [0.0, 1.0], got nan"),
    (float("inf"), {}, "must be a finite number, got inf"),
    (11, {"hi": 10}, "must be <= 10, got 11"),
])
def test_check_range_names_the_key_the_rule_and_what_arrived(value, kwargs, rule):
    from motionwords.protocol.errors import ConfigError
    from motionwords.protocol.fields import check_range

    with pytest.raises(ConfigError) as info:
        check_range("section.key", value, **kwargs)
    assert info.value.key == "section.key"
    assert str(info.value) == f"config key 'section.key': {rule}"
    # Another error class gets the name in the message; a DecodeError the wire's reasons.
    with pytest.raises(ValueError, match=r"^section\.key must be "):
        check_range("section.key", value, error=ValueError, **kwargs)
    with pytest.raises(DecodeError) as decode_info:
        check_range("Frame.t", value, error=DecodeError, **kwargs)
    assert decode_info.value.reason == ("bad_schema" if rule.endswith(("float 2.0", "bool True", "str '3'"))
                                        else "bad_value")


def test_check_range_returns_what_passes_unchanged():
    from motionwords.protocol.fields import check_range

    assert check_range("k", 3, lo=1, hi=3, integer=True) == 3
    assert type(check_range("k", np.int64(2), lo=1, integer=True)) is np.int64
    assert check_range("k", 0.5, lo=0.0, hi=1.0, lo_open=True, hi_open=True) == 0.5
    assert check_range("k", 10**30, lo=0) == 10**30  # no float conversion of big ints


def test_limits_refuse_with_the_range_rule():
    from motionwords.protocol.errors import ConfigError

    for bad, shown in ((0, "0"), (True, "bool True"), (1.5, "float 1.5")):
        with pytest.raises(ConfigError) as info:
            Limits(max_joints=bad)
        assert info.value.key == "limits.max_joints"
        assert str(info.value) == f"config key 'limits.max_joints': must be an int >= 1, got {shown}"
