"""The skeleton topic's poses of a group of streams at once: :func:`skeletons`.

With ``service.skeleton_topic`` on, the daemon publishes each stream's newest analysis-grid
pose after every group of frames (``skeleton/<stream>``): canonical joints, Y-up, divided
by the pose's body size (the mean upper-arm length, as the features measure it). Scaling
and checking each pose alone costs a dozen numpy calls; here a group's poses are stacked
and scaled in one pass, element-wise, with the very IEEE operations ``poses.body_size``
does per pose (:func:`body_size_of` in Python floats for a few poses), so every message is
the one a pose alone gives.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.messages import Skeleton
from motionwords.protocol.rigs import CANONICAL_JOINTS

__all__ = ["Pose", "body_sizes", "body_size_of", "skeletons", "STACK_MIN"]

#: A stream's newest grid pose: (stream, seq of the frame that completed it, grid time, float64 (15, 3)).
Pose = tuple[str, int, float, NDArray[np.float64]]

_SHOULDERS = [CANONICAL_JOINTS.index(f"{side}_shoulder") for side in ("l", "r")]
_ELBOWS = [CANONICAL_JOINTS.index(f"{side}_elbow") for side in ("l", "r")]
_ARMS = [_SHOULDERS[0], _ELBOWS[0], _SHOULDERS[1], _ELBOWS[1]]
#: Poses from which a group's skeletons are scaled as one stack (fewer: one by one).
STACK_MIN = 4


def body_sizes(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean upper-arm length of each pose, float64 (n,), of canonical float64 poses (n, 15, 3).

    Each arm's length is ``sqrt(x*x + y*y + z*z)`` summed left to right, the mean
    ``(left + right) / 2``: element-wise, the bits ``poses.body_size`` gives each pose.
    """
    arm = poses[:, _SHOULDERS] - poses[:, _ELBOWS]  # (n, 2, 3)
    x, y, z = arm[..., 0], arm[..., 1], arm[..., 2]
    length = np.sqrt(x * x + y * y + z * z)
    return (length[:, 0] + length[:, 1]) / 2.0


def body_size_of(pos: NDArray[np.float64]) -> float:
    """:func:`body_sizes` of one pose (15, 3) in Python floats: the same IEEE operations, no fancy indexing."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = pos[_ARMS].tolist()
    x, y, z = ax - bx, ay - by, az - bz
    left = math.sqrt(x * x + y * y + z * z)
    x, y, z = cx - dx, cy - dy, cz - dz
    return (left + math.sqrt(x * x + y * y + z * z)) / 2.0


def skeletons(poses: list[Pose]) -> tuple[list[Skeleton], list[Exception]]:
    """One :class:`Skeleton` per pose, in order, and the errors of those that fail (each pose alone).

    A pose of body size 0 (collapsed: nothing to scale by) gives none and no error. Fewer
    than STACK_MIN poses go one by one (a stack's fixed cost is ~3 poses' worth).
    """
    if len(poses) < STACK_MIN:
        return _one_by_one(poses)
    try:
        return _stacked(poses), []
    except Exception:  # noqa: BLE001 - a pose that fails costs only itself: each alone
        return _one_by_one(poses)


def _one_by_one(poses: list[Pose]) -> tuple[list[Skeleton], list[Exception]]:
    made: list[Skeleton] = []
    errors: list[Exception] = []
    for stream, seq, t, pos in poses:
        try:
            size = body_size_of(pos)
            if not size > 0.0:  # a collapsed pose: nothing to scale by
                continue
            with np.errstate(over="ignore"):  # a pose too large for float32 is refused by its finite check
                scaled = (pos / size).astype(np.float32)
            scaled.flags.writeable = False  # ours alone: Skeleton.fast keeps it rather than copy it
            made.append(Skeleton.fast(stream, seq, t, scaled, size))
        except Exception as exc:  # noqa: BLE001 - handed back, counted by the caller
            errors.append(exc)
    return made, errors


def _stacked(poses: list[Pose]) -> list[Skeleton]:
    if not poses:
        return []
    stacked = np.stack([p[3] for p in poses])
    sizes = body_sizes(stacked)
    keep = np.flatnonzero(sizes > 0.0).tolist()
    if not keep:
        return []
    if len(keep) < len(poses):
        poses = [poses[i] for i in keep]
        stacked, sizes = stacked[keep], sizes[keep]
    with np.errstate(over="ignore"):  # a pose too large for float32 is refused by its finite check
        scaled = (stacked / sizes[:, None, None]).astype(np.float32)
    scaled.flags.writeable = False  # ours alone: Skeleton.fast_many keeps views of it rather than copy them
    return Skeleton.fast_many([p[0] for p in poses], [p[1] for p in poses], [p[2] for p in poses], scaled,
                              sizes.tolist())
