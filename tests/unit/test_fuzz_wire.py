"""Bad input, systematically: property tests of every wire decoder (issue 9).

Every decoder of untrusted bytes -- ``wire.decode`` (ZeroMQ payloads and multipart
messages), ``wire.decode_frame`` and ``wire.decode_control`` (the daemon's sockets),
``osc.OscFrameAssembler.feed`` (OSC datagrams and bundles, plain and bundle form) -- is fed
generated input: random bytes, random msgpack maps built around valid messages, byte
mutations of valid encodings, and OSC bundles with nested, truncated and negative-size
elements. The properties, for every case:

* it returns a valid message or raises the project's own ``ProtocolError`` with a ``reason``
  from ``errors.DROP_REASONS``; never another exception;
* a message it returns re-encodes, and decodes again to the same bytes;
* it finishes within a bounded time (a SIGALRM guard turns a hang into a failure: the
  1.0 OSC bundle parser looped forever on a negative element size);
* it never allocates far beyond its input (``tracemalloc`` peak, for the header-lies
  cases: containers and bins that claim millions of elements in a few bytes).

Derandomised, so CI sees the same cases every run; the whole file takes a few seconds.
"""

from __future__ import annotations

import contextlib
import math
import signal
import struct
import time
import tracemalloc
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from motionwords.protocol import errors, osc, wire
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import (
    ControlReply,
    ControlRequest,
    Event,
    Frame,
    Rank,
    RankEntry,
    Skeleton,
    Status,
)

FUZZ = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SMALL = Limits(max_message_bytes=64 * 1024, max_joints=32, max_streams=4, max_stream_id_len=16, max_name_len=16)
CASE_TIMEOUT_S = 2.0

POSE = np.linspace(0.0, 1.0, 45, dtype=np.float32).reshape(15, 3)
MESSAGES = [
    Frame("stage-1", 41, 12.5, [[0.0, 1.0, 0.0], [0.0, 1.75, 0.25]], joints=("hips", "head"), up="y"),
    Frame("cam-2", 0, 0.0, np.ones((3, 3)), skeleton="rig-a", units="cm"),
    Rank("stage-1", 41, 12.5, 3.25, (RankEntry(7, "walk", "walk", 0.75, 0.5, 2.0, 4.0),
                                     RankEntry(2, "run", None, 0.5, 0.0, 1.5)), 2.0),
    Event("stage-1", "end", 3, 7, "walk", "walk", 0.5, 14.0, duration_s=1.5),
    Status(12.5, 1, 300, 290, {"bad_shape": 2}, "mw 1", "/srv/index", 96),
    Skeleton("stage-1", 41, 12.5, POSE, body_size=0.3),
    ControlRequest("set_params", {"enter": 0.5, "top_k": 5}, 2),
    ControlReply(False, None, "no such command", 9, "unknown_command"),
]
ENCODED = [wire.encode(m) for m in MESSAGES]
TOPICS = [b"frame/stage-1", b"rank/stage-1", b"event/stage-1", b"status", b"skeleton/stage-1", b"frame/",
          b"frame/\xff", b"nonsense", b""]


@contextlib.contextmanager
def time_bound(seconds: float = CASE_TIMEOUT_S) -> Iterator[None]:
    """Fail (not hang) when the body runs longer than ``seconds``."""
    def expired(signum: int, frame: Any) -> None:
        raise TimeoutError(f"decoder still running after {seconds} s")
    previous = signal.signal(signal.SIGALRM, expired)
    # pytest-timeout may own SIGALRM too: give its timer back, less the time spent here.
    outer_s, _ = signal.setitimer(signal.ITIMER_REAL, seconds)
    started = time.monotonic()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if outer_s > 0:
            signal.setitimer(signal.ITIMER_REAL, max(outer_s - (time.monotonic() - started), 1e-3))


def check_wire(decoder: Any, parts: list[bytes], limits: Limits = SMALL) -> None:
    with time_bound():
        try:
            msg = decoder(parts, limits)
        except errors.ProtocolError as exc:
            assert exc.reason in errors.DROP_REASONS, exc.reason
            assert len(str(exc)) < 1000  # what, where, the rule: never a dump of the input
            return
    again = wire.encode(msg)
    assert wire.encode(wire.decode(again)) == again


