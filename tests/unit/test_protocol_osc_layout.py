"""``OscFrameAssembler``'s layout path (``osc_layout``) accepts exactly what its general bundle walk accepts.

The assembler reads a bundle laid out as its stream's last one (same bytes but the joint values
and the header) with numpy. The reference here is the general path alone: an assembler whose
layouts never recognise a bundle. A warmed assembler (its layout learnt from a valid bundle)
and the reference must give the same frames (every field, dtype, read-only flag) or the same
error (class, reason, text) on valid bundles, value changes (NaN, inf, denormals, -0.0), header
changes, byte mutations, cuts, extensions, and changed limits; and on the plain bundles of a
sender the layout path must be the one taken (else these tests would test nothing).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_message_builder import OscMessageBuilder

from motionwords.protocol import osc
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import Frame
from motionwords.protocol.osc import OscFrameAssembler
from motionwords.protocol.osc_layout import FrameLayouts, JointBlock

JOINTS = ("hips", "a-rather-long-joint-name", "x", "spine", "héad")
# Under the first four the sender's bundle passes (its layout is learnt), under the last three it does not.
LIMITS = [Limits(), Limits(max_streams=1), Limits(max_stream_id_len=3), Limits(max_message_bytes=320),
          Limits(max_name_len=8), Limits(max_joints=4), Limits(max_message_bytes=296)]


class _Never:
    """Layouts that recognise nothing: the assembler's general path alone."""

    def read(self, datagram, limits):
        return None

    def learn(self, datagram, frames, limits):
        pass


def general(limits: Limits = DEFAULT_LIMITS) -> OscFrameAssembler:
    assembler = OscFrameAssembler(limits)
    assembler._layouts = _Never()  # the reference: no layout path
    return assembler


def frame(stream="s1", seq=4, t=0.5, joints=JOINTS, units="m", up=None, scale=1.0) -> Frame:
    n = len(joints)
    pos = (np.arange(3 * n, dtype=np.float32).reshape(n, 3) - 4) * np.float32(scale)
    return Frame(stream, seq, t, pos, joints=joints, units=units, up=up)


def outcome(assembler: OscFrameAssembler, datagram) -> tuple:
    try:
        frames = assembler.feed(datagram)
    except ProtocolError as exc:
        return ("error", type(exc).__name__, exc.reason, str(exc))
    return ("ok", [(f.stream, type(f.seq), f.seq, type(f.t), f.t, f.joints, f.skeleton, f.units, f.up,
                    f.positions.dtype.str, f.positions.shape, f.positions.flags.writeable,
                    f.positions.tobytes()) for f in frames])


def warmed(limits: Limits = DEFAULT_LIMITS, *frames: Frame) -> OscFrameAssembler:
    """An assembler that has read these frames' bundles (their layouts learnt where the limits let them pass)."""
    assembler = OscFrameAssembler(limits)
    for f in frames or (frame(),):
        try:
            assembler.feed(osc.frame_bundle(f))
        except ProtocolError:
            assert any(getattr(limits, k) != getattr(DEFAULT_LIMITS, k) for k in ("max_name_len", "max_joints",
                                                                                  "max_message_bytes"))
    return assembler


def value_offsets(datagram: bytes) -> list[int]:
    """Byte offsets of every x, y, z float32 of a frame_bundle datagram."""
    offsets, i = [], 16
    i += 4 + int.from_bytes(datagram[i:i + 4], "big")  # the header element
    while i < len(datagram):
        size = int.from_bytes(datagram[i:i + 4], "big")
        end = i + 4 + size
        offsets += [end - 12, end - 8, end - 4]
        i = end
    return offsets


def test_a_sender_bundle_is_read_by_its_layout_and_alike():
    first, second = frame(), frame(seq=5, t=0.75, scale=-2.5)
    assembler = warmed(Limits(), first)
    layouts = assembler._layouts
    assert layouts.n_blocks == 1
    # The layout path recognises the next bundle of the stream on its own (the general path is not needed) ...
    direct = layouts.read(osc.frame_bundle(second), assembler.limits)
    assert direct is not None and np.array_equal(direct.positions, second.positions)
    # ... and the assembler gives what the general path gives.
    assert outcome(assembler, osc.frame_bundle(second)) == outcome(general(), osc.frame_bundle(second))
    assert outcome(assembler, osc.frame_bundle(second))[0] == "ok"


