"""Real motion capture: every sampled file loads, maps, stands up, and keeps its bones.

Ten files spread evenly over each large set plus all of ``cmu-classic`` (see
``../shared/data/README.md``); skipped when the data is absent.

Up axes: bandai1 and cmu-classic are Y-up, and so is cmu-cc although the README's table
says Z. Its raw root translation channels already show it (clips travel hundreds of
units in X and Z while Y varies only by jump height), and under the standard BVH reading
all 61 clips have head-minus-ankles along +Y, at least 3.8 times the next component. The
Z-up path is exercised on real motion by turning a clip to Z-up and back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from motionwords.protocol.bvh import read_bvh
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.rigs import CANONICAL_JOINTS, canonical_positions, detect_up_axis, map_joints, to_y_up

pytestmark = pytest.mark.shared_data

SETS = {"bandai1": ("bandai", "y"), "cmu-cc": ("reallusion_cc", "y"), "cmu-classic": ("cmu_classic", "y")}
N_SAMPLED = 10
#: Limb bones, each a direct parent -> child pair in all three rigs.
BONES = [("l_hip", "l_knee"), ("l_knee", "l_ankle"), ("r_hip", "r_knee"), ("r_knee", "r_ankle"),
         ("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist")]


def _sample(folder: Path) -> list[Path]:
    files = sorted(folder.glob("*.bvh"))
    step = max(1, len(files) // N_SAMPLED)
    return files[::step][:N_SAMPLED]


@pytest.fixture(scope="module")
def clips(shared_data: Path) -> dict[str, list[tuple]]:
    """Per set: (motion, positions, mapping) of each sampled file, loaded once."""
    out: dict[str, list[tuple]] = {}
    for set_name in SETS:
        out[set_name] = []
        for path in _sample(shared_data / set_name):
            motion = read_bvh(path)
            out[set_name].append((motion, forward_kinematics(motion),
                                  map_joints(motion.skeleton.names, path=motion.path)))
    return out


@pytest.mark.parametrize("set_name", sorted(SETS))
def test_files_load_map_and_detect_their_up_axis(clips, set_name: str) -> None:
    scheme, up = SETS[set_name]
    assert clips[set_name], f"no .bvh files in {set_name}"
    j = CANONICAL_JOINTS.index
    for motion, positions, mapping in clips[set_name]:
        assert motion.n_frames > 0 and positions.shape == (motion.n_frames, motion.skeleton.n_joints, 3)
        assert mapping.scheme == scheme, motion.path
        assert detect_up_axis(positions[:, mapping.indices]) == up, motion.path
        height = canonical_positions(positions, mapping)[..., 1].mean(axis=0)  # Y-up now
        assert height[j("head")] > height[j("root")] > max(height[j("l_ankle")], height[j("r_ankle")]), motion.path


@pytest.mark.parametrize("set_name", sorted(SETS))
def test_limb_bones_keep_their_offset_length_in_every_frame(clips, set_name: str) -> None:
    # A constant length catches wrong translations; equality with the OFFSET catches
    # position channels added to the OFFSET instead of replacing it (Bandai's 6-channel
    # joints would come out twice as long).
    for motion, positions, mapping in clips[set_name]:
        sk = motion.skeleton
        for parent, child in BONES:
            a, b = (int(mapping.indices[CANONICAL_JOINTS.index(n)]) for n in (parent, child))
            assert sk.parents[b] == a, f"{sk.names[b]} is not a child of {sk.names[a]} in {motion.path}"
            length = np.linalg.norm(positions[:, b] - positions[:, a], axis=1)
            np.testing.assert_allclose(length, np.linalg.norm(sk.offsets[b]), rtol=1e-3,
                                       err_msg=f"{parent}-{child} in {motion.path}")


def test_a_clip_turned_to_z_up_is_detected_and_turned_back(clips) -> None:
    _, positions, mapping = clips["cmu-classic"][0]
    z_up = to_y_up(positions, "-z")  # (x, y, z) -> (x, -z, y): +Y becomes +Z
    assert detect_up_axis(z_up[:, mapping.indices]) == "z"
    np.testing.assert_allclose(canonical_positions(z_up, mapping), positions[:, mapping.indices], atol=1e-5)
