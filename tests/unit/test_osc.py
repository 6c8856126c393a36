"""OSC: inbound assembly (bundle and plain forms, bounds, garbage) and outbound datagrams."""

from __future__ import annotations

import logging
import math
import random
import struct

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from motionwords.protocol import osc, wire
from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded, ProtocolError
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import Event, Frame, Rank, RankEntry

POS = [[0.0, 1.0, 0.0], [0.0, 1.75, 0.25]]


def frame(**changes) -> Frame:
    kw = dict(stream="stage-1", seq=41, t=12.5, positions=POS, joints=("hips", "head"), up="y")
    kw.update(changes)
    return Frame(**kw)


def msg(address: str, *args) -> bytes:
    """OSC message with explicit tags: args are (value, tag)."""
    b = OscMessageBuilder(address=address)
    for value, tag in args:
        b.add_arg(value, tag)
    return b.build().dgram


def bundle(*elements: bytes) -> bytes:
    return b"#bundle\x00" + (1).to_bytes(8, "big") + b"".join(len(e).to_bytes(4, "big") + e for e in elements)


def same(a: Frame, b: Frame) -> bool:
    return wire.to_json(a) == wire.to_json(b)


def refused(assembler, datagram, cls, reason, source=None):
    with pytest.raises(cls) as info:
        assembler.feed(datagram, source)
    assert info.value.reason == reason, str(info.value)
    return info.value


HEADER = msg("/mw/frame", ("stage-1", "s"), (41, "i"), (12.5, "f"))
HIPS = msg("/mw/joint", ("hips", "s"), (0.0, "f"), (1.0, "f"), (0.0, "f"))
HEAD = msg("/mw/joint", ("head", "s"), (0.0, "f"), (1.75, "f"), (0.25, "f"))
COMMIT = msg("/mw/commit", ("stage-1", "s"))


# -- inbound --------------------------------------------------------------------------


def test_frame_bundle_round_trips_through_the_assembler():
    f = frame()
    out = osc.OscFrameAssembler().feed(osc.frame_bundle(f))
    assert len(out) == 1 and same(out[0], f)
    assert out[0].positions.dtype == np.float32


def test_frame_messages_round_trip_in_plain_form():
    f = frame(up=None, units="cm")
    a = osc.OscFrameAssembler()
    datagrams = osc.frame_messages(f)
    assert len(datagrams) == 1 + 2 + 1  # header, 2 joints, commit
    results = [a.feed(d) for d in datagrams]
    assert results[:-1] == [[], [], []]
    assert same(results[-1][0], f) and a.n_open == 0


def test_header_defaults_units_m_and_up_detect():
    out = osc.OscFrameAssembler().feed(bundle(HEADER, HIPS))
    assert out[0].units == "m" and out[0].up is None and out[0].t == 12.5


def test_large_seq_and_precise_t_survive_the_sender_form():
    f = frame(seq=2**40, t=1.7e9 + 0.125)  # t needs a double: float32 spacing here is 128 s
    out = osc.OscFrameAssembler().feed(osc.frame_bundle(f))
    assert out[0].seq == 2**40 and out[0].t == 1.7e9 + 0.125


def test_two_plain_senders_interleave_by_source():
    a = osc.OscFrameAssembler()
    other = [d.replace(b"stage-1", b"stage-2") for d in (HEADER, HEAD, COMMIT)]
    assert a.feed(HEADER, "A") == [] and a.feed(other[0], "B") == []
    assert a.feed(HIPS, "A") == [] and a.feed(other[1], "B") == []
    (b_frame,) = a.feed(other[2], "B")
    (a_frame,) = a.feed(COMMIT, "A")
    assert (a_frame.stream, a_frame.joints) == ("stage-1", ("hips",))
    assert (b_frame.stream, b_frame.joints) == ("stage-2", ("head",))


def test_a_second_frame_in_a_bundle_commits_the_first_and_nesting_flattens():
    second = msg("/mw/frame", ("cam-2", "s"), (7, "h"), (3.0, "d"), ("cm", "s"), ("z", "s"))
    joint = msg("/mw/joint", ("hips", "s"), (1, "i"), (2.0, "f"), (3.0, "d"))
    out = osc.OscFrameAssembler().feed(bundle(bundle(HEADER, HIPS), HEAD, bundle(second, joint)))
    assert [f.stream for f in out] == ["stage-1", "cam-2"]
    assert out[0].joints == ("hips", "head")
    assert out[1].positions.tolist() == [[1.0, 2.0, 3.0]] and out[1].up == "z" and out[1].units == "cm"


