"""``wire.decode_frame``'s hot path gives what the general ``wire.decode`` gives, for every input.

``decode`` never takes the hot path; on a two-part message with a frame topic the two
must agree exactly: the same Frame (fields, array bytes, dtype, read-only), or the same
error class, reason and text. Maps are mutated key by key (nil, wrong types, bounds,
extra keys) and as bytes.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.protocol import wire, wire_maps
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import Frame

LIMITS = Limits(max_joints=6, max_name_len=8, max_stream_id_len=8)
NAMES = ("hips", "head", "l_hand")
BASE = wire.to_map(Frame("s1", 3, 0.25, np.arange(9, dtype=np.float32).reshape(3, 3), joints=NAMES))

VALUES: list[Any] = [
    None, True, 0, -1, 1, 2**64 - 1, -(2**63), 0.5, float("nan"), float("inf"), 1e39, "", "s1", "s2", "y", "z", "m",
    "mm", "x" * 9, "a\x00b", [], ["hips"], list(NAMES), ["hips", "hips", "x"], ["hips", 3, "x"], ["h" * 9, "a", "b"],
    {}, b"", b"\x00" * 12, b"\x00" * 36, b"\x00" * 35, b"\x00" * 84, np.float32(np.nan).tobytes() * 9,
    np.full(9, 1e30, np.float32).tobytes(), [[0, 0, 0]] * 3, [[0, 0]] * 3, "1.1", "1.0", "2.0", "frame", "rank",
]
KEYS = ("v", "type", "stream", "seq", "t", "joints", "skeleton", "pos", "units", "up", "extra")


def _outcome(decode, parts: list[bytes]) -> tuple:
    try:
        frame = decode(parts, LIMITS)
    except ProtocolError as exc:
        return ("error", type(exc).__name__, exc.reason, str(exc))
    pos = frame.positions
    return ("frame", frame.stream, frame.seq, type(frame.seq), frame.t, type(frame.t), frame.joints, frame.skeleton,
            frame.units, frame.up, pos.dtype.str, pos.shape, pos.tobytes(), pos.flags.writeable)


def _agree(parts: list[bytes]) -> None:
    assert _outcome(wire.decode_frame, parts) == _outcome(wire.decode, parts), parts


def test_a_valid_frame_takes_the_hot_path_unchanged():
    parts = wire.encode(Frame("s1", 3, 0.25, np.ones((3, 3)), joints=NAMES))
    # The hot path vouches for it (it returns None for whatever it leaves to the general path).
    assert wire_maps.frame_from_map(msgpack.unpackb(parts[1]), "s1", LIMITS) is not None
    assert wire_maps.frame_from_map(msgpack.unpackb(parts[1]), "s2", LIMITS) is None
    frame = wire.decode_frame(parts, LIMITS)
    assert frame.joints == NAMES and frame.positions.dtype == np.float32 and not frame.positions.flags.writeable
    _agree(parts)


@pytest.mark.parametrize("key", KEYS)
def test_every_key_set_to_every_value_decodes_alike(key):
    for value in VALUES:
        m = dict(BASE)
        m[key] = value
        stream = m.get("stream") if isinstance(m.get("stream"), str) else "s1"
        for topic in (b"frame/" + stream.encode("utf-8", "surrogatepass"), b"frame/s1", b"frame/\xff"):
            _agree([topic, msgpack.packb(m, use_bin_type=True)])
        del m[key]
        _agree([b"frame/s1", msgpack.packb(m, use_bin_type=True)])


@settings(max_examples=300, deadline=None)
@given(changes=st.dictionaries(st.sampled_from(KEYS), st.sampled_from(VALUES), max_size=4),
       drop=st.sets(st.sampled_from(KEYS), max_size=2))
def test_random_maps_decode_alike(changes, drop):
    m = {k: v for k, v in {**BASE, **changes}.items() if k not in drop}
    _agree([b"frame/s1", msgpack.packb(m, use_bin_type=True)])


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_mutated_bytes_decode_alike(data):
    payload = bytearray(msgpack.packb(BASE, use_bin_type=True))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    _agree([b"frame/s1", bytes(payload)])


def test_oversized_and_non_bytes_parts_decode_alike():
    payload = msgpack.packb(BASE, use_bin_type=True)
    small = Limits(max_message_bytes=len(payload) + 7)
    for parts in ([b"frame/s1", payload], [bytearray(b"frame/s1"), payload], [b"frame/s1", memoryview(payload)]):
        for limits in (small, Limits(max_message_bytes=len(payload) + 8)):
            assert _outcome(lambda p, _, lim=limits: wire.decode_frame(p, lim), parts) == \
                _outcome(lambda p, _, lim=limits: wire.decode(p, lim), parts)
