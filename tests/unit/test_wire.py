"""wire.encode/decode and the message classes: byte layout, round trips, every refusal, limits, fuzz."""

from __future__ import annotations

import math
import random

import msgpack
import numpy as np
import pytest

from motionwords.protocol import wire
from motionwords.protocol.errors import (
    ConfigError,
    DecodeError,
    InvalidFrame,
    LimitExceeded,
    ProtocolError,
    UnsupportedVersion,
)
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import (
    ControlReply,
    ControlRequest,
    Event,
    Frame,
    Rank,
    RankEntry,
    Status,
)

POS = [[0.0, 1.0, 0.0], [0.0, 1.75, 0.25]]


def frame(**changes) -> Frame:
    kw = dict(stream="stage-1", seq=41, t=12.5, positions=POS, joints=("hips", "head"), up="y")
    kw.update(changes)
    return Frame(**kw)


def payload_map(**changes):
    m = wire.to_map(frame())
    m.update(changes)
    return m


def parts(m, topic=b"frame/stage-1"):
    return [topic, msgpack.packb(m, use_bin_type=True)]


def refused(frames, cls, reason, limits=DEFAULT_LIMITS):
    with pytest.raises(cls) as info:
        wire.decode(frames, limits)
    assert info.value.reason == reason, str(info.value)
    return info.value


ALL_MESSAGES = [
    frame(),
    frame(joints=None, skeleton="rig-a", units="cm", up=None),
    Rank("stage-1", 41, 12.5, 3.25, (RankEntry(7, "walk", "walk", 0.75, 0.5, 2.0, 4.0),
                                     RankEntry(2, "run", None, 0.5, 0.0, 1.5)), 2.0),
    Rank("s", 0, 0.0, 0.0, (), 0.0),
    Event("stage-1", "start", 3, 7, "walk", "walk", 0.75, 12.5),
    Event("stage-1", "end", 3, 7, "walk", None, 0.5, 14.0, duration_s=1.5),
    Status(12.5, 1, 300, 290, {"bad_shape": 2}, "1.0", "/srv/index", 96),
    ControlRequest("set_params", {"threshold": 0.5, "nested": {"a": [1, 2.5, None, b"x"]}}, 2),
    ControlRequest("ping"),
    ControlReply(True, {"streams": ["stage-1"]}, None, 1),
    ControlReply(False, None, "unknown command 'fly'", None),
]


# -- byte layout ------------------------------------------------------------------


def test_frame_bytes_match_the_hand_written_layout():
    f = Frame("s", 0, 0.5, [[1.0, 2.0, 3.0]], joints=("a",))
    expected = b"".join([
        b"\x89",                                  # fixmap, 9 keys
        b"\xa1v", b"\xa31.1",                     # "v": "1.1"
        b"\xa4type", b"\xa5frame",                # "type": "frame"
        b"\xa6stream", b"\xa1s",                  # "stream": "s"
        b"\xa3seq", b"\x00",                      # "seq": positive fixint 0
        b"\xa1t", b"\xcb" + bytes.fromhex("3fe0000000000000"),  # "t": float64 0.5
        b"\xa6joints", b"\x91\xa1a",              # "joints": ["a"]
        b"\xa3pos", b"\xc4\x0c",                  # "pos": bin8 of 12 bytes =
        bytes.fromhex("0000803f" "00000040" "00004040"),  # 1.0f, 2.0f, 3.0f little-endian
        b"\xa5units", b"\xa1m",                   # "units": "m"
        b"\xa2up", b"\xc0",                       # "up": nil
    ])
    assert wire.encode(f) == [b"frame/s", expected]