def test_commit_inside_a_bundle_is_allowed():
    assert len(osc.OscFrameAssembler().feed(bundle(HEADER, HIPS, COMMIT))) == 1


def test_a_bundle_is_refused_whole_and_leaves_no_state():
    a = osc.OscFrameAssembler()
    bad_second = msg("/mw/frame", ("s2", "s"), (0, "i"), (0.0, "f"))  # no joints: bad_shape
    with pytest.raises(InvalidFrame):
        a.feed(bundle(HEADER, HIPS, bad_second))
    assert a.n_open == 0
    refused(a, HIPS, InvalidFrame, "osc_no_header")  # bundles never open plain-form frames


def test_header_before_commit_reports_the_loss_but_keeps_the_new_frame():
    a = osc.OscFrameAssembler()
    a.feed(HEADER)
    a.feed(HIPS)
    newer = HEADER.replace(struct.pack(">i", 41), struct.pack(">i", 42))
    err = refused(a, newer, InvalidFrame, "osc_incomplete")
    assert "seq 41" in str(err) and "1 joints" in str(err)
    a.feed(HEAD)
    (f,) = a.feed(COMMIT)
    assert f.seq == 42 and f.joints == ("head",)


def test_open_frames_are_bounded_and_the_oldest_is_evicted():
    a = osc.OscFrameAssembler(Limits(max_streams=2))
    a.feed(HEADER, "A")
    a.feed(HEADER, "B")
    refused(a, HEADER, LimitExceeded, "too_many_streams", source="C")
    assert a.n_open == 2
    refused(a, COMMIT, InvalidFrame, "osc_no_header", source="A")  # A was the oldest
    a.feed(HIPS, "C")
    assert len(a.feed(COMMIT, "C")) == 1


def test_joint_limit_drops_the_open_frame():
    a = osc.OscFrameAssembler(Limits(max_joints=1))
    a.feed(HEADER)
    a.feed(HIPS)
    refused(a, HEAD, LimitExceeded, "too_many_joints")
    refused(a, COMMIT, InvalidFrame, "osc_no_header")


def test_bad_joint_args_drop_the_open_frame_but_a_bad_commit_keeps_it():
    a = osc.OscFrameAssembler()
    a.feed(HEADER)
    refused(a, msg("/mw/joint", ("hips", "s"), (0.0, "f"), (1.0, "f")), DecodeError, "osc_args")
    refused(a, COMMIT, InvalidFrame, "osc_no_header")
    a.feed(HEADER)
    a.feed(HIPS)
    refused(a, msg("/mw/commit", ("cam-9", "s")), InvalidFrame, "osc_stream_mismatch")
    refused(a, msg("/mw/commit", (1, "i")), DecodeError, "osc_args")
    assert len(a.feed(COMMIT)) == 1


@pytest.mark.parametrize("datagram, reason", [
    (msg("/mw/frame", (41, "i"), ("stage-1", "s"), (12.5, "f")), "osc_args"),      # order swapped
    (msg("/mw/frame", ("stage-1", "s"), (41.0, "f"), (12.5, "f")), "osc_args"),    # seq not an int
    (msg("/mw/frame", ("stage-1", "s"), (41, "i")), "osc_args"),                   # t missing
    (msg("/mw/frame", ("s", "s"), (0, "i"), (0.0, "f"), ("m", "s"), ("y", "s"), ("x", "s")), "osc_args"),
    (msg("/mw/frame", ("s", "s"), (0, "i"), (0.0, "f"), (True, "T")), "osc_args"),  # tag outside ifhds
    (msg("/mw/commit"), "osc_args"),
    (msg("/mw/status", ("x", "s")), "osc_address"),
    (msg("/mw/frame/", ("x", "s")), "osc_address"),
])
def test_wrong_headers_and_addresses(datagram, reason):
    refused(osc.OscFrameAssembler(), datagram, DecodeError, reason)