@pytest.mark.parametrize("fields", [dict(units="cm"), dict(units="unknown", up="z"), dict(up="y"),
                                    dict(seq=2**40, t=1.7e9 + 1 / 3), dict(seq=0, t=-5.0), dict(stream="s1é")])
def test_every_header_field_of_a_sender_bundle_is_read_by_the_layout_path_alike(fields):
    assembler = warmed(DEFAULT_LIMITS, frame(**{"stream": fields.get("stream", "s1")}))
    datagram = osc.frame_bundle(frame(**fields))
    assert assembler._layouts.read(datagram, assembler.limits) is not None
    got = outcome(assembler, datagram)
    assert got == outcome(general(), datagram)
    f = frame(**fields)
    assert got[1][0][:9] == (f.stream, int, f.seq, float, f.t, JOINTS, None, f.units, f.up)


def test_a_new_stream_or_rig_is_learnt_and_a_changed_rig_replaces_the_layout():
    assembler = warmed()
    other = frame(stream="s2", joints=("a", "b"))
    assert assembler._layouts.read(osc.frame_bundle(other), assembler.limits) is None  # not yet known
    assert outcome(assembler, osc.frame_bundle(other)) == outcome(general(), osc.frame_bundle(other))
    assert assembler._layouts.n_blocks == 2
    renamed = frame(joints=("hips", "a-rather-long-joint-name", "y", "spine", "héad"))
    assert assembler._layouts.read(osc.frame_bundle(renamed), assembler.limits) is None
    assert outcome(assembler, osc.frame_bundle(renamed)) == outcome(general(), osc.frame_bundle(renamed))
    assert assembler._layouts.read(osc.frame_bundle(renamed), assembler.limits) is not None
    assert assembler._layouts.read(osc.frame_bundle(frame()), assembler.limits) is None  # the old one is gone


def test_layouts_are_bounded_by_max_streams_and_forgotten_when_the_limits_change():
    limits = Limits(max_streams=3)
    assembler = warmed(limits, *(frame(stream=f"s{k}") for k in range(5)))
    assert assembler._layouts.n_blocks == 3
    assert assembler._layouts.read(osc.frame_bundle(frame(stream="s4")), limits) is not None
    assert assembler._layouts.read(osc.frame_bundle(frame(stream="s0")), limits) is None  # the oldest went
    # New limits: what was learnt under the old ones is not used (it may not hold under these).
    tight = Limits(max_streams=3, max_name_len=8)
    assembler.limits = tight
    assert outcome(assembler, osc.frame_bundle(frame(stream="s4"))) == outcome(general(tight),
                                                                              osc.frame_bundle(frame(stream="s4")))
    assert outcome(assembler, osc.frame_bundle(frame(stream="s4")))[2] == "too_long"
    assert assembler._layouts.n_blocks == 0


def _bundle(*messages: bytes) -> bytes:
    out = b"#bundle\x00" + bytes(8)
    for m in messages:
        out += len(m).to_bytes(4, "big") + m
    return out


_PLAIN = osc.frame_messages(frame())  # header, joints..., commit


@pytest.mark.parametrize("datagram", [
    _bundle(*_PLAIN[:-1], *osc.frame_messages(frame(stream="s2"))[:-1]),  # two frames in one bundle
    _bundle(*_PLAIN),  # a commit inside
    _bundle(*_PLAIN[:-1], _PLAIN[-1], _PLAIN[0]),  # a commit, then an empty frame
    _bundle(_bundle(*_PLAIN[:-1])),  # nested
    _bundle(_PLAIN[0], _bundle(*_PLAIN[1:-1])),  # the joints nested
    _PLAIN[0],  # the plain form
    _bundle(_PLAIN[0]),  # a frame without joints
], ids=["two-frames", "commit", "commit-then-header", "nested", "nested-joints", "plain", "no-joints"])
def test_other_layouts_are_not_learnt_and_read_alike(datagram):
    assembler, reference = warmed(), general()
    for _ in range(3):  # again: whatever was learnt from it must not change the next reading
        assert outcome(assembler, datagram) == outcome(reference, datagram)


