"""Write vmc_vectors.json: VMC datagrams and the frames (or refusal) a receiver must make of them.

Run from the project root: ``.venv/bin/python tests/vectors/make_vmc_vectors.py``. The
datagrams are built with python-osc's builders, not with ``protocol/vmc.py``; the expected
frames are written by hand (worked in the comments), and the script checks that the
reference receiver agrees before writing. Positions are metres, right-handed Y-up: Unity's
``(x, y, z)`` becomes ``(-x, y, z)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from pathlib import Path

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from motionwords.protocol import vmc
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits

HERE = Path(__file__).resolve().parent
S45 = math.sqrt(0.5)
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def message(address: str, *args, tags: str | None = None) -> bytes:
    builder = OscMessageBuilder(address=address)
    for i, a in enumerate(args):
        builder.add_arg(a, tags[i] if tags else ("s" if isinstance(a, str) else "i" if isinstance(a, int) else "f"))
    return builder.build().dgram


def bundle(*messages: bytes) -> bytes:
    """An OSC bundle, time tag 1 ("immediately"), of ready-made messages."""
    return b"#bundle\x00" + struct.pack(">Q", 1) + b"".join(struct.pack(">i", len(m)) + m for m in messages)


def root(p=(0.0, 0.0, 0.0), q=IDENTITY, *extra) -> bytes:
    return message(vmc.ADDR_ROOT, "root", *map(float, p), *map(float, q), *map(float, extra))


def bone(name: str, p, q=IDENTITY) -> bytes:
    return message(vmc.ADDR_BONE, name, *map(float, p), *map(float, q))


def time_(t: float) -> bytes:
    return message(vmc.ADDR_TIME, float(t))


def frame(stream, seq, t, joints, pos) -> dict:
    return {"stream": stream, "seq": seq, "t": t, "joints": list(joints), "pos": [list(map(float, r)) for r in pos]}


SRC = "127.0.0.1:40001"
STREAM = f"vmc-{SRC}"

CASES = [
    dict(name="bundle_rest_pose", comment="one bundle = one frame; identity rotations: world = sum of local "
         "offsets, x mirrored (Unity's left leg at x=-0.1 is +0.1 here); joints in HumanBodyBones hierarchy "
         "order; t from /VMC/Ext/T",
         datagrams=[bundle(root(), bone("Hips", (0, 1, 0)), bone("Spine", (0, 0.1, 0)),
                           bone("LeftUpperLeg", (-0.1, -0.05, 0)), time_(0.5))],
         frames=[frame(STREAM, 0, 0.5, ["Hips", "LeftUpperLeg", "Spine"],
                       [(0, 1, 0), (0.1, 0.95, 0), (0, 1.1, 0)])]),
    dict(name="bundle_root_turned", comment="root at Unity (1, 0, 2) turned +90 deg about Y (q = (0, s45, 0, "
         "s45)): Unity's left (-1, 0, 0) turns to (0, 0, 1); right-handed: root (-1, 0, 2), Hips (-1, 1, 2), "
         "left leg 0.1 further along +z",
         datagrams=[bundle(root((1, 0, 2), (0, S45, 0, S45)), bone("Hips", (0, 1, 0)),
                           bone("LeftUpperLeg", (-0.1, 0, 0)), time_(1.0))],
         frames=[frame(STREAM, 0, 1.0, ["Hips", "LeftUpperLeg"], [(-1, 1, 2), (-1, 1, 2.1)])]),
    dict(name="bundle_bone_rotation_moves_children", comment="Hips turned +90 deg about Unity Z (q = (0, 0, "
         "s45, s45)), which turns Unity's +Y to -X; Spine's 0.1 m up becomes Unity (-0.1, 1, 0), i.e. x = "
         "+0.1 here; the root transform was never sent (identity)",
         datagrams=[bundle(bone("Hips", (0, 1, 0), (0, 0, S45, S45)), bone("Spine", (0, 0.1, 0)), time_(2.0))],
         frames=[frame(STREAM, 0, 2.0, ["Hips", "Spine"], [(0, 1, 0), (0.1, 1, 0)])]),
    dict(name="bundle_absent_bones_are_skipped", comment="Neck sent without Spine, Chest, UpperChest: it hangs "
         "from Hips; blend shapes, device transforms and an unknown bone name are ignored (counted)",
         datagrams=[bundle(message("/VMC/Ext/Blend/Val", "Joy", 1.0), bone("Hips", (0, 1, 0)),
                           bone("Tail", (0, 0, -0.3)), bone("Neck", (0, 0.5, 0)),
                           message("/VMC/Ext/Hmd/Pos", "hmd", 0.0, 1.6, 0.0, 0.0, 0.0, 0.0, 1.0),
                           message("/VMC/Ext/OK", 1), time_(3.0))],
         frames=[frame(STREAM, 0, 3.0, ["Hips", "Neck"], [(0, 1, 0), (0, 1.5, 0)])]),
    dict(name="bundles_keep_bones_between_frames", comment="the second bundle only moves Hips: Spine keeps "
         "its last local transform; seq counts the sender's frames",
         datagrams=[bundle(bone("Hips", (0, 1, 0)), bone("Spine", (0, 0.1, 0)), time_(0.0)),
                    bundle(bone("Hips", (0.5, 1, 0)), time_(0.1))],
         frames=[frame(STREAM, 0, 0.0, ["Hips", "Spine"], [(0, 1, 0), (0, 1.1, 0)]),
                 frame(STREAM, 1, 0.1, ["Hips", "Spine"], [(-0.5, 1, 0), (-0.5, 1.1, 0)])]),
    dict(name="bundle_root_with_scale_and_offset", comment="VMC 2.1's 14-argument root (scale, offset) is "
         "accepted; scale and offset are not applied",
         datagrams=[bundle(root((0, 0, 1), IDENTITY, 1, 1, 1, 0, 0, 0), bone("Hips", (0, 1, 0)), time_(0.25))],
         frames=[frame(STREAM, 0, 0.25, ["Hips"], [(0, 1, 1)])]),
    dict(name="plain_time_closes_the_frame", comment="a sender that does not bundle: /VMC/Ext/T after "
         "transforms emits the frame, stamped with that time",
         datagrams=[bone("Hips", (0, 1, 0)), bone("Spine", (0, 0.1, 0)), time_(1.25)],
         frames=[frame(STREAM, 0, 1.25, ["Hips", "Spine"], [(0, 1, 0), (0, 1.1, 0)])]),
    dict(name="plain_repeated_hips_closes_the_frame", comment="no /VMC/Ext/T: a second Hips emits the frame so "
         "far (before applying the new Hips); t is the receipt time of that datagram minus the sender's first",
         datagrams=[bone("Hips", (0, 1, 0)), bone("Spine", (0, 0.1, 0)), bone("Hips", (0, 2, 0))],
         received_s=[10.0, 10.01, 10.04],
         frames=[frame(STREAM, 0, 0.04, ["Hips", "Spine"], [(0, 1, 0), (0, 1.1, 0)])]),
    dict(name="two_senders_two_streams", comment="state is kept per sender address; each names its stream",
         datagrams=[bundle(bone("Hips", (0, 1, 0)), time_(0.0)), bundle(bone("Hips", (1, 1, 0)), time_(0.0))],
         sources=[SRC, "127.0.0.1:40002"],
         frames=[frame(STREAM, 0, 0.0, ["Hips"], [(0, 1, 0)]),
                 frame("vmc-127.0.0.1:40002", 0, 0.0, ["Hips"], [(-1, 1, 0)])]),
    dict(name="fixed_stream_id", comment="config vmc.stream_id names the stream", stream_id="performer",
         datagrams=[bundle(bone("Hips", (0, 1, 0)), time_(0.0))],
         frames=[frame("performer", 0, 0.0, ["Hips"], [(0, 1, 0)])]),
    dict(name="blend_shapes_only", comment="a bundle with no transform and no time makes no frame",
         datagrams=[bundle(message("/VMC/Ext/Blend/Val", "A", 0.5), message("/VMC/Ext/Blend/Apply"))],
         frames=[]),
    # -- refused
    dict(name="bone_wrong_arguments", comment="Bone/Pos with 4 arguments",
         datagrams=[bundle(message(vmc.ADDR_BONE, "Hips", 0.0, 1.0, 0.0))], error="DecodeError", reason="vmc_args"),
    dict(name="bone_name_not_a_string", comment="Bone/Pos whose first argument is an int",
         datagrams=[message(vmc.ADDR_BONE, 3, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)],
         error="DecodeError", reason="vmc_args"),
    dict(name="time_not_a_number", comment="/VMC/Ext/T with a string", datagrams=[message(vmc.ADDR_TIME, "now")],
         error="DecodeError", reason="vmc_args"),
    dict(name="bone_nan", comment="NaN in a position refuses the whole bundle",
         datagrams=[bundle(bone("Hips", (0, 1, 0)), bone("Spine", (0, math.nan, 0)))],
         error="InvalidFrame", reason="non_finite"),
    dict(name="zero_quaternion", comment="a rotation quaternion of length 0",
         datagrams=[bundle(bone("Hips", (0, 1, 0), (0, 0, 0, 0)))], error="InvalidFrame", reason="non_finite"),
    dict(name="no_hips", comment="a frame is due but Hips, the root of the hierarchy, was never sent",
         datagrams=[bundle(bone("Spine", (0, 0.1, 0)), time_(0.0))], error="InvalidFrame", reason="vmc_incomplete"),
    dict(name="blob_argument", comment="a type tag outside ifhds in a VMC message",
         datagrams=[message(vmc.ADDR_BONE, "Hips", b"\x00\x01", tags="sb")], error="DecodeError", reason="osc_args"),
    dict(name="bad_bundle_element_size", comment="bundle element size past the end",
         datagrams=[b"#bundle\x00" + bytes(7) + b"\x01" + struct.pack(">i", 64) + bone("Hips", (0, 1, 0))],
         error="DecodeError", reason="osc_parse"),
    dict(name="not_osc", comment="neither a message nor a bundle", datagrams=[b"VMC\x00"],
         error="DecodeError", reason="osc_parse"),
    dict(name="too_large", comment="over max_message_bytes (here 64), checked before parsing",
         limits={"max_message_bytes": 64}, datagrams=[bundle(bone("Hips", (0, 1, 0)), time_(0.0))],
         error="LimitExceeded", reason="too_large"),
    dict(name="too_many_senders", comment="max_senders = 1: a second sender drops the first's state and its "
         "own first datagram", max_senders=1, sources=[SRC, "127.0.0.1:40002"],
         datagrams=[bundle(bone("Hips", (0, 1, 0)), time_(0.0)), bundle(bone("Hips", (0, 1, 0)), time_(0.0))],
         frames=[frame(STREAM, 0, 0.0, ["Hips"], [(0, 1, 0)])], error="LimitExceeded", reason="too_many_streams"),
]


def _source(text: str) -> tuple[str, int]:
    host, port = text.rsplit(":", 1)
    return host, int(port)


def run_case(case: dict) -> tuple[list[dict], ProtocolError | None]:
    """Feed a case to the reference receiver: the frames it made and the error of the last datagram."""
    limits = Limits(**{**dataclasses.asdict(DEFAULT_LIMITS), **case.get("limits", {})})
    receiver = vmc.VmcReceiver(limits, case.get("stream_id", ""), case.get("max_senders", 16))
    sources = case.get("sources", [SRC] * len(case["datagrams"]))
    received = case.get("received_s", [0.0] * len(case["datagrams"]))
    frames, error = [], None
    for i, d in enumerate(case["datagrams"]):
        try:
            out = receiver.feed(bytes.fromhex(d) if isinstance(d, str) else d, _source(sources[i]), received[i])
        except ProtocolError as exc:
            if i != len(case["datagrams"]) - 1:
                raise
            error = exc
            break
        frames += [frame(f.stream, f.seq, f.t, f.joints, f.positions.tolist()) for f in out]
    return frames, error


def _check(case: dict) -> None:
    frames, error = run_case(case)
    assert len(frames) == len(case.get("frames", [])), (case["name"], frames)
    for got, want in zip(frames, case.get("frames", [])):
        assert (got["stream"], got["seq"], got["joints"]) == (want["stream"], want["seq"], want["joints"]), case["name"]
        assert abs(got["t"] - want["t"]) < 1e-6, case["name"]
        assert np.allclose(got["pos"], want["pos"], atol=1e-6), (case["name"], got["pos"])
    if "error" in case:
        assert error is not None and type(error).__name__ == case["error"] and error.reason == case["reason"], \
            (case["name"], error)
    else:
        assert error is None, (case["name"], error)


def main() -> None:
    reasons = {c["reason"] for c in CASES if "reason" in c}
    missing = set(vmc.REASONS) - reasons
    assert not missing, f"no vector for {sorted(missing)}"
    out = []
    for case in CASES:
        _check(case)
        out.append({k: ([d.hex() for d in v] if k == "datagrams" else v) for k, v in case.items()})
    doc = {
        "format": "motionwords-vmc-vectors", "protocol_version": "1.0",
        "about": "Feed each case's datagrams (hex) in order to a fresh VMC receiver (stream_id, max_senders "
                 "and limits as given, else '', 16 and default_limits), datagram i from sources[i] (default "
                 f"{SRC}) received at received_s[i] (default 0). Expect frames (positions within 1e-6 m, "
                 "float32 rounding aside) and, when error is given, that error and reason on the last datagram.",
        "default_limits": dataclasses.asdict(DEFAULT_LIMITS),
        "cases": out,
    }
    (HERE / "vmc_vectors.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {len(out)} VMC cases")


if __name__ == "__main__":
    main()
