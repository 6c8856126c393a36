"""The demo rig of :mod:`motionwords.clients.synth`: its joint table and the rotations that pose it.

A ~170 cm humanoid with Unity humanoid joint names (Y-up, centimetres, forward +Z, left +X,
T-pose rest): 21 joints in BVH file order, the root ``Hips`` with 6 channels and every other
joint 3 (Z X Y rotation), End Sites on the head, hands and toes, and the left/right mirror
map. The kinematics here is the little the generator needs (rotation matrices, ZXY Euler
angles both ways, forward kinematics with the root at the origin); what each action does
with the joints lives in ``synth.py`` and ``synth_actions.py``.

Glossary: ``R`` local rotations ``(n, J, 3, 3)``, ``G`` global rotations, ``P`` positions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.bvh import Skeleton

__all__ = ["ROOT_CHANNELS", "ROT_CHANNELS", "JOINT_NAMES", "JOINT_INDEX", "PARENTS", "OFFSETS", "END_SITES",
           "HEEL", "TOE_TIP", "MIRROR", "MIRROR_ZXY", "MIRROR_R", "scaled_skeleton", "rot", "euler_zxy", "fk",
           "zxy_matrices"]

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
ROT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")

# (name, parent, T-pose offset in cm at size 1). The right side is the mirror image
# (x -> -x) of the left. With the root at 94 cm the toes touch y = 0 and the top of
# the head is at 169 cm.
_AXIAL = (("Hips", None, (0, 0, 0)), ("Spine", "Hips", (0, 10, 0)), ("Chest", "Spine", (0, 15, 0)),
          ("Neck", "Chest", (0, 22, 0)), ("Head", "Neck", (0, 10, 0)))
_ARM = (("Shoulder", "Chest", (2, 19, 0)), ("UpperArm", "Shoulder", (15, 0, 0)),
        ("LowerArm", "UpperArm", (29, 0, 0)), ("Hand", "LowerArm", (25, 0, 0)))
_LEG = (("UpperLeg", "Hips", (9, -5, 0)), ("LowerLeg", "UpperLeg", (0, -42, 0)),
        ("Foot", "LowerLeg", (0, -42, 0)), ("Toes", "Foot", (0, -5, 12)))


def _sided(chain, side):
    sign = 1 if side == "Left" else -1
    return tuple((side + n, p if p in ("Chest", "Hips") else side + p, (sign * o[0], o[1], o[2]))
                 for n, p, o in chain)


_JOINTS = (_AXIAL + _sided(_ARM, "Left") + _sided(_ARM, "Right")
           + _sided(_LEG, "Left") + _sided(_LEG, "Right"))
JOINT_NAMES: tuple[str, ...] = tuple(j[0] for j in _JOINTS)
JOINT_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}
PARENTS = np.array([-1] + [JOINT_INDEX[p] for _, p, _ in _JOINTS[1:]], dtype=np.int32)
OFFSETS = np.array([o for _, _, o in _JOINTS], dtype=np.float64)
END_SITES = (("Head", (0, 18, 0)), ("LeftHand", (18, 0, 0)), ("RightHand", (-18, 0, 0)),
             ("LeftToes", (0, 0, 6)), ("RightToes", (0, 0, 6)))
#: A heel point under the ankle in the foot's frame: one of the floor contacts.
HEEL = np.array([0.0, -5.0, -5.0])
TOE_TIP = np.array(dict(END_SITES)["LeftToes"], dtype=np.float64)
# Left/right mirror (x -> -x): joint j of the mirror image moves like joint
# MIRROR[j] of the original, with Z and Y angles negated (M R M, M = diag(-1, 1, 1)).
MIRROR = np.array([JOINT_INDEX[n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")]
                   for n in JOINT_NAMES])
MIRROR_ZXY = np.array([-1.0, 1.0, -1.0])
MIRROR_R = np.array([[1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]])


def scaled_skeleton(size: float) -> Skeleton:
    """The rig with every offset multiplied by ``size`` (assumed finite and > 0)."""
    offsets = OFFSETS * size
    offsets.flags.writeable = False
    return Skeleton(
        names=JOINT_NAMES, parents=PARENTS.copy(), offsets=offsets,
        channels=(ROOT_CHANNELS,) + (ROT_CHANNELS,) * (len(JOINT_NAMES) - 1),
        end_sites=tuple((JOINT_INDEX[j], (float(o[0]) * size, float(o[1]) * size, float(o[2]) * size))
                        for j, o in END_SITES))


def rot(axis: str, deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices ``(n, 3, 3)`` about ``axis`` by ``deg`` degrees (right-handed)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j, k = {"x": (1, 2, 0), "y": (2, 0, 1), "z": (0, 1, 2)}[axis]
    R = np.zeros(a.shape + (3, 3))
    R[..., k, k] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_zxy(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Degrees ``(..., 3)`` in channel order (Z, X, Y) with ``R = Rz @ Rx @ Ry``."""
    # R[2,1] = sin x; the other two come from the row/column that keep cos x as a factor.
    x = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    z = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    y = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    return np.degrees(np.stack([z, x, y], axis=-1))


def fk(R: NDArray[np.float64], offsets: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Global rotations and positions ``(n, J, 3[, 3])`` with the root at the origin."""
    G = np.empty_like(R)
    P = np.zeros(R.shape[:2] + (3,))
    G[:, 0] = R[:, 0]
    for j in range(1, R.shape[1]):
        pj = PARENTS[j]
        G[:, j] = G[:, pj] @ R[:, j]
        P[:, j] = P[:, pj] + G[:, pj] @ offsets[j]
    return G, P


def zxy_matrices(E: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Rz @ Rx @ Ry`` for angles ``(..., 3)`` in degrees, channel order (Z, X, Y)."""
    return rot("z", E[..., 0]) @ rot("x", E[..., 1]) @ rot("y", E[..., 2])