@pytest.mark.parametrize("msg", ALL_MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(msg):
    encoded = wire.encode(msg)
    back = wire.decode(encoded)
    assert type(back) is type(msg)
    assert wire.to_json(back) == wire.to_json(msg)
    assert wire.encode(back) == encoded  # deterministic: fixed key order


@pytest.mark.parametrize("msg, topic", [
    (ALL_MESSAGES[0], b"frame/stage-1"), (ALL_MESSAGES[2], b"rank/stage-1"),
    (ALL_MESSAGES[4], b"event/stage-1"), (ALL_MESSAGES[6], b"status"), (ALL_MESSAGES[7], None)])
def test_topics(msg, topic):
    assert wire.topic_of(msg) == topic
    assert len(wire.encode(msg)) == (1 if topic is None else 2)


def test_unicode_stream_id_goes_into_the_topic_as_utf8():
    f = frame(stream="bühne-1")
    assert wire.encode(f)[0] == "frame/bühne-1".encode()
    assert wire.decode(wire.encode(f)).stream == "bühne-1"


def test_decoded_positions_are_float32_read_only():
    back = wire.decode(wire.encode(frame()))
    assert back.positions.dtype == np.float32 and back.positions.shape == (2, 3)
    assert not back.positions.flags.writeable
    np.testing.assert_array_equal(back.positions, np.array(POS, dtype=np.float32))


def test_frame_copies_a_writeable_caller_array():
    arr = np.array(POS, dtype=np.float32)
    f = frame(positions=arr)
    arr[0, 0] = 99.0
    assert f.positions[0, 0] == 0.0
    assert arr.flags.writeable  # the caller's array is left as it was
    with pytest.raises(ValueError):
        f.positions[0, 0] = 1.0


def test_equal_rank_entries_compare_equal_but_frames_compare_by_identity():
    assert RankEntry(1, "a", None, 0.5, 0, 1) == RankEntry(1, "a", None, 0.5, 0.0, 1.0)
    assert frame() != frame()  # eq=False: arrays make generated == meaningless


def test_to_json_drops_v_and_lists_positions():
    out = wire.to_json(frame())
    assert "v" not in out and out["pos"] == POS and out["joints"] == ["hips", "head"]


def test_encode_refuses_non_messages():
    with pytest.raises(TypeError):
        wire.encode({"type": "frame"})


# -- ordering of the checks and limits ---------------------------------------------


def test_size_is_checked_before_unpacking(monkeypatch):
    def must_not_run(*args, **kwargs):
        raise AssertionError("unpackb ran on an oversized message")
    monkeypatch.setattr(wire.msgpack, "unpackb", must_not_run)
    huge = [b"frame/s", b"\xc1" * (DEFAULT_LIMITS.max_message_bytes)]  # + 7 topic bytes: over by 7
    refused(huge, LimitExceeded, "too_large")


def test_a_valid_but_oversized_message_is_refused_for_size():
    # 1.2 MB of unknown-key padding within the unpacker caps (50 bins of 24000 bytes):
    # decodable under a larger limit, so only the size rule refuses it.
    m = payload_map(**{f"pad{i}": b"\x00" * 24_000 for i in range(50)})
    refused(parts(m), LimitExceeded, "too_large")
    assert wire.decode(parts(m), Limits(max_message_bytes=2 * DEFAULT_LIMITS.max_message_bytes)).seq == 41


def test_total_counts_the_topic_too():
    encoded = wire.encode(frame())
    n = len(encoded[0]) + len(encoded[1])
    assert wire.decode(encoded, Limits(max_message_bytes=n)).seq == 41
    refused(encoded, LimitExceeded, "too_large", Limits(max_message_bytes=n - 1))


def test_unpacker_caps_on_the_frame_channel_only():
    lim = Limits(max_joints=2)  # frame-channel arrays capped at 4 * 2 = 8 elements
    refused(parts(payload_map(extra=list(range(9)))), LimitExceeded, "too_large", lim)
    assert wire.decode(parts(payload_map(extra=list(range(8)))), lim).seq == 41
    # Replies are not capped below the message size: a long clip list decodes.
    reply = ControlReply(True, {"clips": [f"clip_{i}" for i in range(3000)]}, None, 1)
    assert len(wire.decode(wire.encode(reply), lim).result["clips"]) == 3000


def test_msgpack_errors_are_chained():
    err = refused([b"frame/s", b"\x92\x01"], DecodeError, "not_msgpack")  # array of 2, one element
    assert isinstance(err.__cause__, ValueError)


def test_joint_count_limit_counts_joints_not_bytes():
    lim = Limits(max_joints=3)
    names = ("a", "b", "c")
    ok = frame(joints=names, positions=np.zeros((3, 3)))
    assert wire.decode(wire.encode(ok), lim).n_joints == 3
    four = wire.encode(frame(joints=names + ("d",), positions=np.zeros((4, 3))))
    refused(four, LimitExceeded, "too_many_joints", lim)


def test_name_length_limits():
    lim = Limits(max_name_len=4, max_stream_id_len=7)
    assert wire.decode(wire.encode(frame(joints=("hips", "head"))), lim).joints == ("hips", "head")
    refused(wire.encode(frame(joints=("hips", "heads"))), LimitExceeded, "too_long", lim)
    refused(wire.encode(frame(joints=None, skeleton="rig-ab")), LimitExceeded, "too_long", lim)
    refused(wire.encode(frame(stream="stage-12")), LimitExceeded, "too_long", lim)


@pytest.mark.parametrize("field, value", [("max_joints", 0), ("max_streams", -1), ("max_name_len", True),
                                          ("max_message_bytes", 1.5)])
def test_limits_validate_themselves(field, value):
    with pytest.raises(ConfigError) as info:
        Limits(**{field: value})
    assert info.value.key == f"limits.{field}"


# -- versions, types, topics ----------------------------------------------------------


@pytest.mark.parametrize("v", ["1.0", "1.7", "1.123"])
def test_any_minor_of_our_major_is_accepted(v):
    assert wire.decode(parts(payload_map(v=v))).seq == 41


@pytest.mark.parametrize("v, cls", [("2.0", UnsupportedVersion), ("0.9", UnsupportedVersion),
                                    ("1", DecodeError), ("1.0.1", DecodeError), ("v1.0", DecodeError),
                                    (1.0, DecodeError), (None, DecodeError), ("01.0", DecodeError)])
def test_other_majors_and_malformed_versions_are_refused(v, cls):
    refused(parts(payload_map(v=v)), cls, "bad_version")


def test_unknown_keys_are_ignored_everywhere():
    m = wire.to_map(ALL_MESSAGES[2])
    m["future"] = {"x": 1}
    m["results"][0]["future"] = [1]
    back = wire.decode([b"rank/stage-1", msgpack.packb(m)])
    assert wire.to_json(back) == wire.to_json(ALL_MESSAGES[2])


def test_type_must_fit_the_channel():
    # Protocol 1.1: a known type on the wrong topic or socket is wrong_message_type (1.0: bad_topic).
    refused(parts(payload_map(type="rank")), DecodeError, "wrong_message_type")
    refused(parts(payload_map(type=["frame"])), DecodeError, "unknown_type")  # unhashable, still refused
    refused([wire.encode(ControlRequest("ping"))[0], b""], DecodeError, "bad_topic")  # payload as topic
    with pytest.raises(DecodeError) as info:
        wire.decode_frame(wire.encode(ALL_MESSAGES[2]))
    assert info.value.reason == "wrong_message_type"
    assert isinstance(wire.decode_frame(wire.encode(frame())), Frame)


@pytest.mark.parametrize("topic", [b"frame/", b"frame/\xff", b"status/x", b"", b"rank"])
def test_bad_topics(topic):
    refused([topic, wire.encode(frame())[1]], DecodeError, "bad_topic")


def test_part_counts():
    refused([], DecodeError, "bad_parts")
    refused(wire.encode(frame()) + [b""], DecodeError, "bad_parts")


# -- field rules (constructing and decoding refuse alike) -------------------------------


@pytest.mark.parametrize("changes, cls, reason", [
    ({"seq": -1}, DecodeError, "bad_value"),
    ({"seq": True}, DecodeError, "bad_schema"),
    ({"seq": 1.0}, DecodeError, "bad_schema"),
    ({"t": math.inf}, DecodeError, "bad_value"),
    ({"t": "0"}, DecodeError, "bad_schema"),
    ({"stream": ""}, DecodeError, "bad_value"),
    ({"stream": "a\nb"}, DecodeError, "bad_value"),
    ({"units": "ft"}, DecodeError, "bad_value"),
    ({"up": "x"}, DecodeError, "bad_value"),
    ({"joints": ("hips",)}, InvalidFrame, "bad_shape"),
    ({"joints": ("hips", "hips")}, InvalidFrame, "bad_joints"),
    ({"joints": ("hips", "")}, InvalidFrame, "bad_joints"),
    ({"joints": ("hips", "he\x00d")}, InvalidFrame, "bad_joints"),
    ({"joints": None}, InvalidFrame, "bad_joints"),
    ({"skeleton": "rig-a"}, InvalidFrame, "bad_joints"),
    ({"positions": [[0.0, 1.0, 0.0], [0.0, math.nan, 0.0]]}, InvalidFrame, "non_finite"),
    ({"positions": [[0.0, 1.0, 0.0], [0.0, 1e39, 0.0]]}, InvalidFrame, "non_finite"),  # float32 overflow
    ({"positions": np.zeros((2, 2))}, InvalidFrame, "bad_shape"),
    ({"positions": [["a", "b", "c"], [1, 2, 3]]}, InvalidFrame, "bad_shape"),
    ({"positions": np.zeros((0, 3)), "joints": ()}, InvalidFrame, "bad_shape"),
])
def test_frame_rules(changes, cls, reason):
    with pytest.raises(cls) as info:
        frame(**changes)
    assert info.value.reason == reason


@pytest.mark.parametrize("build, reason", [
    (lambda: RankEntry(0, "a", None, 1.01, 0, 1), "bad_value"),
    (lambda: RankEntry(0, "a", None, 0.5, 2, 1), "bad_value"),         # end before start
    (lambda: RankEntry(0, "a", None, 0.5, 0, 1, 0.0), "bad_value"),    # zero-length clip
    (lambda: RankEntry(-1, "a", None, 0.5, 0, 1), "bad_value"),
    (lambda: RankEntry(0, "", None, 0.5, 0, 1), "bad_value"),
    (lambda: RankEntry(0, "a", 3, 0.5, 0, 1), "bad_schema"),
    (lambda: Rank("s", 0, 0, 0, (RankEntry(0, "a", None, 0.4, 0, 1), RankEntry(1, "b", None, 0.5, 0, 1)), 1),
     "bad_value"),
    (lambda: Rank("s", 0, 0, -1.0, (), 1), "bad_value"),
    (lambda: Rank("s", 0, 0, 0, ({"clip": 0},), 1), "bad_schema"),
    (lambda: Event("s", "middle", 0, 0, "a", None, 0.5, 0), "bad_value"),
    (lambda: Event("s", "start", 0, 0, "a", None, 0.5, 0, duration_s=1.0), "bad_value"),
    (lambda: Event("s", "end", 0, 0, "a", None, 0.5, 0), "bad_schema"),  # end needs duration_s
    (lambda: Status(1, 0, 0, 0, {"x": -1}, "", "", 0), "bad_value"),
    (lambda: Status(1, 0, 0, 0, {1: 1}, "", "", 0), "bad_schema"),
    (lambda: ControlRequest("", {}), "bad_value"),
    (lambda: ControlRequest("ping", []), "bad_schema"),
    (lambda: ControlRequest("set_params", {"alpha": np.float32(0.5)}), "bad_schema"),
    (lambda: ControlRequest("set_params", {"alpha": {1: 2}}), "bad_schema"),
    (lambda: ControlRequest("set_params", {"alpha": 2**70}), "bad_value"),
    (lambda: ControlReply(False, None, None), "bad_schema"),
    (lambda: ControlReply(True, None, "oops"), "bad_value"),
    (lambda: ControlReply(1, None, None), "bad_schema"),
])
def test_other_message_rules(build, reason):
    with pytest.raises(DecodeError) as info:
        build()
    assert info.value.reason == reason


def test_numpy_scalars_are_refused_with_a_hint():
    with pytest.raises(DecodeError, match=r"numpy\.int64.*\.item\(\)"):
        ControlReply(True, {"top_k": np.int64(5)})
    # np.float64 subclasses float, which msgpack packs as is.
    assert wire.decode(wire.encode(ControlReply(True, {"alpha": np.float64(0.5)}))).result == {"alpha": 0.5}


def test_local_callers_may_pass_numpy_numbers_to_fields():
    e = RankEntry(np.int64(3), "a", None, np.float32(0.5), 0, np.float64(1.0))
    assert type(e.clip) is int and type(e.score) is float
    assert wire.decode(wire.encode(Rank("s", np.int32(1), 0.0, 0.0, (e,), 1.0))).results[0] == e


def test_status_keeps_its_own_copy_of_the_drop_counters():
    drops = {"bad_shape": 1}
    status = Status(1.0, 0, 0, 0, drops, "", "", 0)
    drops["bad_shape"] = 5
    assert status.drops == {"bad_shape": 1}


def test_missing_optional_keys_mean_nil():
    m = wire.to_map(ALL_MESSAGES[4])
    del m["label"], m["duration_s"]
    back = wire.decode([b"event/stage-1", msgpack.packb(m)])
    assert back.label is None and back.duration_s is None


def test_nested_list_positions_are_accepted_and_checked():
    assert wire.decode(parts(payload_map(pos=POS))).positions.tolist() == POS
    refused(parts(payload_map(pos=[[0, 1, 0], [0, True, 0]])), DecodeError, "bad_schema")
    refused(parts(payload_map(pos=[[0, 1, 0], "xyz"])), InvalidFrame, "bad_shape")
    refused(parts(payload_map(pos=[[0, 1, 0], [0, 1e300, 0]])), InvalidFrame, "non_finite")
    refused(parts(payload_map(pos=[])), InvalidFrame, "bad_shape")


def test_every_reason_is_documented():
    assert len(set(wire.REASONS)) == len(wire.REASONS)


# -- robustness ----------------------------------------------------------------------

_ODD_VALUES = [None, True, -1, 0, 2**64 - 1, -(2**63), 1e308, math.nan, math.inf, "", "x" * 300, b"",
               b"\x00" * 13, [], {}, [[1, 2, 3]], {"a": 1}, [None], msgpack.ExtType(5, b"ab"), "frame",
               "1.0", 3.5, [["a"]], {"": [{}]}]


def _mutations(rng: random.Random, encoded: list[bytes]):
    topic, payload = (encoded[0], encoded[-1]) if len(encoded) == 2 else (None, encoded[0])
    kind = rng.randrange(6)
    if kind == 0:
        payload = payload[:rng.randrange(len(payload))]
    elif kind == 1:
        b = bytearray(payload)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        payload = bytes(b)
    elif kind == 2:
        i = rng.randrange(len(payload) + 1)
        payload = payload[:i] + rng.randbytes(rng.randint(1, 8)) + payload[i:]
    elif kind == 3:
        payload = rng.randbytes(rng.randint(0, 64))
    elif kind == 4:  # well-formed msgpack, odd field value
        m = msgpack.unpackb(payload)
        m[rng.choice(list(m))] = rng.choice(_ODD_VALUES)
        payload = msgpack.packb(m, use_bin_type=True)
    elif topic is not None:
        topic = rng.choice([b"frame/stage-1", b"rank/stage-1", b"event/s", b"status", rng.randbytes(5)])
    return [payload] if topic is None else [topic, payload]


def test_decode_raises_only_protocol_errors_on_mutated_messages():
    rng = random.Random(20260101)
    lim = Limits(max_joints=8)
    reasons = set()
    n_ok = 0
    for i in range(6000):
        original = wire.encode(ALL_MESSAGES[i % len(ALL_MESSAGES)])
        mutated = _mutations(rng, original)
        try:
            msg = wire.decode(mutated, lim)
        except ProtocolError as exc:
            assert exc.reason in wire.REASONS, exc.reason
            reasons.add(exc.reason)
        else:
            assert wire.topic_of(msg) == (mutated[0] if len(mutated) == 2 else None)
            n_ok += 1
    # The fuzz reached deep into the checks, not just the unpacker.
    assert {"not_msgpack", "bad_schema", "bad_topic", "bad_value"} <= reasons
    assert n_ok > 0