def test_frame_rules_apply_at_commit():
    a = osc.OscFrameAssembler()
    nan = msg("/mw/joint", ("head", "s"), (math.nan, "f"), (0.0, "f"), (0.0, "f"))
    refused(a, bundle(HEADER, HIPS, nan), InvalidFrame, "non_finite")
    refused(a, bundle(HEADER, HIPS, HIPS), InvalidFrame, "bad_joints")
    negative = msg("/mw/frame", ("s", "s"), (-1, "i"), (0.0, "f"))
    refused(a, bundle(negative, HIPS), DecodeError, "bad_value")


@pytest.mark.parametrize("datagram", [
    b"",
    b"hello",
    b"#bundle\x00",                                       # no time tag
    bundle() + struct.pack(">i", -4),                     # python-osc's OscBundle never returns on this
    bundle() + struct.pack(">i", 6) + b"/mw/xx",          # size not a multiple of 4
    bundle() + struct.pack(">i", 400) + HEADER,           # size past the end
    bundle(b"\x00\x00\x00\x00"),                          # element neither message nor bundle
    bundle(HEADER)[:-3],
    HEADER[:-2],
    b"/mw/frame\x00\x00\x00,sif\x00\x00\x00\x00stage",   # unterminated string
    b"/mw/\xff\x00\x00\x00",                              # address not UTF-8
])
def test_garbage_is_osc_parse(datagram):
    refused(osc.OscFrameAssembler(), datagram, DecodeError, "osc_parse")


def test_deep_bundle_nesting_is_refused():
    nested = bundle(HEADER, HIPS)
    for _ in range(10):
        nested = bundle(nested)
    refused(osc.OscFrameAssembler(), nested, DecodeError, "osc_parse")


def test_unknown_type_tags_never_reach_python_osc_logging(caplog):
    caplog.set_level(logging.DEBUG)
    refused(osc.OscFrameAssembler(), b"/mw/commit\x00\x00,Q\x00\x00", DecodeError, "osc_args")
    refused(osc.OscFrameAssembler(), bundle(b"\x00\x00\x00\x00"), DecodeError, "osc_parse")
    assert caplog.records == []


def test_size_limits():
    data = osc.frame_bundle(frame())
    assert len(osc.OscFrameAssembler(Limits(max_message_bytes=len(data))).feed(data)) == 1
    refused(osc.OscFrameAssembler(Limits(max_message_bytes=len(data) - 1)), data, LimitExceeded, "too_large")
    refused(osc.OscFrameAssembler(Limits(max_stream_id_len=6)), data, LimitExceeded, "too_long")
    refused(osc.OscFrameAssembler(Limits(max_name_len=3)), data, LimitExceeded, "too_long")


def test_frames_per_bundle_are_bounded():
    frames = [b for i in range(3) for b in (HEADER.replace(b"stage-1", f"stage-{i}".encode()), HIPS)]
    assert len(osc.OscFrameAssembler(Limits(max_streams=3)).feed(bundle(*frames))) == 3
    refused(osc.OscFrameAssembler(Limits(max_streams=2)), bundle(*frames), LimitExceeded, "too_many_streams")


def _mutate(rng: random.Random, data: bytes) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return data[:rng.randrange(len(data))]
    if kind == 1:
        b = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    if kind == 2:
        i = rng.randrange(len(data) + 1)
        return data[:i] + rng.randbytes(rng.randint(1, 8)) + data[i:]
    return rng.choice([b"#bundle\x00", b"/mw/frame\x00\x00\x00", b""]) + rng.randbytes(rng.randint(0, 48))


def test_feed_raises_only_protocol_errors_on_mutated_datagrams():
    rng = random.Random(1234)
    seeds = [osc.frame_bundle(frame()), *osc.frame_messages(frame()), bundle(bundle(HEADER, HIPS), HEAD)]
    a = osc.OscFrameAssembler(Limits(max_joints=4, max_streams=4))
    reasons, n_frames = set(), 0
    for i in range(5000):
        try:
            n_frames += len(a.feed(_mutate(rng, seeds[i % len(seeds)]), source=i % 3))
        except ProtocolError as exc:
            assert exc.reason in osc.REASONS, exc.reason
            reasons.add(exc.reason)
        assert a.n_open <= 4
    assert {"osc_parse", "osc_args", "osc_address"} <= reasons
    assert n_frames > 0


# -- outbound -------------------------------------------------------------------------

