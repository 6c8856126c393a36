"""A group's skeleton-topic poses made at once (live_skeletons.py) are the messages each pose gives alone."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.live_skeletons import STACK_MIN, skeletons
from motionwords.protocol import wire
from motionwords.protocol.errors import InvalidFrame
from motionwords.protocol.messages import Skeleton
from motionwords.protocol.rigs import CANONICAL_JOINTS


def _alone(stream, seq, t, pos):
    """The single-pose path as it was: size in Python floats, scale, Skeleton.fast."""
    size = 0.0
    for side in ("l", "r"):
        a, b = pos[CANONICAL_JOINTS.index(f"{side}_shoulder")], pos[CANONICAL_JOINTS.index(f"{side}_elbow")]
        x, y, z = (float(a[0]) - float(b[0]), float(a[1]) - float(b[1]), float(a[2]) - float(b[2]))
        size += (x * x + y * y + z * z) ** 0.5
    size /= 2.0
    if not size > 0.0:
        return None
    scaled = (pos / size).astype(np.float32)
    scaled.flags.writeable = False
    return Skeleton.fast(stream, seq, t, scaled, size)


@pytest.mark.parametrize("seed", range(5))
def test_a_groups_skeletons_are_each_poses_own(seed):
    rng = np.random.default_rng(seed)
    poses = [(f"s{i}", int(rng.integers(0, 1000)), float(rng.normal()),
              rng.normal(size=(15, 3)) * 10 ** rng.uniform(-3, 3)) for i in range(int(rng.integers(1, 20)))]
    collapsed = np.zeros((15, 3))
    poses.insert(int(rng.integers(0, len(poses))), ("flat", 1, 0.5, collapsed))
    made, errors = skeletons(poses)
    want = [s for s in (_alone(*p) for p in poses) if s is not None]
    assert not errors and len(made) == len(poses) - 1
    assert [wire.encode(s) for s in made] == [wire.encode(s) for s in want]
    assert all(not s.positions.flags.writeable for s in made)


def test_a_pose_that_cannot_be_scaled_costs_only_its_own_skeleton():
    good = np.arange(45, dtype=np.float64).reshape(15, 3)
    huge = good.copy()  # arms of 1e-150: the scaled pose overflows float32
    for side in ("l", "r"):
        huge[CANONICAL_JOINTS.index(f"{side}_shoulder")] = 0.0
        huge[CANONICAL_JOINTS.index(f"{side}_elbow")] = [1e-150, 0.0, 0.0]
    for n_good in (2, STACK_MIN + 1):  # one by one, and as a stack
        poses = [("a", 1, 0.0, good), ("b", 1, 0.0, huge)] + [(f"c{i}", 2, 0.1, good) for i in range(n_good - 1)]
        made, errors = skeletons(poses)
        assert [s.stream for s in made] == ["a"] + [f"c{i}" for i in range(n_good - 1)]
        assert len(errors) == 1 and isinstance(errors[0], InvalidFrame) and errors[0].reason == "non_finite"
        assert wire.encode(made[1]) == wire.encode(_alone("c0", 2, 0.1, good))