def check_osc(assembler: osc.OscFrameAssembler, datagram: bytes, source: Any = None) -> None:
    with time_bound():
        try:
            frames = assembler.feed(datagram, source)
        except errors.ProtocolError as exc:
            assert exc.reason in errors.DROP_REASONS, exc.reason
            return
    for frame in frames:
        assert isinstance(frame, Frame)
        assert frame.n_joints <= assembler.limits.max_joints
    assert assembler.n_open <= assembler.limits.max_streams


# -- ZeroMQ -------------------------------------------------------------------------

PLAIN = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20) | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=20,
)


@FUZZ
@given(parts=st.lists(st.binary(max_size=200), max_size=4), decoder=st.sampled_from(
    [wire.decode, wire.decode_frame, wire.decode_control]))
def test_random_multipart_messages(parts, decoder):
    check_wire(decoder, parts)


@FUZZ
@given(topic=st.sampled_from(TOPICS), payload=st.binary(max_size=300))
def test_random_payloads_under_every_topic(topic, payload):
    check_wire(wire.decode, [topic, payload])
    check_wire(wire.decode_control, [payload])


@FUZZ
@given(which=st.integers(0, len(MESSAGES) - 1), data=st.data())
def test_valid_maps_with_fields_replaced_removed_or_added(which, data):
    m = wire.to_map(MESSAGES[which])
    for key in data.draw(st.lists(st.sampled_from(sorted(m)), max_size=3, unique=True)):
        if data.draw(st.booleans()):
            del m[key]
        else:
            m[key] = data.draw(PLAIN)
    m.update(data.draw(st.dictionaries(st.text(max_size=6), PLAIN, max_size=2)))
    payload = msgpack.packb(m, use_bin_type=True)
    topic = ENCODED[which][0] if len(ENCODED[which]) == 2 else None
    parts = [payload] if topic is None else [data.draw(st.sampled_from([topic, *TOPICS])), payload]
    check_wire(wire.decode, parts)
    check_wire(wire.decode_frame, parts)
    check_wire(wire.decode_control, parts)


@FUZZ
@given(which=st.integers(0, len(MESSAGES) - 1), data=st.data())
def test_byte_mutations_of_valid_encodings(which, data):
    parts = [bytearray(p) for p in ENCODED[which]]
    payload = parts[-1]
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        at = data.draw(st.integers(0, max(0, len(payload) - 1)))
        if op == "flip" and payload:
            payload[at] ^= data.draw(st.integers(1, 255))
        elif op == "cut":
            del payload[at:]
        else:
            payload[at:at] = data.draw(st.binary(min_size=1, max_size=8))
    check_wire(wire.decode, [bytes(p) for p in parts])


@FUZZ
@given(joints=st.lists(st.text(max_size=20), max_size=40), stream=st.text(max_size=24),
       pos=st.one_of(st.binary(max_size=600), st.lists(st.lists(st.floats() | st.integers(-2**70, 2**70),
                                                                 max_size=4), max_size=40)))
def test_frames_with_generated_names_strings_and_positions(joints, stream, pos):
    m = {**wire.to_map(MESSAGES[0]), "stream": stream, "joints": joints, "pos": pos}
    try:
        payload = msgpack.packb(m, use_bin_type=True)
    except (OverflowError, ValueError):  # ints beyond 64 bits cannot be packed at all
        return
    check_wire(wire.decode_frame, [b"frame/" + stream.encode("utf-8", "surrogatepass"), payload])


@pytest.mark.parametrize("payload", [
    b"\xdd\xff\xff\xff\xff",                      # array32 claiming 4 G elements
    b"\xdf\xff\xff\xff\xff",                      # map32 claiming 4 G pairs
    b"\xdb\xff\xff\xff\xffab",                    # str32 claiming 4 GB
    b"\xc6\xff\xff\xff\xffab",                    # bin32 claiming 4 GB
    b"\x81\xa3pos\xc6\x7f\xff\xff\xff",            # a frame's pos claiming 2 GB
    b"\x91" * 5000 + b"\xc0",                      # 5000 nested arrays
])
@pytest.mark.parametrize("topic", [b"frame/s", b"rank/s", None])
def test_lying_headers_allocate_nothing_large(payload, topic):
    parts = [payload] if topic is None else [topic, payload]
    tracemalloc.start()
    try:
        check_wire(wire.decode, parts)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 * 1024 * 1024, peak


