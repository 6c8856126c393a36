"""BVH reader, writer and forward kinematics on small generated or hand-written files."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.protocol.bvh import Motion, Skeleton, format_bvh, parse_bvh, read_bvh, write_bvh
from motionwords.protocol.errors import BvhError
from motionwords.protocol.kinematics import forward_kinematics

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
POS = ("Xposition", "Yposition", "Zposition")


def _rot(order: str) -> tuple[str, ...]:
    return tuple(f"{axis}rotation" for axis in order)


def _chain(channels: list[tuple[str, ...]], offsets: list[tuple[float, float, float]]) -> Skeleton:
    """A chain root -> j1 -> j2 ... with an End Site under the last joint."""
    n = len(channels)
    return Skeleton(
        names=tuple(f"j{k}" for k in range(n)),
        parents=np.arange(-1, n - 1, dtype=np.int32),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=tuple(channels),
        end_sites=((n - 1, (0.0, 1.5, 0.0)),),
    )


def _random_motion(skeleton: Skeleton, n_frames: int, seed: int) -> Motion:
    rng = np.random.default_rng(seed)
    values = rng.uniform(-180.0, 180.0, size=(n_frames, skeleton.n_channels)).round(6)
    return Motion(skeleton=skeleton, frame_time_s=1 / 120, values=values)


def _reference_fk(motion: Motion) -> np.ndarray:
    """Independent FK: per-joint loop, scipy rotations (upper-case axes = intrinsic)."""
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    sk, values = motion.skeleton, motion.values
    n = values.shape[0]
    world_rot = [np.eye(3)] * sk.n_joints
    pos = np.zeros((n, sk.n_joints, 3))
    column = 0
    for j, chans in enumerate(sk.channels):
        t = np.tile(sk.offsets[j], (n, 1))
        axes, angles = "", []
        for name in chans:
            if name.endswith("position"):
                t[:, "XYZ".index(name[0])] = values[:, column]
            else:
                axes += name[0]
                angles.append(values[:, column])
            column += 1
        local = (rotation.from_euler(axes, np.stack(angles, axis=1), degrees=True).as_matrix()
                 if axes else np.broadcast_to(np.eye(3), (n, 3, 3)))
        parent = sk.parents[j]
        if parent < 0:
            world_rot[j], pos[:, j] = local, t
        else:
            world_rot[j] = world_rot[parent] @ local
            pos[:, j] = pos[:, parent] + np.einsum("nij,nj->ni", world_rot[parent], t)
    return pos


def _assert_same_motion(a: Motion, b: Motion) -> None:
    assert a.skeleton.names == b.skeleton.names
    assert np.array_equal(a.skeleton.parents, b.skeleton.parents)
    assert np.array_equal(a.skeleton.offsets, b.skeleton.offsets)
    assert a.skeleton.channels == b.skeleton.channels
    assert a.skeleton.end_sites == b.skeleton.end_sites
    assert a.frame_time_s == b.frame_time_s
    assert np.array_equal(a.values, b.values)


# A hand-written file: every line numbered here is referred to by the malformed cases.
GOOD = """HIERARCHY
ROOT Hips
{
  OFFSET 0.0 0.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0.0 10.0 0.0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0.0 5.0 0.0
    }
  }
  JOINT Tail
  {
    OFFSET 0.0 -2.0 -3.0
    End Site
    {
      OFFSET 0.0 0.0 -1.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
1 2 3 0 90 0 0 0 90
"""  # MOTION is line 24, Frames 25, Frame Time 26, frames on lines 27-29


def test_hand_written_file_parses_to_the_expected_skeleton_and_values() -> None:
    m = parse_bvh(GOOD, path="good.bvh")
    sk = m.skeleton
    assert sk.names == ("Hips", "Spine", "Tail")
    assert sk.parents.tolist() == [-1, 0, 0]
    assert sk.offsets.tolist() == [[0, 0, 0], [0, 10, 0], [0, -2, -3]]
    assert sk.channels == (POS + _rot("ZXY"), _rot("ZYX"), ())
    assert sk.end_sites == ((1, (0.0, 5.0, 0.0)), (2, (0.0, 0.0, -1.0)))
    assert m.frame_time_s == 0.0333333 and m.path == "good.bvh"
    assert m.values.dtype == np.float64 and m.values.shape == (3, 9)
    assert m.values[2].tolist() == [1, 2, 3, 0, 90, 0, 0, 0, 90]


def test_hand_worked_fk_of_the_hand_written_file() -> None:
    p = forward_kinematics(parse_bvh(GOOD))
    assert p.dtype == np.float32 and p.shape == (3, 3, 3)
    # Frame 0: no rotation. Hips = position channels (1, 2, 3); Spine = Hips + (0, 10, 0);
    # Tail = Hips + (0, -2, -3).
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 12, 3], [1, 0, 0]], atol=1e-5)
    # Frame 1: Hips Z = 90 turns +Y into -X: Spine = (1 - 10, 2, 3); Tail offset (0, -2, -3)
    # -> (2, 0, -3): Tail = (3, 2, 0).
    np.testing.assert_allclose(p[1], [[1, 2, 3], [-9, 2, 3], [3, 2, 0]], atol=1e-5)
    # Frame 2: Hips X = 90 turns +Y into +Z: Spine = (1, 2, 13); Tail offset -> (0, 3, -2):
    # Tail = (1, 5, 1). Spine's own X = 90 moves only its End Site, not output.
    np.testing.assert_allclose(p[2], [[1, 2, 3], [1, 2, 13], [1, 5, 1]], atol=1e-5)


@pytest.mark.parametrize(
    ("order", "expected"),
    [
        # Child offset (0, 1, 0), Z = 90 and X = 90 (the third angle 0).
        # Rz Rx (0,1,0): Rx(90) -> (0,0,1); Rz(90) keeps it: (0, 0, 1).
        ("ZXY", (0.0, 0.0, 1.0)),
        # Rx Rz (0,1,0): Rz(90) -> (-1,0,0); Rx(90) keeps it: (-1, 0, 0).
        ("XZY", (-1.0, 0.0, 0.0)),
    ],
)
def test_channel_order_is_intrinsic_first_channel_outermost(order: str, expected: tuple[float, ...]) -> None:
    sk = _chain([_rot(order), ()], [(0, 0, 0), (0, 1, 0)])
    angles = {"X": 90.0, "Y": 0.0, "Z": 90.0}
    m = Motion(sk, 1.0, np.array([[angles[a] for a in order]]))
    np.testing.assert_allclose(forward_kinematics(m)[0, 1], expected, atol=1e-6)


@pytest.mark.parametrize("order", ORDERS)
def test_every_rotation_order_matches_scipy_intrinsic(order: str) -> None:
    sk = _chain([POS + _rot(order), _rot(order), _rot(order), ()],
                [(0, 0, 0), (0, 3, 0), (2, 1, 0), (0, 0, 4)])
    m = _random_motion(sk, n_frames=7, seed=ORDERS.index(order))
    np.testing.assert_allclose(forward_kinematics(m), _reference_fk(m), atol=2e-4)


def test_mixed_orders_and_layouts_in_one_file_match_the_reference() -> None:
    # 0, 1, 2, 3 and 6 channels; positions in an odd order interleaved with rotations.
    channels = [("Zposition", "Xrotation", "Xposition", "Yrotation", "Yposition", "Zrotation"),
                _rot("ZYX"), ("Yrotation",), (), ("Xrotation", "Zrotation"), _rot("YZX"), ()]
    offsets = [(0, 0, 0), (1, 2, 0), (0, 2, 1), (0.5, 0, 0), (0, 0, 2), (1, 1, 1), (0, -1, 0)]
    sk = Skeleton(tuple("abcdefg"), np.array([-1, 0, 1, 2, 1, 4, 5], np.int32),
                  np.array(offsets, dtype=np.float64), tuple(channels))
    m = _random_motion(sk, n_frames=5, seed=11)
    np.testing.assert_allclose(forward_kinematics(m), _reference_fk(m), atol=2e-4)


@pytest.mark.parametrize(
    "layout",
    [
        ("root 6, child 0", [POS + _rot("ZXY"), ()]),
        ("root 3, child 3", [_rot("YXZ"), _rot("XYZ")]),
        ("root 6 odd order, child 6", [("Yrotation", "Zposition", "Xrotation", "Yposition", "Zrotation", "Xposition"),
                                       POS + _rot("ZYX")]),
    ],
    ids=lambda layout: layout[0],
)
def test_channel_layouts_round_trip_through_a_file(tmp_path, layout) -> None:
    sk = _chain(layout[1] + [()], [(0, 0, 0), (0, 2, 0), (1, 0, 0)])
    m = _random_motion(sk, n_frames=4, seed=3)
    path = tmp_path / "layout.bvh"
    write_bvh(path, m)
    back = read_bvh(path)
    _assert_same_motion(back, m)
    assert back.path == str(path)
    np.testing.assert_allclose(forward_kinematics(back), _reference_fk(m), atol=2e-4)


def test_joint_sweeping_a_known_angle_draws_a_circle() -> None:
    # Root at (5, 0, 0) turning about Z by 0, 45, ..., 315 degrees; child 2 units along X:
    # child = (5 + 2 cos t, 2 sin t, 0).
    sk = _chain([POS + ("Zrotation",), ()], [(0, 0, 0), (2, 0, 0)])
    theta = np.arange(8) * 45.0
    values = np.column_stack([np.full(8, 5.0), np.zeros(8), np.zeros(8), theta])
    child = forward_kinematics(Motion(sk, 0.1, values))[:, 1]
    t = np.deg2rad(theta)
    np.testing.assert_allclose(child, np.column_stack([5 + 2 * np.cos(t), 2 * np.sin(t), np.zeros(8)]), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(child - [5, 0, 0], axis=1), 2.0, rtol=1e-6)


def test_position_channels_replace_the_offset_per_axis() -> None:
    # Child OFFSET (100, 100, 100) but channels Xposition=1, Zposition=3: translation is
    # (1, 100, 3) (Y keeps the OFFSET), added to the root at (10, 20, 30).
    sk = _chain([POS, ("Xposition", "Zposition")], [(0, 0, 0), (100, 100, 100)])
    p = forward_kinematics(Motion(sk, 1.0, np.array([[10.0, 20, 30, 1, 3]])))
    np.testing.assert_allclose(p[0], [[10, 20, 30], [11, 120, 33]])


def test_round_trip_write_then_read_is_exact(tmp_path) -> None:
    sk = _chain([POS + _rot("ZXY"), _rot("ZYX"), _rot("XYZ")], [(0.5, 90.25, -1), (0, 10.125, 0), (3, 0, 0)])
    m = _random_motion(sk, n_frames=6, seed=5)  # values rounded to 6 decimals, frame time 1/120
    path = tmp_path / "trip.bvh"
    write_bvh(path, m)
    _assert_same_motion(read_bvh(path), m)
    _assert_same_motion(parse_bvh(format_bvh(m)), m)


def test_zero_frames_is_a_valid_file() -> None:
    m = parse_bvh(GOOD.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.01\n")
    assert m.values.shape == (0, 9)
    assert forward_kinematics(m).shape == (0, 3, 3)


@pytest.mark.parametrize(
    "variant",
    [
        lambda t: t.replace("\n", "\r\n"),
        lambda t: t.replace("\n", "\r"),
        lambda t: t.replace("  ", "\t"),
        lambda t: t.replace("\n", "  \t\n"),  # trailing whitespace on every line
        lambda t: t.replace("\n", "\n\n"),  # blank lines everywhere, MOTION block included
        lambda t: "\ufeff" + t,
        lambda t: t.replace("Frame Time: 0.0333333", "Frame Time:\t.0333333"),
        lambda t: t.replace("ROOT Hips\n{", "ROOT Hips {").replace("End Site\n    {", "End Site {"),
        lambda t: t.replace("Zrotation Yrotation Xrotation", "ZROTATION yrotation xRotation"),
        lambda t: t.replace("Frames: 3", "Frames:\t 3").replace("MOTION", "MOTION  "),
    ],
    ids=["crlf", "cr", "tabs", "trailing-space", "blank-lines", "bom", "frame-time-dot", "braces-inline",
         "channel-case", "header-spacing"],
)
def test_text_variants_parse_like_the_plain_file(variant) -> None:
    _assert_same_motion(parse_bvh(variant(GOOD)), parse_bvh(GOOD))


@pytest.mark.parametrize(("spelling", "seconds"),
                         [(".0083333", 0.0083333), ("3.3e-2", 0.033), ("1E-1", 0.1), ("0.05", 0.05)])
def test_frame_time_spellings(spelling: str, seconds: float) -> None:
    assert parse_bvh(GOOD.replace("0.0333333", spelling)).frame_time_s == seconds


def test_joint_names_may_hold_spaces() -> None:
    assert parse_bvh(GOOD.replace("JOINT Tail", "JOINT Left Tail")).skeleton.names[2] == "Left Tail"


def test_keywords_may_be_joint_names() -> None:
    text = GOOD.replace("ROOT Hips", "ROOT Root").replace("JOINT Spine", "JOINT End").replace("Tail", "MOTION")
    m = parse_bvh(text)
    assert m.skeleton.names == ("Root", "End", "MOTION") and m.n_frames == 3


def test_file_larger_than_the_first_read_block(tmp_path) -> None:
    # 1500 End-Site-less leaves push the hierarchy past read_bvh's 64 KiB first read.
    n = 1500
    sk = Skeleton(tuple(f"leaf_{k:04d}" if k else "root" for k in range(n + 1)),
                  np.array([-1] + [0] * n, np.int32), np.ones((n + 1, 3)), (_rot("ZXY"),) + ((),) * n)
    m = _random_motion(sk, n_frames=2, seed=1)
    path = tmp_path / "wide.bvh"
    write_bvh(path, m)
    assert path.stat().st_size > 1 << 16
    _assert_same_motion(read_bvh(path), m)


def _lines(text: str, replace: dict[int, str | None]) -> str:
    """``text`` with 1-based line numbers replaced (``None`` deletes the line)."""
    lines = text.split("\n")
    for number in sorted(replace, reverse=True):
        if replace[number] is None:
            del lines[number - 1]
        else:
            lines[number - 1] = replace[number]
    return "\n".join(lines)


MALFORMED = {
    "truncated-block": (_lines(GOOD, {29: None}), 29),  # 2 of 3 frames: the 3rd was due on line 29
    "truncated-mid-line": (GOOD[: GOOD.rindex("0 90")], 29),
    "too-few-values": (_lines(GOOD, {28: "1 2 3 90 0 0 0 0"}), 28),
    "too-many-values": (_lines(GOOD, {27: "1 2 3 0 0 0 0 0 0 7"}), 27),
    "non-numeric": (_lines(GOOD, {28: "1 2 3 90 0 zero 0 0 0"}), 28),
    "comma-decimal": (_lines(GOOD, {29: "1 2 3 0 90 0 0 0 90,5"}), 29),
    "nan": (_lines(GOOD, {28: "1 2 3 nan 0 0 0 0 0"}), 28),
    "inf": (_lines(GOOD, {29: "1 2 3 0 90 0 0 -inf 90"}), 29),
    "overflow": (_lines(GOOD, {27: "1 2 3 0 1e999 0 0 0 0"}), 27),
    "more-frames-than-declared": (GOOD + "1 2 3 0 0 0 0 0 0\n", 30),
    "frames-not-integer": (_lines(GOOD, {25: "Frames: 3.0"}), 25),
    "frames-negative": (_lines(GOOD, {25: "Frames: -3"}), 25),
    "frames-missing": (_lines(GOOD, {25: None}), 25),
    "frame-time-zero": (_lines(GOOD, {26: "Frame Time: 0"}), 26),
    "frame-time-negative": (_lines(GOOD, {26: "Frame Time: -0.1"}), 26),
    "frame-time-nan": (_lines(GOOD, {26: "Frame Time: nan"}), 26),
    "frame-time-text": (_lines(GOOD, {26: "Frame Time: fast"}), 26),
    "missing-closing-brace": (_lines(GOOD, {23: None}), 23),  # the root never closes: MOTION, now line 23
    "missing-opening-brace": (_lines(GOOD, {7: None}), 7),  # 'JOINT Spine' runs into OFFSET, now line 7
    "extra-closing-brace": (_lines(GOOD, {23: "}\n}"}), 24),
    "unknown-channel": (_lines(GOOD, {9: "    CHANNELS 3 Zrotation Yrot Xrotation"}), 9),
    "repeated-channel": (_lines(GOOD, {9: "    CHANNELS 3 Zrotation Zrotation Xrotation"}), 9),
    "channel-count-too-big": (_lines(GOOD, {9: "    CHANNELS 4 Zrotation Yrotation Xrotation"}), 10),
    "channel-count-text": (_lines(GOOD, {9: "    CHANNELS three Zrotation Yrotation Xrotation"}), 9),
    "offset-two-numbers": (_lines(GOOD, {8: "    OFFSET 0.0 10.0"}), 8),
    "offset-nan": (_lines(GOOD, {17: "    OFFSET 0.0 nan -3.0"}), 17),
    "no-offset": (_lines(GOOD, {8: None}), 13),  # Spine closes (now line 13) without OFFSET
    "no-hierarchy-keyword": (_lines(GOOD, {1: "HEIRARCHY"}), 1),
    "no-motion": (GOOD[: GOOD.index("MOTION")], 24),
    "text-after-motion": (_lines(GOOD, {24: "MOTION 3"}), 24),
    "second-root": (_lines(GOOD, {23: "}\nROOT Other\n{\nOFFSET 0 0 0\n}"}), 24),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_text_raises_bvh_error_naming_path_and_line(case: str) -> None:
    text, line = MALFORMED[case]
    with pytest.raises(BvhError) as info:
        parse_bvh(text, path="bad.bvh")
    assert (info.value.path, info.value.line) == ("bad.bvh", line), str(info.value)
    assert str(info.value).startswith(f"bad.bvh:{line}: ")


def test_malformed_file_far_past_the_first_read_block_names_its_line(tmp_path) -> None:
    frames = "\n".join(["1 2 3 0 0 0 0 0 0"] * 9000)  # ~160 KB of frames after a 400-byte header
    text = GOOD.replace("Frames: 3", "Frames: 9000").split("1 2 3")[0] + frames + "\n"
    lines = text.split("\n")
    lines[26 + 8000] = "1 2 3 0 0 0 0 0 x"  # frame 8001 sits on line 27 + 8000
    path = tmp_path / "late.bvh"
    path.write_text("\n".join(lines))
    with pytest.raises(BvhError) as info:
        read_bvh(path)
    assert (info.value.path, info.value.line) == (str(path), 8027)
    assert "'x'" in str(info.value)


def test_unreadable_file_raises_bvh_error(tmp_path) -> None:
    with pytest.raises(BvhError) as info:
        read_bvh(tmp_path / "absent.bvh")
    assert info.value.path == str(tmp_path / "absent.bvh") and info.value.line is None


def test_parsed_skeleton_arrays_are_read_only() -> None:
    sk = parse_bvh(GOOD).skeleton
    with pytest.raises(ValueError):
        sk.offsets[0, 0] = 1.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda sk, v: (sk, v[:, :-1]), "values must be"),
        (lambda sk, v: (sk, np.where(v == 90.0, np.nan, v)), "not finite"),
        (lambda sk, v: (Skeleton(sk.names, np.array([-1, 2, 0], np.int32), sk.offsets, sk.channels), v),
         "inconsistent skeleton"),
        (lambda sk, v: (Skeleton(sk.names, sk.parents, sk.offsets, (("Xposition", "Wobble"),) + sk.channels[1:]),
                        v[:, 4:]), "unknown channel"),
        (lambda sk, v: (Skeleton(sk.names, sk.parents, sk.offsets[:2], sk.channels), v), "offsets must be"),
    ],
    ids=["values-shape", "nan-values", "parents", "channel-name", "offsets-shape"],
)
def test_forward_kinematics_validates_its_input(change, message: str) -> None:
    m = parse_bvh(GOOD)
    sk, values = change(m.skeleton, m.values)
    with pytest.raises(BvhError, match=message):
        forward_kinematics(Motion(sk, m.frame_time_s, values, path="x.bvh"))
