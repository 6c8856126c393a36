"""Joint-name maps from the common rig naming schemes to motionwords' canonical joints.

Here live the scheme tables (Bandai Namco, Reallusion CC, classic CMU, CMU/Mixamo,
Unity/VMC humanoid), :func:`map_joints` that picks the scheme covering a skeleton's
joint names (case-insensitive, namespace prefixes such as ``mixamorig:``,
``Character1_`` or ``Armature|`` ignored, explicit overrides winning), up-axis detection
and the rotation to Y-up. Units are left alone: features normalise by body size. BVH
parsing lives in :mod:`motionwords.protocol.bvh`, forward kinematics in :mod:`motionwords.protocol.kinematics`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import RigError

__all__ = [
    "CANONICAL_JOINTS",
    "SCHEMES",
    "UP_AXES",
    "RigMapping",
    "map_joints",
    "detect_up_axis",
    "to_y_up",
    "canonical_positions",
]

#: The 15 canonical joints, in the fixed order of every canonical position array
#: ``float32 (n_frames, 15, 3)``. ``root`` is the hips/pelvis joint.
CANONICAL_JOINTS: tuple[str, ...] = (
    "root",
    "neck",
    "head",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_hip",
    "r_knee",
    "r_ankle",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
)

#: Source joint name of each canonical joint (in :data:`CANONICAL_JOINTS` order), per
#: naming scheme. "shoulder" is the glenohumeral joint (start of the upper arm, never
#: the clavicle), "hip" the start of the thigh, "wrist" the hand joint, "ankle" the
#: foot joint. Tried in this order; the Unity names are also those of the project's
#: own demo rig and of VMC (``leftUpperArm``: matching ignores case).
SCHEMES: dict[str, tuple[str, ...]] = {
    # Bandai Namco motion dataset: Shoulder_L is the clavicle, UpperArm_L the shoulder.
    "bandai": (
        "Hips", "Neck", "Head",
        "UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
        "UpperArm_L", "LowerArm_L", "Hand_L", "UpperArm_R", "LowerArm_R", "Hand_R",
    ),
    # Reallusion Character Creator / iClone (CC_Base_Pelvis sits below CC_Base_Hip).
    "reallusion_cc": (
        "CC_Base_Hip", "CC_Base_NeckTwist01", "CC_Base_Head",
        "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot",
        "CC_Base_R_Thigh", "CC_Base_R_Calf", "CC_Base_R_Foot",
        "CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_L_Hand",
        "CC_Base_R_Upperarm", "CC_Base_R_Forearm", "CC_Base_R_Hand",
    ),
    # Classic CMU (ASF-derived): LeftShoulder follows LeftCollar, so it is the shoulder.
    "cmu_classic": (
        "Hips", "Neck", "Head",
        "LeftHip", "LeftKnee", "LeftAnkle", "RightHip", "RightKnee", "RightAnkle",
        "LeftShoulder", "LeftElbow", "LeftWrist", "RightShoulder", "RightElbow", "RightWrist",
    ),
    # CMU re-targets and Mixamo: LeftShoulder is the clavicle here, LeftArm the shoulder.
    "mixamo": (
        "Hips", "Neck", "Head",
        "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
        "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
    ),
    # Unity Mecanim humanoid bone names, VMC, and the project's demo rig.
    "unity_humanoid": (
        "Hips", "Neck", "Head",
        "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "RightUpperLeg", "RightLowerLeg", "RightFoot",
        "LeftUpperArm", "LeftLowerArm", "LeftHand", "RightUpperArm", "RightLowerArm", "RightHand",
    ),
}

#: Up-axis names accepted by :func:`to_y_up`, and for each the (source axis, sign) of
#: the output x, y, z: proper rotations (det +1) taking that axis to +Y.
UP_AXES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "y": ((0, 1), (1, 1), (2, 1)),  # identity
    "-y": ((0, 1), (1, -1), (2, -1)),  # 180 degrees about X
    "z": ((0, 1), (2, 1), (1, -1)),  # (x, y, z) -> (x, z, -y): -90 degrees about X
    "-z": ((0, 1), (2, -1), (1, 1)),  # (x, y, z) -> (x, -z, y): +90 degrees about X
    "x": ((1, -1), (0, 1), (2, 1)),  # (x, y, z) -> (-y, x, z): +90 degrees about Z
    "-x": ((1, 1), (0, -1), (2, 1)),  # (x, y, z) -> (y, -x, z): -90 degrees about Z
}

#: Per up axis: the source axis of each output component, and the output components negated.
_UP_SOURCE = {up: [axis for axis, _ in spec] for up, spec in UP_AXES.items()}
_UP_NEGATED = {up: tuple(k for k, (_, sign) in enumerate(spec) if sign < 0) for up, spec in UP_AXES.items()}

_HEAD, _L_ANKLE, _R_ANKLE = (CANONICAL_JOINTS.index(j) for j in ("head", "l_ankle", "r_ankle"))


@dataclass(frozen=True, slots=True, eq=False)
class RigMapping:
    """Where each canonical joint sits in a source skeleton.

    Attributes
    ----------
    scheme : str
        Name of the :data:`SCHEMES` entry used, ``"<scheme>+overrides"`` when overrides
        replaced some of it, or ``"overrides"`` when they supplied every joint.
    indices : int32 (15,)
        Index into the source joint list of each of :data:`CANONICAL_JOINTS`; read-only.
    joint_names : tuple of str, length 15
        The source joint names used, in canonical order.
    """

    scheme: str
    indices: NDArray[np.int32]
    joint_names: tuple[str, ...]


def _key(name: str) -> str:
    """Matching key: lower case, namespace (``mixamorig:``, ``Armature|``) dropped."""
    return re.split(r"[:|]", name)[-1].strip().lower()


def _name_index(names: Sequence[str]) -> tuple[dict[str, int], dict[str, int]]:
    """First index of each exact key, and of each key suffix after a ``_``/``.``/space.

    The suffixes catch prefixes joined by an underscore (``Character1_LeftArm``), which
    cannot be stripped blindly since underscores also sit inside names (``Hand_L``).
    """
    exact: dict[str, int] = {}
    suffix: dict[str, int] = {}
    for j, name in enumerate(names):
        key = _key(name)
        exact.setdefault(key, j)
        for cut in re.finditer(r"[_. ]", key):
            suffix.setdefault(key[cut.end() :], j)
    return exact, suffix


def map_joints(
    names: Sequence[str], overrides: Mapping[str, str] | None = None, path: str | None = None
) -> RigMapping:
    """Map a skeleton's joint names onto :data:`CANONICAL_JOINTS`.

    Every scheme of :data:`SCHEMES` is tried; the one finding the most canonical joints
    (exact-name hits breaking ties, then table order) is used. Overrides are applied on
    top and win.

    Parameters
    ----------
    names : sequence of str, length n_joints
        Source joint names in skeleton order (e.g. ``Skeleton.names``).
    overrides : mapping of str to str, optional
        Canonical joint name -> source joint name (exact, else case/namespace-insensitive).
    path : str, optional
        File or stream the skeleton came from, for error messages.

    Returns
    -------
    RigMapping

    Raises
    ------
    RigError
        An override names an unknown canonical joint or an absent source joint; two
        canonical joints land on one source joint; or no scheme plus overrides covers
        all 15 joints (``err.missing`` lists the canonical joints still missing for the
        best scheme).

    Examples
    --------
    >>> m = map_joints(["mixamorig:" + n for n in SCHEMES["mixamo"]])
    >>> m.scheme, m.indices[:3].tolist(), m.joint_names[9]
    ('mixamo', [0, 1, 2], 'mixamorig:LeftArm')
    """
    names = [str(n) for n in names]
    exact, suffix = _name_index(names)
    best_scheme, found = _best_scheme(exact, suffix)
    scheme = best_scheme
    if overrides:
        for canonical, source in overrides.items():
            if canonical not in CANONICAL_JOINTS:
                raise RigError(f"override for unknown canonical joint {canonical!r}; "
                               f"expected one of {', '.join(CANONICAL_JOINTS)}", path=path)
            found[CANONICAL_JOINTS.index(canonical)] = _find_override(names, exact, canonical, source, path)
        scheme = "overrides" if len(overrides) == len(CANONICAL_JOINTS) else f"{scheme}+overrides"
    if any(j is None for j in found):
        raise _missing_error(names, best_scheme, found, path)
    indices = np.asarray(found, dtype=np.int32)
    if np.unique(indices).size != indices.size:
        j = next(int(j) for j in indices if np.count_nonzero(indices == j) > 1)
        both = [c for c, i in zip(CANONICAL_JOINTS, indices) if i == j]
        raise RigError(f"canonical joints {', '.join(both)} all map to source joint {names[j]!r}", path=path)
    indices.flags.writeable = False
    return RigMapping(scheme=scheme, indices=indices, joint_names=tuple(names[j] for j in indices))


def _best_scheme(exact: dict[str, int], suffix: dict[str, int]) -> tuple[str, list[int | None]]:
    """The scheme finding the most canonical joints (exact hits, then table order, break ties)."""
    best: tuple[tuple[int, int], str, list[int | None]] | None = None
    for scheme, table in SCHEMES.items():
        found = [exact.get(w.lower(), suffix.get(w.lower())) for w in table]
        score = (sum(j is not None for j in found), sum(w.lower() in exact for w in table))
        if best is None or score > best[0]:
            best = (score, scheme, found)
    assert best is not None  # SCHEMES is not empty
    return best[1], best[2]


def _missing_error(names: list[str], scheme: str, found: list[int | None], path: str | None) -> RigError:
    missing = tuple(c for c, j in zip(CANONICAL_JOINTS, found) if j is None)
    wanted = ", ".join(f"{c}={w}" for c, w, j in zip(CANONICAL_JOINTS, SCHEMES[scheme], found) if j is None)
    shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
    return RigError(
        f"no joint naming scheme covers all {len(CANONICAL_JOINTS)} canonical joints; the closest, "
        f"{scheme!r}, lacks {', '.join(missing)} (looked for {wanted}) among {len(names)} joints "
        f"({shown}); pass overrides={{canonical: source joint}}",
        missing=missing,
        path=path,
    )


def _find_override(names: list[str], exact: dict[str, int], canonical: str, source: str, path: str | None) -> int:
    if source in names:
        return names.index(source)
    j = exact.get(_key(source))
    if j is None:
        raise RigError(f"override {canonical} -> {source!r} names no joint of the skeleton "
                       f"({len(names)} joints: {', '.join(names[:12])}{', ...' if len(names) > 12 else ''})",
                       missing=(canonical,), path=path)
    return j


def detect_up_axis(positions_canonical: NDArray[np.floating]) -> str:
    """The axis the body stands along: where head minus mid-ankle points on average.

    Parameters
    ----------
    positions_canonical : float (n_frames, 15, 3)
        Canonical joint positions in the source frame, any units.

    Returns
    -------
    str
        One of ``"x", "-x", "y", "-y", "z", "-z"``: the largest component (in absolute
        value) of ``mean over frames(head - (l_ankle + r_ankle) / 2)``, with its sign.

    Raises
    ------
    ValueError
        Wrong shape, no frames, NaN/inf, or head and ankles coincide on average.

    Examples
    --------
    >>> p = np.zeros((1, 15, 3)); p[0, 2] = (0.1, 0.2, 1.7)  # head high on Z
    >>> detect_up_axis(p)
    'z'
    """
    p = np.asarray(positions_canonical, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (len(CANONICAL_JOINTS), 3) or p.shape[0] == 0:
        raise ValueError(f"positions_canonical must be (n_frames >= 1, 15, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("positions_canonical holds NaN or infinity")
    mean_up = (p[:, _HEAD] - 0.5 * (p[:, _L_ANKLE] + p[:, _R_ANKLE])).mean(axis=0)
    axis = int(np.argmax(np.abs(mean_up)))
    if mean_up[axis] == 0.0:
        raise ValueError("head and ankles coincide on average: no up axis to detect")
    return ("" if mean_up[axis] > 0 else "-") + "xyz"[axis]


def to_y_up(positions: NDArray[np.floating], up: str) -> NDArray[np.floating]:
    """Rotate ``positions`` so that the axis ``up`` becomes +Y (right-handed stays right-handed).

    Parameters
    ----------
    positions : float (..., 3)
    up : str
        A key of :data:`UP_AXES`; e.g. ``"z"`` maps (x, y, z) to (x, z, -y).

    Returns
    -------
    float (..., 3)
        A new array of the same dtype; the components are only permuted and negated,
        so no rounding happens.

    Examples
    --------
    >>> to_y_up(np.array([[1.0, 2.0, 3.0]]), "z").tolist()
    [[1.0, 3.0, -2.0]]
    """
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    positions = np.asarray(positions)
    if positions.ndim == 0 or positions.shape[-1] != 3:
        raise ValueError(f"positions must have a last axis of 3, got shape {positions.shape}")
    return _to_y_up(positions, up)


def _to_y_up(positions: NDArray[np.floating], up: str) -> NDArray[np.floating]:
    """:func:`to_y_up` without validation: ``up`` a key of :data:`UP_AXES`, last axis 3."""
    out = positions[..., _UP_SOURCE[up]]  # fancy indexing: already a copy
    for k in _UP_NEGATED[up]:
        np.negative(out[..., k], out=out[..., k])
    return out


def canonical_take(indices: NDArray[np.integer], up: str) -> tuple[NDArray[np.intp], NDArray[np.float64] | None]:
    """One gather doing a joint selection and the rotation to Y-up, for a live stream's frames.

    For ``positions`` of shape ``(n_joints, 3)``, ``flat`` and ``signs`` returned here give
    ``positions.reshape(-1).take(flat).reshape(-1, 3) * signs`` (``signs`` skipped when None,
    every sign being +1) equal, bit for bit, to ``to_y_up(positions[indices], up)``: both
    only pick components and flip signs. Assumes ``up`` is a key of :data:`UP_AXES` and the
    indices are valid joint rows (a :class:`RigMapping`'s).

    Returns
    -------
    flat : intp (3 * len(indices),)
        Index into the flattened ``(n_joints * 3,)`` positions, in canonical-joint-major order.
    signs : float64 (len(indices), 3) or None
        +1 or -1 per output component; None when all are +1 (the Y-up case).
    """
    source = np.asarray(_UP_SOURCE[up], dtype=np.intp)
    flat = (np.asarray(indices, dtype=np.intp)[:, None] * 3 + source[None, :]).reshape(-1)
    if not _UP_NEGATED[up]:
        return flat, None
    signs = np.ones((len(indices), 3))
    signs[:, list(_UP_NEGATED[up])] = -1.0
    return flat, signs


def canonical_positions(
    positions: NDArray[np.floating], mapping: RigMapping, up: str | None = None
) -> NDArray[np.float32]:
    """Select the canonical joints of ``positions`` and turn them Y-up.

    Parameters
    ----------
    positions : float (n_frames, n_joints, 3)
        World positions of the source skeleton (e.g. from ``forward_kinematics``), any units.
    mapping : RigMapping
        From :func:`map_joints` on the same skeleton.
    up : str, optional
        The source up axis (a key of :data:`UP_AXES`). ``None`` detects it from these
        frames with :func:`detect_up_axis`; a live stream should detect once and pass it.

    Returns
    -------
    float32 (n_frames, 15, 3)
        Canonical joints in :data:`CANONICAL_JOINTS` order, Y-up, source units.
    """
    positions = np.asarray(positions)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be (n_frames, n_joints, 3), got shape {positions.shape}")
    if mapping.indices.shape != (len(CANONICAL_JOINTS),) or int(mapping.indices.max()) >= positions.shape[1]:
        raise ValueError(f"mapping indexes joint {int(mapping.indices.max())} but positions have "
                         f"{positions.shape[1]} joints: it was made for another skeleton")
    selected = positions[:, mapping.indices].astype(np.float32, copy=False)
    return to_y_up(selected, detect_up_axis(selected) if up is None else up)