# -- OSC ----------------------------------------------------------------------------


def ostr(s: bytes) -> bytes:
    return s + b"\x00" * (4 - len(s) % 4)


OSC_ARG = st.one_of(
    st.tuples(st.just("i"), st.integers(-(2**31), 2**31 - 1).map(lambda v: struct.pack(">i", v))),
    st.tuples(st.just("h"), st.integers(-(2**63), 2**63 - 1).map(lambda v: struct.pack(">q", v))),
    st.tuples(st.just("f"), st.floats(width=32).map(lambda v: struct.pack(">f", v))),
    st.tuples(st.just("d"), st.floats().map(lambda v: struct.pack(">d", v))),
    st.tuples(st.just("s"), st.text(max_size=20).map(lambda v: ostr(v.encode("utf-8", "surrogatepass")))),
    st.tuples(st.sampled_from("bTFNmc"), st.binary(max_size=8)),
)
OSC_MESSAGE = st.builds(
    lambda address, args: ostr(address) + ostr(("," + "".join(t for t, _ in args)).encode()) + b"".join(
        v for _, v in args),
    st.sampled_from([b"/mw/frame", b"/mw/joint", b"/mw/commit", b"/mw/other", b"/", b"x"]),
    st.lists(OSC_ARG, max_size=6),
)


def bundle(elements: list[bytes], sizes: list[int | None] | None = None) -> bytes:
    out = b"#bundle\x00" + (1).to_bytes(8, "big")
    for i, e in enumerate(elements):
        size = len(e) if sizes is None or sizes[i] is None else sizes[i]
        out += struct.pack(">i", size) + e
    return out


OSC_BUNDLE = st.recursive(
    st.lists(OSC_MESSAGE, max_size=6).map(bundle),
    lambda inner: st.lists(inner | OSC_MESSAGE, max_size=4).map(bundle),
    max_leaves=12,
)


@FUZZ
@given(datagram=st.binary(max_size=300))
def test_random_datagrams(datagram):
    check_osc(osc.OscFrameAssembler(SMALL), datagram)
    check_osc(osc.OscFrameAssembler(SMALL), b"#bundle\x00" + datagram)


@FUZZ
@given(datagrams=st.lists(st.one_of(OSC_MESSAGE, OSC_BUNDLE), min_size=1, max_size=8),
       sources=st.lists(st.integers(0, 5), min_size=8, max_size=8))
def test_generated_messages_and_nested_bundles_in_sequence(datagrams, sources):
    assembler = osc.OscFrameAssembler(SMALL)
    for datagram, source in zip(datagrams, sources):
        check_osc(assembler, datagram, source)


@FUZZ
@given(elements=st.lists(OSC_MESSAGE, min_size=1, max_size=5), data=st.data())
def test_bundles_with_lying_sizes_and_truncation(elements, data):
    sizes = [data.draw(st.one_of(st.none(), st.integers(-(2**31), 2**31 - 1), st.integers(-8, 64)))
             for _ in elements]
    datagram = bundle(elements, sizes)
    cut = data.draw(st.integers(0, len(datagram)))
    check_osc(osc.OscFrameAssembler(SMALL), datagram[:cut] if data.draw(st.booleans()) else datagram)


def test_deep_nesting_is_refused_quickly():
    element = osc.frame_bundle(MESSAGES[0])
    for _ in range(200):
        element = bundle([element])
    with pytest.raises(errors.DecodeError) as info, time_bound():
        osc.OscFrameAssembler().feed(element)
    assert info.value.reason == "osc_parse"


def test_the_time_guard_can_fail():
    with pytest.raises(TimeoutError), time_bound(0.05):
        while True:
            math.sqrt(2.0)