def test_bundles_of_other_shapes_have_no_joint_block():
    bundle = osc.frame_bundle(frame())
    offset = 20 + int.from_bytes(bundle[16:20], "big")
    head = osc._JOINT_HEAD
    block = JointBlock.learn(bundle, offset, head)
    assert block is not None and block.joints == JOINTS and block.xyz.size == 3 * len(JOINTS)
    assert JointBlock.learn(bundle, offset, b"/mw/other\x00\x00\x00,sfff\x00\x00\x00") is None
    assert JointBlock.learn(bundle, offset - 4, head) is None  # starts inside the header
    assert JointBlock.learn(bundle, len(bundle), head) is None  # no joints
    assert JointBlock.learn(bundle[:-4], offset, head) is None  # cut inside the last element
    commit = osc.frame_messages(frame())[-1]
    assert JointBlock.learn(bundle + len(commit).to_bytes(4, "big") + commit, offset, head) is None
    # A block reads only a datagram of its own length and bytes.
    assert block.positions(bundle + bytes(4), offset) is None
    assert block.positions(bundle, offset - 4) is None
    assert np.array_equal(block.positions(bundle, offset), frame().positions)


def test_the_layout_path_reads_only_bytes():
    assembler = warmed()
    datagram = osc.frame_bundle(frame(seq=9))
    assert assembler._layouts.read(bytearray(datagram), assembler.limits) is None
    for form in (bytearray(datagram), memoryview(datagram)):
        assert outcome(assembler, form) == outcome(general(), datagram)


F32_BITS = st.one_of(
    st.sampled_from([0x7FC00000, 0x7F800000, 0xFF800000, 0x80000000, 0x00000001, 0x807FFFFF, 0x7F7FFFFF,
                     0xFFFFFFFF, 0x3F800000]),
    st.integers(0, 2**32 - 1))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_changed_values_read_alike(data):
    """Any float32 bits in any value slot: NaN and inf refused alike, denormals and -0.0 kept bit for bit."""
    datagram = bytearray(osc.frame_bundle(frame(seq=7)))
    slots = value_offsets(bytes(datagram))
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.sampled_from(slots))
        datagram[at:at + 4] = data.draw(F32_BITS).to_bytes(4, "big")
    datagram = bytes(datagram)
    assembler = warmed()
    got = outcome(assembler, datagram)
    assert got == outcome(general(), datagram)
    # A finite frame is read by the layout path itself.
    assert (assembler._layouts.read(datagram, assembler.limits) is not None) == (got[0] == "ok")


HEADER_ARGS = st.one_of(
    st.tuples(st.sampled_from(["s1", "", "s2", "x" * 200, "s\x01", "é"]), st.sampled_from(["s"])),
    st.tuples(st.sampled_from([0, 5, 2**31 - 1, -1]), st.just("i")),
    st.tuples(st.sampled_from([2**40, -(2**40), 2**63 - 1]), st.just("h")),
    st.tuples(st.sampled_from([0.25, float("inf"), float("nan"), -0.0, 1e300, 5e9]), st.just("d")),
    st.tuples(st.sampled_from([0.25, float("inf"), -0.0, 3e38]), st.just("f")),
    st.tuples(st.sampled_from(["m", "cm", "", "furlong", "y", "z", "unknown"]), st.just("s")),
)


def _message(address: str, args) -> bytes:
    builder = OscMessageBuilder(address=address)
    for value, tag in args:
        builder.add_arg(value, tag)
    return builder.build().dgram


@settings(max_examples=300, deadline=None)
@given(args=st.lists(HEADER_ARGS, min_size=0, max_size=6),
       address=st.sampled_from([osc.ADDR_FRAME, osc.ADDR_JOINT, osc.ADDR_COMMIT, "/mw/framex"]),
       limits=st.sampled_from(LIMITS))
def test_changed_headers_read_alike(args, address, limits):
    """Any header (types, values, counts, address) before a known joint block: the same frame or error."""
    joints = [m for m in osc.frame_messages(frame())[1:-1]]
    datagram = _bundle(_message(address, args), *joints)
    assert outcome(warmed(limits), datagram) == outcome(general(limits), datagram)


