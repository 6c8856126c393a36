"""``osc_codec.parse_message`` reads what python-osc reads, and refuses what it refuses, with the same text;
``OscFrameAssembler``'s direct read of ``/mw/joint`` elements assembles what the general loop assembles.

The reference below is the reader as it was before the direct ``struct`` path: python-osc
for every part. Well-formed messages, truncations, bad padding, bad UTF-8 and random
bytes must give the same (address, args) or the same DecodeError reason and message.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc import osc_message
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.parsing import osc_types

from motionwords.protocol import osc
from motionwords.protocol.errors import DecodeError, InvalidFrame, ProtocolError
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import Frame
from motionwords.protocol.osc import OscFrameAssembler
from motionwords.protocol.osc_codec import message_address, parse_message

_ERRORS = (osc_types.ParseError, osc_message.ParseError, ValueError, IndexError, TypeError, struct.error,
           OverflowError)
_TAGS = frozenset("ifhds")


def reference(element: bytes, addresses: tuple[str, ...] | None) -> tuple[str, list[Any]]:
    if len(element) % 4:
        raise DecodeError(f"OSC message of {len(element)} bytes; OSC messages are a multiple of 4 bytes",
                          reason="osc_parse")
    try:
        address, index = osc_types.get_string(element, 0)
        tags, _ = osc_types.get_string(element, index) if index < len(element) else (",", index)
    except _ERRORS as exc:
        raise DecodeError(f"OSC message {element[:24]!r} does not parse: {exc}", reason="osc_parse") from exc
    if addresses is not None and address not in addresses:
        raise DecodeError(f"OSC address {address!r:.60} is not one of {', '.join(addresses)}", reason="osc_address")
    if not tags.startswith(",") or not _TAGS.issuperset(tags[1:]):
        raise DecodeError(f"{address}: type tags {tags!r:.40} must be ',' then only i, h, f, d, s",
                          reason="osc_args")
    try:
        return address, osc_message.OscMessage(element).params
    except _ERRORS as exc:
        raise DecodeError(f"{address}: arguments do not parse: {exc}", reason="osc_parse") from exc


def outcome(fn, element: bytes, addresses=None) -> tuple:
    try:
        address, args = fn(element, addresses)
    except DecodeError as exc:
        return ("error", exc.reason, str(exc))
    # repr: NaN != NaN, and -0.0 must stay -0.0
    return ("ok", address, repr(args), [type(a) for a in args])


def message(address: str, *args: tuple[Any, str]) -> bytes:
    b = OscMessageBuilder(address=address)
    for value, tag in args:
        b.add_arg(value, tag)
    return b.build().dgram


SAMPLES = [
    message("/mw/joint", ("hips", "s"), (1.5, "f"), (-0.0, "f"), (float("nan"), "f")),
    message("/mw/frame", ("stage 1", "s"), (7, "i"), (0.25, "d"), ("m", "s"), ("", "s")),
    message("/mw/frame", ("s\u00e9", "s"), (2**40, "h"), (3, "i")),
    message("/mw/commit", ("abc", "s")),
    message("/VMC/Ext/Bone/Pos", ("Hips", "s"), *[(0.5 * k, "f") for k in range(7)]),
    message("/long", *[(float(k), "f") for k in range(70)], ("end", "s")),  # past the planned tag lengths
    b"/mw/commit\x00\x00",
    b"/abc",
    b"/ab\x00,s\x00\x00\xff\xfe\x00\x00",
]


@pytest.mark.parametrize("element", SAMPLES)
def test_samples_and_every_cut_of_them_read_alike(element):
    for addresses in (None, ("/mw/frame", "/mw/joint", "/mw/commit")):
        assert outcome(parse_message, element, addresses) == outcome(reference, element, addresses)
        for cut in range(0, len(element) + 1, 4):
            part = element[:cut]
            assert outcome(parse_message, part, addresses) == outcome(reference, part, addresses), part
    assert parse_message(element)[0] == message_address(element) if outcome(reference, element)[0] == "ok" else True


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_mutated_messages_read_alike(data):
    element = bytearray(data.draw(st.sampled_from(SAMPLES)))
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(element) - 1))
        element[i] = data.draw(st.sampled_from([0, 0x2C, 0x73, 0x66, 0x69, 0x64, 0x68, 0x78, 0xFF, 0x80]))
    element = bytes(element)
    assert outcome(parse_message, element) == outcome(reference, element)
    try:
        expected = ("ok", osc_types.get_string(element, 0)[0]) if len(element) % 4 == 0 else ("error",)
    except _ERRORS:
        expected = ("error",)
    try:
        got = ("ok", message_address(element))
    except DecodeError:
        got = ("error",)
    assert got == expected


@settings(max_examples=300, deadline=None)
@given(raw=st.binary(max_size=48))
def test_random_bytes_read_alike(raw):
    element = b"/" + raw
    element += b"\x00" * (-len(element) % 4)
    assert outcome(parse_message, element) == outcome(reference, element)


class _ReferenceAssembler(OscFrameAssembler):
    """The bundle loop as it was: every element through parse_message (no direct joint read)."""

    def _feed_bundle(self, elements):  # noqa: C901 - a verbatim copy, on purpose
        frames, current = [], None
        for element in elements:
            address, args = parse_message(element, osc._INBOUND)
            if address == osc.ADDR_FRAME:
                if current is not None:
                    frames.append(current.commit())
                current = self._header(args)
            elif current is None:
                if address == osc.ADDR_JOINT:
                    self._joint_name(args)
                else:
                    self._commit_stream(args)
                raise InvalidFrame(f"OSC bundle has {address} before any {osc.ADDR_FRAME}", reason="osc_no_header")
            elif address == osc.ADDR_JOINT:
                self._add_joint(current, self._joint_name(args), args)
            else:
                self._check_commit(current, self._commit_stream(args))
                frames.append(current.commit())
                current = None
            self._check_n_frames(frames)
        if current is not None:
            frames.append(current.commit())
            self._check_n_frames(frames)
        return frames


def _feed_outcome(assembler, datagram: bytes) -> tuple:
    try:
        frames = assembler.feed(datagram)
    except ProtocolError as exc:
        return ("error", type(exc).__name__, exc.reason, str(exc))
    return ("ok", [(f.stream, f.seq, f.t, f.joints, f.units, f.up, f.positions.tobytes()) for f in frames])


_BUNDLE = osc.frame_bundle(Frame("s1", 4, 0.5, np.arange(9, dtype=np.float32).reshape(3, 3) - 4,
                                 joints=("hips", "a-rather-long-joint", "x")))


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_bundles_assemble_as_before(data):
    datagram = bytearray(_BUNDLE)
    for _ in range(data.draw(st.integers(0, 3))):
        i = data.draw(st.integers(16, len(datagram) - 1))
        datagram[i] = data.draw(st.sampled_from([0, 0x2C, 0x73, 0x66, 0x69, 0x78, 0xFF, 0x7F, 0x80]))
    cut = data.draw(st.sampled_from([len(datagram), len(datagram) - 4, len(datagram) - 8]))
    datagram = bytes(datagram[:cut])
    limits = data.draw(st.sampled_from([Limits(), Limits(max_name_len=8), Limits(max_joints=2)]))
    assert _feed_outcome(OscFrameAssembler(limits), datagram) == _feed_outcome(_ReferenceAssembler(limits), datagram)


def test_a_valid_bundle_is_read_directly_and_alike():
    from motionwords.protocol.osc_codec import split_datagram

    # Every joint element of a sender's bundle starts with the head the direct read looks for.
    assert all(e.startswith(osc._JOINT_HEAD) for e in split_datagram(_BUNDLE)[1:])
    assert _feed_outcome(OscFrameAssembler(), _BUNDLE) == _feed_outcome(_ReferenceAssembler(), _BUNDLE)
    assert _feed_outcome(OscFrameAssembler(), _BUNDLE)[0] == "ok"