RANK = Rank("stage 1", 41, 12.5, 3.25, (RankEntry(7, "walk_normal_001", "walk", 0.75, 0.5, 2.0, 4.0),
                                        RankEntry(2, "run_sad_001", None, 0.5, 0.0, 1.5)), 2.0)


def parsed(datagram: bytes) -> list[tuple[str, list]]:
    return [(m.address, m.params) for m in OscBundle(datagram)]


def test_rank_bundle_channels_and_matches():
    got = parsed(osc.rank_bundle(RANK, 10, n_slots=3))
    assert got == [
        ("/mw/stage_1/rank/0/score", [0.75]), ("/mw/stage_1/rank/0/clip", [7]),
        ("/mw/stage_1/rank/0/phase", [0.5]),     # end_s / clip_duration_s = 2.0 / 4.0
        ("/mw/stage_1/rank/1/score", [0.5]), ("/mw/stage_1/rank/1/clip", [2]),
        ("/mw/stage_1/rank/1/phase", [-1.0]),    # duration unknown
        ("/mw/stage_1/rank/2/score", [0.0]), ("/mw/stage_1/rank/2/clip", [-1]),
        ("/mw/stage_1/rank/2/phase", [-1.0]),    # padding slot
        ("/mw/match", ["stage 1", 0, "walk_normal_001", "walk", 0.75, 0.5, 2.0]),
        ("/mw/match", ["stage 1", 1, "run_sad_001", "", 0.5, 0.0, 1.5]),
    ]


def test_rank_bundle_slots_default_to_the_results_and_can_truncate():
    assert len(parsed(osc.rank_bundle(RANK))) == 2 * 3 + 2
    one = parsed(osc.rank_bundle(RANK, n_slots=1))
    assert [a for a, _ in one] == ["/mw/stage_1/rank/0/score", "/mw/stage_1/rank/0/clip",
                                   "/mw/stage_1/rank/0/phase", "/mw/match"]
    assert parsed(osc.rank_bundle(Rank("s", 0, 0.0, 0.0, (), 1.0))) == []


def test_phase_is_one_at_the_clip_end_and_spans_never_pass_it():
    # Protocol 1.1: end_s <= clip_duration_s, so phase is in [0, 1] without clipping (1.0 let 4.2 of 4.0 pass).
    at_end = Rank("s", 0, 0.0, 0.0, (RankEntry(0, "a", None, 0.5, 3.0, 4.0, 4.0),), 1.0)
    assert parsed(osc.rank_bundle(at_end))[2] == ("/mw/s/rank/0/phase", [1.0])
    with pytest.raises(DecodeError) as info:
        RankEntry(0, "a", None, 0.5, 3.0, 4.2, 4.0)
    assert info.value.reason == "bad_value"


def test_rank_bundle_argument_checks():
    with pytest.raises(ValueError, match="clip 7"):
        osc.rank_bundle(RANK, 7)
    with pytest.raises(ValueError):
        osc.rank_bundle(RANK, n_slots=-1)


def test_event_message():
    e = Event("stage-1", "end", 2**31 + 5, 7, "walk_normal_001", None, 0.5, 14.0, duration_s=1.5)
    m = OscMessage(osc.event_message(e))
    assert m.address == "/mw/event"
    assert m.params == ["stage-1", "end", 2**31 + 5, "walk_normal_001", "", 0.5, 14.0]  # id past int32: h


def test_frame_builders_need_joint_names():
    with pytest.raises(InvalidFrame):
        osc.frame_bundle(frame(joints=None, skeleton="rig-a"))


def test_frame_messages_carry_the_values():
    header, hips, head, commit = (OscMessage(d) for d in osc.frame_messages(frame()))
    assert (header.address, header.params) == ("/mw/frame", ["stage-1", 41, 12.5, "m", "y"])
    assert (head.address, head.params) == ("/mw/joint", ["head", 0.0, 1.75, 0.25])
    assert (commit.address, commit.params) == ("/mw/commit", ["stage-1"])


@pytest.mark.parametrize("stream, name", [("stage-1", "stage-1"), ("a b/c", "a_b_c"), ("bühne", "b_hne"),
                                          ("x*?[]{}#,", "x________")])
def test_osc_name_keeps_only_plain_characters(stream, name):
    assert osc.osc_name(stream) == name
    assert osc.rank_address(stream, 3, "score") == f"/mw/{name}/rank/3/score"
