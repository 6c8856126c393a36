"""Tests of the embedded demo library (clients/synth.py): rig, clips, library files."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from motionwords.clients import synth, synth_rig
from motionwords.clients.synth import ACTIONS, ClipSpec, generate, library_specs, query_specs, write_library
from motionwords.protocol.bvh import Motion, read_bvh
from motionwords.protocol.errors import ConfigError, MotionwordsError
from motionwords.protocol.kinematics import forward_kinematics

J = {name: j for j, name in enumerate(synth.JOINT_NAMES)}
IN_PLACE = ("jump", "wave", "squat", "kick", "punch", "bow")


def positions(spec: ClipSpec) -> np.ndarray:
    """FK of a generated clip: float32 (n_frames, 21, 3), cm, Y-up."""
    return forward_kinematics(generate(spec))


@pytest.fixture(scope="module")
def library() -> list[tuple[ClipSpec, np.ndarray]]:
    """Two people per action, with their FK positions."""
    return [(spec, positions(spec)) for spec in library_specs(n_variations=2, seed=0)]


# --------------------------------------------------------------------------- rig


def test_skeleton_is_a_unity_humanoid_in_t_pose():
    sk = synth.skeleton()
    assert sk.n_joints == 21 and sk.n_channels == 6 + 20 * 3
    for name in ("Hips", "Spine", "Chest", "Neck", "Head", "LeftShoulder", "LeftUpperArm",
                 "LeftLowerArm", "LeftHand", "RightHand", "LeftUpperLeg", "LeftLowerLeg",
                 "LeftFoot", "LeftToes", "RightToes"):
        assert name in sk.names
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in sk.channels[1:])
    assert all(sk.parents[j] < j for j in range(1, sk.n_joints))
    assert sorted(sk.names[p] for p, _ in sk.end_sites) == ["Head", "LeftHand", "LeftToes", "RightHand", "RightToes"]
    # T-pose at root height 94: hand = 2 + 15 + 29 + 25 = 71 cm out along +X;
    # head = 94 + 10 + 15 + 22 + 10 = 151; ankle = 94 - 5 - 42 - 42 = 5; toes 5 - 5 = 0, 12 forward.
    rest = np.zeros((1, sk.n_channels))
    rest[0, 1] = 94.0
    p = forward_kinematics(Motion(sk, 1 / 30, rest))[0]
    np.testing.assert_allclose(p[J["LeftHand"]], [71, 94 + 25 + 19, 0], atol=1e-4)
    np.testing.assert_allclose(p[J["RightHand"]], [-71, 138, 0], atol=1e-4)
    np.testing.assert_allclose(p[J["Head"]], [0, 151, 0], atol=1e-4)
    np.testing.assert_allclose(p[J["LeftFoot"]], [9, 5, 0], atol=1e-4)
    np.testing.assert_allclose(p[J["RightToes"]], [-9, 0, 12], atol=1e-4)


def test_skeleton_size_scales_every_offset():
    np.testing.assert_allclose(synth.skeleton(1.1).offsets, 1.1 * synth.skeleton().offsets)
    assert synth.skeleton(0.5).end_sites[0][1] == (0.0, 9.0, 0.0)  # head top 18 cm * 0.5


# --------------------------------------------------------------------------- clips


@pytest.mark.parametrize("action", ACTIONS)
def test_generate_is_deterministic_and_seeded(action):
    a, b = generate(ClipSpec(action, seed=5)), generate(ClipSpec(action, seed=5))
    assert np.array_equal(a.values, b.values)
    other = generate(ClipSpec(action, seed=6))
    assert np.abs(other.values - a.values).max() > 1.0
    assert a.values.shape == (120, 66) and a.values.dtype == np.float64
    assert a.frame_time_s == 1 / 30


@pytest.mark.parametrize("action", ACTIONS)
def test_120_hz_every_4th_frame_is_the_30_hz_clip(action):
    spec = ClipSpec(action, speed=1.1, style=1.2, heading_deg=170.0, seed=3, left_handed=True)
    fast = generate(dataclasses.replace(spec, rate_hz=120.0))
    slow = generate(spec)
    assert fast.n_frames == 480 and slow.n_frames == 120
    # Values are rounded to 6 decimals, so equal inputs may differ by one last digit.
    np.testing.assert_allclose(fast.values[::4], slow.values, rtol=0, atol=2e-6)


def test_bone_lengths_stay_constant(library):
    parents = synth.skeleton().parents
    for spec, p in library:
        lengths = np.linalg.norm(synth.skeleton(spec.size).offsets, axis=1)
        bones = np.linalg.norm(p[:, 1:] - p[:, parents[1:]], axis=2)  # (n_frames, 20)
        np.testing.assert_allclose(bones, np.broadcast_to(lengths[1:], bones.shape), atol=2e-3,
                                   err_msg=spec.action)
    assert len({spec.size for spec, _ in library}) > 1  # several body sizes were exercised


def test_feet_touch_but_never_pierce_the_floor(library):
    feet = [J[n] for n in ("LeftFoot", "RightFoot", "LeftToes", "RightToes")]
    for spec, p in library:
        lowest = p[:, feet, 1].min(axis=1)
        assert lowest.min() > -0.5, spec
        assert lowest.min() < 1.0, spec  # the toe joints sit at floor height when standing


@pytest.mark.parametrize("action", ["walk", "run"])
@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -135.0, 180.0])
def test_locomotion_travels_along_the_heading(action, heading_deg):
    p = positions(ClipSpec(action, heading_deg=heading_deg, start_x_cm=50.0, start_z_cm=-20.0))
    step = p[-1, 0, [0, 2]] - p[0, 0, [0, 2]]
    h = np.radians(heading_deg)
    along = step @ np.array([np.sin(h), np.cos(h)])
    # 4 s minus one frame (119/30 s) at f Hz x stride per cycle (gain * 4 * 84 cm * sin amp):
    # walk 0.9 Hz, 0.9 * 4 * 84 * sin 24 = 123.0 cm -> 3.9667 * 0.9 * 123.0 = 439 cm;
    # run 1.35 Hz, 1.15 * 4 * 84 * sin 36 = 227.1 cm -> 3.9667 * 1.35 * 227.1 = 1216 cm.
    expected = {"walk": 439.0, "run": 1216.0}[action]
    assert abs(along - expected) < 12.0
    assert abs(step @ np.array([np.cos(h), -np.sin(h)])) < 12.0  # sideways: sway + noise only
    assert np.linalg.norm(p[0, 0, [0, 2]] - [50.0, -20.0]) < 20.0


@pytest.mark.parametrize("action", IN_PLACE)
def test_in_place_actions_stay_at_the_start(action):
    spec = ClipSpec(action, heading_deg=63.0, size=1.15, style=1.25, start_x_cm=-300.0, start_z_cm=120.0)
    p = positions(spec)
    drift = np.linalg.norm(p[:, 0, [0, 2]] - [-300.0, 120.0], axis=1)
    assert drift.max() < 30.0  # squat/bow push the hips back ~20 cm; nothing travels


def test_wave_raises_one_hand_above_the_head():
    for left_handed, up, down in ((False, "RightHand", "LeftHand"), (True, "LeftHand", "RightHand")):
        p = positions(ClipSpec("wave", left_handed=left_handed, style=0.75))
        assert (p[:, J[up], 1] > p[:, J["Head"], 1]).all()
        assert (p[:, J[down], 1] < p[:, J["Hips"], 1]).all()
        # The raised hand swings sideways: over a 1.6 Hz cycle its x spans > 10 cm.
        assert np.ptp(p[:, J[up], 0]) > 10.0


def test_squat_bends_the_knees_deeply():
    p = positions(ClipSpec("squat", style=0.75))
    # Standing hips at ~94 cm; at the bottom the thigh is near horizontal: hips < 60 cm.
    assert p[:, 0, 1].max() > 90.0 and p[:, 0, 1].min() < 60.0


def test_kick_raises_one_foot_forward_to_hip_height():
    p = positions(ClipSpec("kick", style=0.75))
    kick_foot = p[:, J["RightFoot"]]
    assert (kick_foot[:, 1] > 0.75 * p[:, 0, 1]).any()
    assert (kick_foot[:, 2] - p[:, 0, 2]).max() > 50.0  # heading 0: forward is +Z
    assert p[:, J["LeftFoot"], 1].max() < 10.0  # the support foot stays down


def test_jump_leaves_the_floor_with_both_feet():
    p = positions(ClipSpec("jump", style=0.75))
    feet = p[:, [J["LeftToes"], J["RightToes"]], 1].min(axis=1)
    assert feet.max() > 15.0 and feet.min() < 1.0


def test_bow_tips_the_head_forward_and_down():
    p = positions(ClipSpec("bow", style=0.75))
    assert p[:, J["Head"], 1].min() < 140.0 and (p[:, J["Head"], 2] - p[:, 0, 2]).max() > 30.0


def test_punch_extends_each_arm_forward():
    p = positions(ClipSpec("punch", style=0.75))
    reach = {side: (p[:, J[side + "Hand"], 2] - p[:, J[side + "UpperArm"], 2]).max() for side in ("Left", "Right")}
    assert min(reach.values()) > 45.0  # arm length 29 + 25 = 54 cm, nearly straight


def test_left_handed_is_the_exact_mirror_image():
    right = positions(ClipSpec("kick", seed=9))
    left = positions(ClipSpec("kick", seed=9, left_handed=True))
    mirrored = right[:, synth_rig.MIRROR] * np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    np.testing.assert_allclose(left, mirrored, atol=1e-3)


def test_rotation_channels_are_continuous(library):
    # A ZXY flip (x -> 180 - x, z and y +- 180) would jump by ~180 deg in one frame.
    for spec, _ in library:
        rot = generate(spec).values[:, 3:]
        assert np.abs(np.diff(rot, axis=0)).max() < 60.0, spec


def test_spec_validation_names_the_key():
    for kwargs, key in (({"action": "dance"}, "action"), ({"action": "walk", "speed": 0.0}, "speed"),
                        ({"action": "walk", "heading_deg": float("nan")}, "heading_deg"),
                        ({"action": "walk", "seed": -1}, "seed"),
                        ({"action": "walk", "duration_s": 0.01}, "duration_s")):
        with pytest.raises(ConfigError) as info:
            ClipSpec(**kwargs)
        assert info.value.key == key
    with pytest.raises(ConfigError):
        synth.skeleton(0.0)
    with pytest.raises(ConfigError):
        library_specs(0)


# --------------------------------------------------------------------------- library


def test_library_specs_cover_every_action_within_the_ranges():
    specs = library_specs(n_variations=4, seed=0)
    assert [s.action for s in specs] == [a for a in ACTIONS for _ in range(4)]
    assert all(0.8 <= s.speed <= 1.25 and 0.85 <= s.size <= 1.15 and 0.75 <= s.style <= 1.25
               and -180 <= s.heading_deg <= 180 for s in specs)
    assert len({s.seed for s in specs}) == len(specs)
    assert library_specs(4, seed=0) == specs and library_specs(4, seed=1) != specs


def test_query_specs_are_not_in_the_library():
    queries = query_specs(seed=1)
    assert {q.action for q in queries} == set(ACTIONS)
    library = set(library_specs(4, seed=0)) | set(library_specs(4, seed=1))
    assert not library & set(queries)
    assert len({q.duration_s for q in queries}) > 1 and all(2.5 <= q.duration_s <= 6.0 for q in queries)
    assert all(q.seed >= 2**31 for q in queries)


def test_write_library_round_trips_and_labels(tmp_path):
    specs = library_specs(n_variations=2, seed=0)
    paths = write_library(tmp_path, specs)
    assert [p.name for p in paths] == [f"{a}_{i}.bvh" for a in ACTIONS for i in range(2)]
    for spec, path in zip(specs, paths):
        back, made = read_bvh(path), generate(spec)
        assert back.skeleton.names == made.skeleton.names
        assert back.skeleton.channels == made.skeleton.channels
        np.testing.assert_array_equal(back.skeleton.parents, made.skeleton.parents)
        np.testing.assert_allclose(back.skeleton.offsets, made.skeleton.offsets, atol=5e-7)
        assert back.frame_time_s == made.frame_time_s
        np.testing.assert_array_equal(back.values, made.values)  # already rounded to 6 decimals
    with open(tmp_path / "labels.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["file", "label", "speed", "size", "style", "heading_deg", "frames", "fps"]
    assert len(rows) == 1 + len(specs)
    for spec, path, row in zip(specs, paths, rows[1:]):
        assert row[:2] == [path.name, spec.action]
        assert [float(v) for v in row[2:6]] == [spec.speed, spec.size, spec.style, spec.heading_deg]
        assert row[6:] == ["120", "30.0"]


def test_write_library_is_idempotent_and_guards_other_content(tmp_path):
    specs = library_specs(n_variations=1, seed=0)[:2]
    first = write_library(tmp_path, specs)
    stamps = [p.stat().st_mtime_ns for p in first] + [(tmp_path / "labels.csv").stat().st_mtime_ns]
    again = write_library(tmp_path, specs)
    assert again == first
    assert [p.stat().st_mtime_ns for p in again] + [(tmp_path / "labels.csv").stat().st_mtime_ns] == stamps
    original = first[0].read_bytes()
    first[0].write_text("not the clip\n")
    with pytest.raises(MotionwordsError, match="overwrite"):
        write_library(tmp_path, specs)
    write_library(tmp_path, specs, overwrite=True)
    assert first[0].read_bytes() == original


def test_main_writes_a_library(tmp_path):
    assert synth.main([str(tmp_path / "lib"), "--variations", "1"]) == 0
    assert len(list((tmp_path / "lib").glob("*.bvh"))) == len(ACTIONS)
    assert synth.main([str(tmp_path / "lib"), "--variations", "0"]) == 2


def test_write_library_refuses_before_writing_anything(tmp_path):
    specs = library_specs(n_variations=1, seed=0)[:3]
    (tmp_path / "labels.csv").write_text("file,label\n")
    with pytest.raises(MotionwordsError, match="labels.csv"):
        write_library(tmp_path, specs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.csv"]