@settings(max_examples=500, deadline=None)
@given(data=st.data())
def test_mutated_bundles_read_alike(data):
    """Byte mutations anywhere past the bundle tag, cuts and extensions, under several limits."""
    base = osc.frame_bundle(frame(seq=data.draw(st.sampled_from([1, 2**33])), t=0.125))
    datagram = bytearray(base)
    for _ in range(data.draw(st.integers(0, 4))):
        i = data.draw(st.integers(8, len(datagram) - 1))
        datagram[i] = data.draw(st.sampled_from([0, 0x2C, 0x73, 0x66, 0x69, 0x68, 0x64, 0x78, 0xFF, 0x7F, 0x80,
                                                 0x01, 0x04, 0x2F]))
    change = data.draw(st.sampled_from(["none", "cut4", "cut8", "cut1", "pad4", "pad1", "element"]))
    if change.startswith("cut"):
        datagram = datagram[:-int(change[3:])]
    elif change.startswith("pad"):
        datagram += bytes(int(change[3:]))
    elif change == "element":
        extra = data.draw(st.sampled_from([osc.frame_messages(frame())[1], osc.frame_messages(frame())[-1],
                                           osc.frame_messages(frame())[0], b"#bundle\x00" + bytes(8)]))
        datagram += len(extra).to_bytes(4, "big") + extra
    datagram = bytes(datagram)
    limits = data.draw(st.sampled_from(LIMITS))
    assembler = warmed(limits)
    assert outcome(assembler, datagram) == outcome(general(limits), datagram)
    assert outcome(assembler, datagram) == outcome(general(limits), datagram)  # after learning from it


@settings(max_examples=100, deadline=None)
@given(names=st.lists(st.text(st.characters(codec="utf-8"), min_size=0, max_size=9), min_size=1, max_size=6),
       sizes=st.lists(st.sampled_from([0, 4, 8, -4, 3]), min_size=1, max_size=3))
def test_learnt_from_odd_joint_names_and_element_sizes_read_alike(names, sizes):
    """Names of any text (empty, duplicate, NUL-free or not), and element sizes off by a word or two."""
    joint_messages = [_message(osc.ADDR_JOINT, [(n, "s"), (1.0, "f"), (2.0, "f"), (3.0, "f")]) for n in names]
    header = _message(osc.ADDR_FRAME, [("s1", "s"), (3, "i"), (0.5, "d")])
    for k, extra in enumerate(sizes):
        m = joint_messages[k % len(joint_messages)]
        joint_messages[k % len(joint_messages)] = m + bytes(max(extra, 0)) if extra >= 0 else m[:extra]
    first = _bundle(header, *joint_messages)
    moved = bytearray(first)
    for at in value_offsets(first)[:3] if first.count(b"/mw/joint") == len(names) else []:
        moved[at:at + 4] = struct.pack(">f", 9.5)
    for limits in (Limits(), Limits(max_name_len=4)):
        assembler, reference = OscFrameAssembler(limits), general(limits)
        for datagram in (first, bytes(moved), first):
            assert outcome(assembler, datagram) == outcome(reference, datagram)


def test_a_run_of_many_streams_with_a_rig_change_reads_alike():
    rng = np.random.default_rng(0)
    rigs = [JOINTS, ("a", "b", "c"), tuple(f"j{k}" for k in range(30))]
    assembler, reference = OscFrameAssembler(Limits(max_streams=4)), general(Limits(max_streams=4))
    n_direct = 0
    for i in range(300):
        k = int(rng.integers(0, 6))
        joints = rigs[(k + (i > 150)) % len(rigs)]
        pos = rng.normal(size=(len(joints), 3)).astype(np.float32)
        datagram = osc.frame_bundle(Frame(f"p{k}", i, i / 120, pos, joints=joints))
        n_direct += assembler._layouts.read(datagram, assembler.limits) is not None
        assert outcome(assembler, datagram) == outcome(reference, datagram)
    assert n_direct > 150  # most bundles of six streams over four layouts went the layout way


def test_layouts_take_the_callers_header_parser():
    seen = []

    def header(args):
        seen.append(args)
        return osc.OscFrameAssembler()._header(args)

    layouts = FrameLayouts(osc.ADDR_FRAME, osc._JOINT_HEAD, header)
    datagram = osc.frame_bundle(frame())
    limits = Limits()
    assert layouts.read(datagram, limits) is None and seen  # parsed, then no block
    layouts.learn(datagram, [frame()], limits)
    got = layouts.read(osc.frame_bundle(frame(seq=11)), limits)
    assert got is not None and got.seq == 11 and seen[-1][:2] == ["s1", 11]
    layouts.learn(datagram, [frame(), frame()], limits)  # two frames: no block of one frame's layout
    layouts.learn(datagram, [frame(joints=("a", "b", "c", "d", "e"))], limits)  # names not the bundle's
    assert layouts.read(osc.frame_bundle(frame(seq=12)), limits).seq == 12  # the block learnt first stands
