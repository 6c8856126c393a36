"""The Unity humanoid skeleton of VMC: bone hierarchy, axis conversion and forward kinematics.

VMC sends every Unity ``HumanBodyBones`` bone's *local* transform; this module knows
their hierarchy (:data:`BONE_PARENTS`), turns Unity's left-handed Y-up axes into the
project's right-handed Y-up ones and computes world positions from local transforms.
The receiver (addresses, per-sender state, frame boundaries) is
:mod:`motionwords.protocol.vmc`, which re-exports the public names.

Glossary: ``p`` position, ``q`` quaternion ``(x, y, z, w)``, ``R`` its 3x3 rotation,
``G_b`` bone ``b``'s world rotation, ``t_b`` its local position (the offset from its
parent), ``M = diag(-1, 1, 1)`` the handedness flip. World: ``G_b = G_parent R_b``,
``p_b = p_parent + G_parent t_b``; the parent of ``Hips`` is the root transform.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

__all__ = ["BONE_PARENTS", "BONES", "BONE_INDEX", "HIPS", "unity_to_right_handed", "quaternion_matrices",
           "world_positions"]

#: Unity HumanBodyBones -> parent bone (None for Hips), parents listed before children.
BONE_PARENTS: dict[str, str | None] = {
    "Hips": None,
    "LeftUpperLeg": "Hips", "RightUpperLeg": "Hips",
    "LeftLowerLeg": "LeftUpperLeg", "RightLowerLeg": "RightUpperLeg",
    "LeftFoot": "LeftLowerLeg", "RightFoot": "RightLowerLeg",
    "LeftToes": "LeftFoot", "RightToes": "RightFoot",
    "Spine": "Hips", "Chest": "Spine", "UpperChest": "Chest",
    "Neck": "UpperChest", "Head": "Neck",
    "LeftEye": "Head", "RightEye": "Head", "Jaw": "Head",
    "LeftShoulder": "UpperChest", "RightShoulder": "UpperChest",
    "LeftUpperArm": "LeftShoulder", "RightUpperArm": "RightShoulder",
    "LeftLowerArm": "LeftUpperArm", "RightLowerArm": "RightUpperArm",
    "LeftHand": "LeftLowerArm", "RightHand": "RightLowerArm",
    **{f"{side}{finger}{part}": f"{side}{finger}{parent}" if parent else f"{side}Hand"
       for side in ("Left", "Right") for finger in ("Thumb", "Index", "Middle", "Ring", "Little")
       for part, parent in (("Proximal", ""), ("Intermediate", "Proximal"), ("Distal", "Intermediate"))},
}
#: Bone names in hierarchy order (the row order of a VMC frame's joints).
BONES: tuple[str, ...] = tuple(BONE_PARENTS)
BONE_INDEX = {name.lower(): i for i, name in enumerate(BONES)}  # Unity names; matched ignoring case
HIPS = 0


def unity_to_right_handed(p: NDArray[np.floating], q: NDArray[np.floating]) -> tuple[NDArray, NDArray]:
    """Unity's left-handed Y-up -> right-handed Y-up, by mirroring X.

    Positions ``(x, y, z) -> (-x, y, z)``; quaternions ``(x, y, z, w) -> (x, -y, -z, w)``,
    which is ``R -> M R M`` with ``M = diag(-1, 1, 1)`` (a mirror keeps the angle and
    turns the axis into ``-M axis``). A humanoid facing +Z keeps facing +Z, its left on +X.

    Parameters
    ----------
    p : float (..., 3)
    q : float (..., 4), ``(x, y, z, w)``

    Examples
    --------
    >>> p, q = unity_to_right_handed(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3, 0.9]))
    >>> p.tolist(), q.tolist()
    ([-1.0, 2.0, 3.0], [0.1, -0.2, -0.3, 0.9])
    """
    p = np.array(p, dtype=np.float64)
    q = np.array(q, dtype=np.float64)
    p[..., 0] *= -1.0
    q[..., 1:3] *= -1.0
    return p, q


def quaternion_matrices(q: NDArray[np.floating]) -> NDArray[np.float64]:
    """Rotation matrices of unit quaternions ``(x, y, z, w)``: float (..., 4) -> float64 (..., 3, 3).

    >>> m = quaternion_matrices(np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]))
    >>> (m.round(6) + 0.0).tolist()  # + 0.0 turns -0.0 into 0.0
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2) + 0.0


@functools.lru_cache(maxsize=64)
def _plan(present: tuple[bool, ...]) -> tuple[tuple[int, ...], tuple[tuple[NDArray[np.intp], NDArray[np.intp]], ...]]:
    """For the bones a sender has sent: their indices, and FK levels (children, parents) by depth.

    Each bone's parent is its nearest present ancestor; ``Hips`` (present) is level 0.
    """
    bones = tuple(i for i, ok in enumerate(present) if ok)
    parent: dict[int, int] = {}
    depth = {HIPS: 0}
    for i in bones[1:]:
        up = BONE_PARENTS[BONES[i]]
        while up is not None and not present[BONE_INDEX[up.lower()]]:
            up = BONE_PARENTS[up]
        assert up is not None  # Hips is present (checked by the caller) and every chain ends there
        parent[i] = BONE_INDEX[up.lower()]
        depth[i] = depth[parent[i]] + 1
    levels = []
    for d in range(1, max(depth.values()) + 1):
        members = [i for i in bones if depth[i] == d]
        levels.append((np.array(members, dtype=np.intp), np.array([parent[i] for i in members], dtype=np.intp)))
    return bones, tuple(levels)


def world_positions(root_p: NDArray[np.float64], root_q: NDArray[np.float64], local_p: NDArray[np.float64],
                    local_q: NDArray[np.float64], present: tuple[bool, ...]) -> tuple[tuple[int, ...], NDArray]:
    """The bones present and their world positions, one step per tree depth.

    Parameters
    ----------
    root_p : float (3,), root_q : float (4,)
        The root transform (position, unit quaternion ``(x, y, z, w)``), right-handed.
    local_p : float (n_bones, 3), local_q : float (n_bones, 4)
        Every bone's local transform, in :data:`BONES` order (rows of absent bones unused).
    present : tuple of bool, length n_bones
        Which bones were sent; ``Hips`` must be. Absent bones are skipped: their children
        hang from the nearest present ancestor.

    Returns
    -------
    bones : tuple of int
        Indices into :data:`BONES` of the present bones, in order.
    positions : float64 (len(bones), 3)
    """
    bones, levels = _plan(present)
    local_r = quaternion_matrices(local_q)
    world_r = np.zeros_like(local_r)
    world_p = np.zeros_like(local_p)
    root_r = quaternion_matrices(root_q)
    world_r[HIPS] = root_r @ local_r[HIPS]
    world_p[HIPS] = root_p + root_r @ local_p[HIPS]
    for children, parents in levels:
        world_p[children] = world_p[parents] + np.einsum("nij,nj->ni", world_r[parents], local_p[children])
        world_r[children] = world_r[parents] @ local_r[children]
    return bones, world_p[list(bones)]
