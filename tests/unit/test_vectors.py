"""The shared vectors in tests/vectors/*.json, read as any other client would read them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage

from motionwords.protocol import errors, osc, wire
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import PROTOCOL_VERSION

VECTORS = Path(__file__).resolve().parent.parent / "vectors"
WIRE = json.loads((VECTORS / "wire_vectors.json").read_text(encoding="utf-8"))
OSC = json.loads((VECTORS / "osc_vectors.json").read_text(encoding="utf-8"))


DECODERS = {"any": wire.decode, "frame": wire.decode_frame, "control": wire.decode_control}


def limits_of(case: dict) -> Limits:
    return Limits(**{**WIRE["default_limits"], **case.get("limits", {})})


def test_files_describe_this_protocol_and_these_defaults():
    for doc in (WIRE, OSC):
        assert doc["protocol_version"] == PROTOCOL_VERSION
        assert Limits(**doc["default_limits"]) == DEFAULT_LIMITS


@pytest.mark.parametrize("case", WIRE["cases"], ids=lambda c: c["name"])
def test_wire_vector(case):
    parts = [bytes.fromhex(h) for h in case["hex"]]
    if "error" in case:
        decoder = DECODERS[case.get("decoder", "any")]
        with pytest.raises(errors.ProtocolError) as info:
            decoder(parts, limits_of(case))
        assert type(info.value).__name__ == case["error"], str(info.value)
        assert info.value.reason == case["reason"], str(info.value)
        return
    msg = wire.decode(parts, limits_of(case))
    assert wire.to_json(msg) == case["decoded"]
    if case["canonical"]:
        assert wire.encode(msg) == parts


def test_wire_vectors_cover_every_reason_and_kind():
    assert {c["reason"] for c in WIRE["cases"] if "error" in c} == set(wire.REASONS)
    kinds = {c["decoded"]["type"] for c in WIRE["cases"] if "decoded" in c and c["canonical"]}
    assert kinds == {"frame", "rank", "event", "status", "skeleton", "request", "reply"}


@pytest.mark.parametrize("case", OSC["inbound"], ids=lambda c: c["name"])
def test_osc_inbound_vector(case):
    assembler = osc.OscFrameAssembler(limits_of(case))
    datagrams = [bytes.fromhex(h) for h in case["datagrams"]]
    sources = case.get("sources", [None] * len(datagrams))
    frames = []
    for i, (datagram, source) in enumerate(zip(datagrams, sources)):
        if "error" in case and i == len(datagrams) - 1:
            with pytest.raises(errors.ProtocolError) as info:
                assembler.feed(datagram, source)
            assert type(info.value).__name__ == case["error"], str(info.value)
            assert info.value.reason == case["reason"], str(info.value)
            return
        frames += assembler.feed(datagram, source)
    assert [wire.to_json(f) for f in frames] == case["frames"]


def test_osc_inbound_vectors_cover_every_reason():
    assert {c["reason"] for c in OSC["inbound"] if "error" in c} == set(osc.REASONS)


def _parse_back(datagram: bytes) -> list:
    if datagram.startswith(b"#bundle"):
        return [[m.address, m.params] for m in OscBundle(datagram)]
    m = OscMessage(datagram)
    return [[m.address, m.params]]


@pytest.mark.parametrize("case", OSC["outbound"], ids=lambda c: c["name"])
def test_osc_outbound_vector(case):
    msg = wire.decode([bytes.fromhex(h) for h in case["wire"]])
    assert wire.to_json(msg) == case["message"]
    result = getattr(osc, case["builder"])(msg, **case["kwargs"])
    datagrams = result if isinstance(result, list) else [result]
    assert [d.hex() for d in datagrams] == case["datagrams"]
    assert [_parse_back(d) for d in datagrams] == case["contents"]
