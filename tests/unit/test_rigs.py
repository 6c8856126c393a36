"""Rig mapping onto the canonical joints, up-axis detection and the turn to Y-up."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.protocol.errors import RigError
from motionwords.protocol.rigs import (
    CANONICAL_JOINTS,
    SCHEMES,
    UP_AXES,
    RigMapping,
    canonical_positions,
    canonical_take,
    detect_up_axis,
    map_joints,
    to_y_up,
)

# Whole joint lists as the rigs ship them (distractors included: clavicles, twist bones,
# spine chains, toes), each in file order.
BANDAI = ("joint_Root", "Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L",
          "Hand_L", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L",
          "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
REALLUSION = ("CC_Base_Hip", "CC_Base_Pelvis", "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot",
              "CC_Base_L_ThighTwist01", "CC_Base_R_Thigh", "CC_Base_R_Calf", "CC_Base_R_Foot", "CC_Base_Waist",
              "CC_Base_Spine01", "CC_Base_NeckTwist01", "CC_Base_NeckTwist02", "CC_Base_Head", "CC_Base_L_Clavicle",
              "CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_L_Hand", "CC_Base_L_UpperarmTwist01",
              "CC_Base_R_Clavicle", "CC_Base_R_Upperarm", "CC_Base_R_UpperarmTwist01", "CC_Base_R_Forearm",
              "CC_Base_R_Hand")
CMU_CLASSIC = ("Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RHipJoint", "RightHip",
               "RightKnee", "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head",
               "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "RightCollar", "RightShoulder",
               "RightElbow", "RightWrist", "rhand")
MIXAMO = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End", "LeftShoulder", "LeftArm",
          "LeftForeArm", "LeftHand", "LeftHandThumb1", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
          "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")
UNITY = ("Hips", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftShoulder", "LeftUpperArm", "LeftLowerArm",
         "LeftHand", "RightShoulder", "RightUpperArm", "RightLowerArm", "RightHand", "LeftUpperLeg", "LeftLowerLeg",
         "LeftFoot", "LeftToes", "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToes")
RIGS = {"bandai": BANDAI, "reallusion_cc": REALLUSION, "cmu_classic": CMU_CLASSIC, "mixamo": MIXAMO,
        "unity_humanoid": UNITY}


def test_canonical_joints_are_the_fixed_fifteen() -> None:
    assert CANONICAL_JOINTS == ("root", "neck", "head", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle",
                                "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_every_scheme_table_names_fifteen_distinct_joints(scheme: str) -> None:
    table = SCHEMES[scheme]
    assert len(table) == len(CANONICAL_JOINTS) and len({n.lower() for n in table}) == len(table)


@pytest.mark.parametrize("scheme", sorted(RIGS))
def test_each_rig_maps_with_its_own_scheme(scheme: str) -> None:
    names = RIGS[scheme]
    m = map_joints(names)
    assert isinstance(m, RigMapping) and m.scheme == scheme
    assert m.indices.dtype == np.int32 and m.indices.shape == (15,) and not m.indices.flags.writeable
    assert m.joint_names == SCHEMES[scheme]
    assert [names[j] for j in m.indices] == list(SCHEMES[scheme])


@pytest.mark.parametrize(
    ("scheme", "shoulder", "not_this"),
    [
        ("bandai", "UpperArm_L", "Shoulder_L"),
        ("reallusion_cc", "CC_Base_L_Upperarm", "CC_Base_L_Clavicle"),
        ("cmu_classic", "LeftShoulder", "LeftCollar"),
        ("mixamo", "LeftArm", "LeftShoulder"),
        ("unity_humanoid", "LeftUpperArm", "LeftShoulder"),
    ],
)
def test_shoulder_is_the_upper_arm_start_never_the_clavicle(scheme: str, shoulder: str, not_this: str) -> None:
    m = map_joints(RIGS[scheme])
    assert m.joint_names[CANONICAL_JOINTS.index("l_shoulder")] == shoulder != not_this


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "Character1_", "Armature|", "rig:Armature|", "Bip "])
def test_namespace_prefixes_are_ignored(prefix: str) -> None:
    names = tuple(prefix + n for n in MIXAMO)
    m = map_joints(names)
    assert m.scheme == "mixamo"
    assert m.joint_names[CANONICAL_JOINTS.index("l_wrist")] == prefix + "LeftHand"


def test_matching_ignores_case_as_for_vmc_lower_camel_case() -> None:
    names = tuple(n[0].lower() + n[1:] for n in UNITY)  # hips, leftUpperArm, ...
    m = map_joints(names)
    assert m.scheme == "unity_humanoid" and m.joint_names[9] == "leftUpperArm"


def test_shuffled_joint_order_still_maps_to_the_right_indices() -> None:
    names = list(CMU_CLASSIC)
    np.random.default_rng(0).shuffle(names)
    m = map_joints(names)
    assert [names[j] for j in m.indices] == list(SCHEMES["cmu_classic"])


def test_missing_joint_raises_rig_error_naming_it_and_the_file() -> None:
    names = tuple("Neck_01" if n == "Neck" else n for n in MIXAMO)
    with pytest.raises(RigError) as info:
        map_joints(names, path="take7.bvh")
    assert info.value.missing == ("neck",) and info.value.path == "take7.bvh"
    message = str(info.value)
    assert message.startswith("take7.bvh: ") and "'mixamo'" in message and "neck=Neck" in message


def test_unknown_rig_lists_the_missing_joints_of_the_closest_scheme() -> None:
    # Unreal mannequin names: only head, foot_l and upperarm_l match a table (Bandai's,
    # ignoring case), so Bandai is the closest scheme and the other 12 are missing.
    names = ("pelvis", "spine_01", "neck_01", "head", "thigh_l", "calf_l", "foot_l", "upperarm_l")
    with pytest.raises(RigError) as info:
        map_joints(names, path="stream 'ue'")
    found = {"head", "l_ankle", "l_shoulder"}
    assert info.value.missing == tuple(c for c in CANONICAL_JOINTS if c not in found)
    assert "'bandai'" in str(info.value) and str(info.value).startswith("stream 'ue': ")


def test_overrides_fill_what_detection_misses_and_win_over_it() -> None:
    names = tuple("Neck_01" if n == "Neck" else n for n in MIXAMO)
    m = map_joints(names, overrides={"neck": "Neck_01", "head": "headtop_end"})
    assert m.scheme == "mixamo+overrides"
    assert m.joint_names[1:3] == ("Neck_01", "HeadTop_End")  # the second override: case-insensitive


def test_overrides_alone_can_map_any_rig() -> None:
    names = tuple(f"bone{k}" for k in range(20))
    m = map_joints(names, overrides={c: f"bone{k + 3}" for k, c in enumerate(CANONICAL_JOINTS)})
    assert m.scheme == "overrides" and m.indices.tolist() == list(range(3, 18))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"pelvis": "Hips"}, "unknown canonical joint 'pelvis'"),
        ({"l_wrist": "LeftPalm"}, "names no joint"),
        ({"neck": "Head"}, "neck, head all map to source joint 'Head'"),
    ],
)
def test_bad_overrides_raise_rig_error(overrides: dict[str, str], message: str) -> None:
    with pytest.raises(RigError, match=message):
        map_joints(MIXAMO, overrides=overrides, path="x.bvh")


def _pose(up: np.ndarray, n_frames: int = 4) -> np.ndarray:
    """Canonical toy poses: head 1.6 along ``up`` above the ankles, body drifting sideways."""
    p = np.zeros((n_frames, 15, 3))
    side = np.roll(np.abs(up), 1)  # a direction perpendicular to up
    p += np.arange(n_frames)[:, None, None] * 0.3 * side
    p[:, CANONICAL_JOINTS.index("head")] += 1.6 * up
    p[:, CANONICAL_JOINTS.index("root")] += 0.9 * up
    p[:, CANONICAL_JOINTS.index("l_ankle")] += 0.1 * up + 0.2 * side
    p[:, CANONICAL_JOINTS.index("r_ankle")] += 0.1 * up - 0.2 * side
    return p


@pytest.mark.parametrize("up", sorted(UP_AXES))
def test_detect_up_axis_finds_each_axis(up: str) -> None:
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    assert detect_up_axis(_pose(axis)) == up


def test_detect_up_axis_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="15, 3"):
        detect_up_axis(np.zeros((4, 14, 3)))
    with pytest.raises(ValueError, match="NaN"):
        detect_up_axis(np.full((1, 15, 3), np.nan))
    with pytest.raises(ValueError, match="coincide"):
        detect_up_axis(np.zeros((2, 15, 3)))


def test_to_y_up_of_z_up_is_x_z_minus_y() -> None:
    # Z-up: (x, y, z) -> (x, z, -y); (1, 2, 3) -> (1, 3, -2).
    out = to_y_up(np.array([[1.0, 2.0, 3.0]], dtype=np.float32), "z")
    assert out.dtype == np.float32 and out.tolist() == [[1.0, 3.0, -2.0]]


@pytest.mark.parametrize("up", sorted(UP_AXES))
def test_to_y_up_is_a_proper_rotation_taking_up_to_plus_y(up: str) -> None:
    matrix = to_y_up(np.eye(3), up).T  # column k = image of basis vector k
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_array_equal(matrix @ axis, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(matrix.T @ matrix, np.eye(3))
    assert np.linalg.det(matrix) == pytest.approx(1.0)  # handedness kept


@pytest.mark.parametrize("up", sorted(UP_AXES))
def test_canonical_take_is_the_joint_selection_then_to_y_up_bit_for_bit(up: str) -> None:
    # 20 source joints, 15 picked in scrambled order; zeros of both signs, where a
    # negation must give -0.0 and 0.0 exactly as to_y_up's np.negative does.
    rng = np.random.default_rng(len(up))
    positions = rng.normal(size=(20, 3)).astype(np.float32)
    positions[3] = (0.0, -0.0, 0.0)
    positions[7] = (-0.0, 0.0, -0.0)
    indices = rng.permutation(20)[:15].astype(np.int32)
    indices[:2] = (3, 7)
    flat, signs = canonical_take(indices, up)
    got = positions.reshape(-1).take(flat).astype(np.float64).reshape(15, 3)
    if signs is not None:
        got *= signs
    want = to_y_up(positions[indices], up).astype(np.float64)
    assert (signs is None) == (up == "y")
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


def test_to_y_up_rejects_an_unknown_axis() -> None:
    with pytest.raises(ValueError, match="up must be one of"):
        to_y_up(np.zeros((1, 3)), "up")


def test_canonical_positions_selects_and_turns_a_z_up_rig() -> None:
    names = ("Extra",) + SCHEMES["unity_humanoid"]  # canonical joint k sits at source index k + 1
    mapping = map_joints(names)
    canonical = _pose(np.array([0.0, 0.0, 1.0]), n_frames=3)  # Z-up
    source = np.zeros((3, len(names), 3))
    source[:, 1:] = canonical
    source[:, 0] = 99.0  # the extra joint must not leak in
    out = canonical_positions(source, mapping)
    assert out.dtype == np.float32 and out.shape == (3, 15, 3)
    np.testing.assert_allclose(out, to_y_up(canonical, "z"), rtol=1e-6)
    assert out[0, CANONICAL_JOINTS.index("head"), 1] == pytest.approx(1.6)  # the head now 1.6 up Y
    np.testing.assert_array_equal(canonical_positions(source, mapping, up="z"), out)


def test_canonical_positions_refuses_a_mapping_of_another_skeleton() -> None:
    mapping = map_joints(("Extra",) * 10 + SCHEMES["mixamo"])
    with pytest.raises(ValueError, match="another skeleton"):
        canonical_positions(np.zeros((2, 15, 3)), mapping)
