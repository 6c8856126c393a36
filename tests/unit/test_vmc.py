"""protocol/vmc.py: the shared VMC vectors, the handedness flip, bounded state, and garbage."""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_message_builder import OscMessageBuilder

from motionwords.protocol import errors, vmc
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.rigs import map_joints

VECTORS = json.loads((Path(__file__).resolve().parents[1] / "vectors" / "vmc_vectors.json").read_text())
CASES = VECTORS["cases"]


def _source(text: str) -> tuple[str, int]:
    host, port = text.rsplit(":", 1)
    return host, int(port)


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_vector(case):
    limits = Limits(**{**VECTORS["default_limits"], **case.get("limits", {})})
    receiver = vmc.VmcReceiver(limits, case.get("stream_id", ""), case.get("max_senders", 16))
    n = len(case["datagrams"])
    sources = case.get("sources", ["127.0.0.1:40001"] * n)
    received = case.get("received_s", [0.0] * n)
    frames = []
    for i, hexed in enumerate(case["datagrams"]):
        args = (bytes.fromhex(hexed), _source(sources[i]), received[i])
        if i == n - 1 and "error" in case:
            with pytest.raises(getattr(errors, case["error"])) as info:
                receiver.feed(*args)
            assert info.value.reason == case["reason"]
        else:
            frames += receiver.feed(*args)
    want = case.get("frames", [])
    assert [(f.stream, f.seq, f.joints) for f in frames] == [(w["stream"], w["seq"], tuple(w["joints"])) for w in want]
    for f, w in zip(frames, want):
        assert f.t == pytest.approx(w["t"], abs=1e-6)
        np.testing.assert_allclose(f.positions, w["pos"], atol=1e-6)
        assert f.units == "m" and f.up == "y"


def test_every_reason_has_a_vector():
    assert set(vmc.REASONS) == {c["reason"] for c in CASES if "reason" in c}


def test_the_flip_is_a_mirror_of_the_rotation():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    _, q_rh = vmc.unity_to_right_handed(np.zeros((50, 3)), q)
    M = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(vmc.quaternion_matrices(q_rh), M @ vmc.quaternion_matrices(q) @ M, atol=1e-12)
    R = vmc.quaternion_matrices(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (50, 1, 1)), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_hierarchy_lists_parents_first_and_maps_to_the_canonical_joints():
    seen = set()
    for bone, parent in vmc.BONE_PARENTS.items():
        assert parent is None or parent in seen, bone
        seen.add(bone)
    assert len(vmc.BONES) == 55  # Unity HumanBodyBones without LastBone
    assert map_joints(vmc.BONES).scheme == "unity_humanoid"


def _bone(name, p=(0.0, 1.0, 0.0)) -> bytes:
    builder = OscMessageBuilder(address=vmc.ADDR_BONE)
    builder.add_arg(name)
    for v in (*p, 0.0, 0.0, 0.0, 1.0):
        builder.add_arg(float(v), "f")
    return builder.build().dgram


def _bundle(*messages: bytes) -> bytes:
    return b"#bundle\x00" + struct.pack(">Q", 1) + b"".join(struct.pack(">i", len(m)) + m for m in messages)


def test_senders_are_bounded_least_recent_first():
    receiver = vmc.VmcReceiver(max_senders=2)
    hips = _bundle(_bone("Hips"))
    receiver.feed(hips, "a")
    receiver.feed(hips, "b")
    receiver.feed(hips, "a")  # "b" is now the least recently active
    with pytest.raises(errors.LimitExceeded) as info:
        receiver.feed(hips, "c")
    assert info.value.reason == "too_many_streams" and "'b'" in str(info.value)
    assert receiver.n_senders == 2
    assert [f.stream for f in receiver.feed(hips, "c")] == ["vmc-c"]
    assert [f.seq for f in receiver.feed(hips, "a")] == [2]  # "a" kept its state


def test_unknown_bones_and_other_messages_are_counted_not_kept():
    receiver = vmc.VmcReceiver()
    names = [f"Extra{i}" for i in range(200)]
    (frame,) = receiver.feed(_bundle(_bone("Hips"), *(_bone(n) for n in names)), "a")
    assert frame.joints == ("Hips",)
    assert receiver.counts["unknown_bones"] == 200
    assert receiver.feed(b"/VMC/Ext/Blend/Apply\x00\x00\x00\x00,\x00\x00\x00", "a") == []
    assert receiver.counts["ignored_messages"] == 1


def test_bone_names_match_ignoring_case():
    (frame,) = vmc.VmcReceiver().feed(_bundle(_bone("hips"), _bone("LEFTUPPERLEG", (-0.1, 0.0, 0.0))), "a")
    assert frame.joints == ("Hips", "LeftUpperLeg")


def test_without_time_messages_the_receipt_clock_is_used():
    receiver = vmc.VmcReceiver()
    t = [receiver.feed(_bundle(_bone("Hips")), "a", received_s=100.0 + k * 0.5)[0].t for k in range(3)]
    assert t == [0.0, 0.5, 1.0]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256), st.binary(max_size=64))
def test_garbage_raises_only_protocol_errors(prefix, tail):
    receiver = vmc.VmcReceiver(Limits(**{**dataclasses.asdict(DEFAULT_LIMITS), "max_message_bytes": 300}))
    for datagram in (prefix, b"#bundle\x00" + prefix, _bundle(_bone("Hips")) + tail, _bone("Hips")[:-4] + tail):
        try:
            receiver.feed(datagram, "x")
        except errors.ProtocolError as exc:
            assert exc.reason in vmc.REASONS


def test_every_reason_is_a_registered_drop_reason():
    assert set(vmc.REASONS) <= set(errors.DROP_REASONS)
