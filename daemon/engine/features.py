"""Relational pose features, their velocities and root motion: canonical positions -> 41-D rows.

Zhang (2008, "Content-based motion retrieval using vector space model", MIT thesis)
clusters 19 real-valued relational features plus their first derivatives into motion
words; his features are a real-valued subset of the relational features of Mueller,
Roeder & Clausen (2005): hands and feet against body planes, distances, limb bends.
Zhang's Table 3.2 itself was not available to us, so :data:`FEATURES` is our own table
of 19 in that spirit, each entry stating its formula. Notation: ``p_j`` is joint ``j``;
``e_u = +Y``; ``e_r`` is the unit horizontal projection of ``p_r_hip - p_l_hip`` (if
shorter than ``1e-6 s``: of the shoulders, else the spine's horizontal direction turned
right, else world +X); ``e_f = e_u x e_r``, which is forward in a right-handed world (a
body whose right is -X faces +Z; mirrored data flips every ``front`` sign); ``s``, the
body size, is the mean humerus length ``h = (|p_l_shoulder - p_l_elbow| +
|p_r_shoulder - p_r_elbow|) / 2`` of the same frame -- unless ``h <= 1e-6 e``, ``e`` being
the largest joint distance from the root, for rigs without a usable humerus: then
``s = e`` (or 1 when every joint coincides). Lengths are in body units (multiples
of ``s``) and angles in radians, so every feature is invariant to translation, rotation
about Y and uniform scale; being per frame and stateless, live and offline agree.
Velocities are backward differences on the grid of
:mod:`~motionwords.daemon.engine.resample`; so are the three root-motion columns after
them (:data:`ROOT_MOTION_NAMES`: the root's horizontal step in the body's own forward and
right axes, per second, in body units, and the heading's turn rate), which carry what the
pose alone cannot: walking forward, sideways or backward, and turning. This module holds
the table, the constants and the batch (offline) functions; their live, incremental twin
:class:`~motionwords.daemon.engine.stream_features.StreamFeaturizer` lives in
``stream_features.py``; words, windows and sockets live elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.resample import (
    ANALYSIS_RATE_HZ,
    check_positions,
    check_rate,
    frame_times,
    resample,
)
from motionwords.protocol.rigs import CANONICAL_JOINTS

__all__ = [
    "ANALYSIS_RATE_HZ",
    "FEATURES",
    "FEATURE_NAMES",
    "FeatureSpec",
    "N_FEATURES",
    "N_POSE_FEATURES",
    "N_ROOT_FEATURES",
    "ROOT_MOTION_NAMES",
    "S_ROOT",
    "column_weights",
    "frame_times",
    "pose_and_body",
    "pose_features",
    "relational_features",
    "resample",
    "root_motion",
]


@dataclass(frozen=True, slots=True)
class FeatureSpec:
    """One pose feature: ``kind`` says how ``joints`` combine (see :data:`FEATURES`).

    Kinds: ``front``/``right``/``left``/``above`` -- ``(p_a - p_b) . e`` / s with
    ``e = e_f, e_r, -e_r, e_u``; ``distance`` -- ``|p_a - p_b| / s``; ``bend`` -- angle
    between ``p_b - p_a`` and ``p_c - p_b`` (0 = straight); ``tilt`` -- angle between
    ``p_b - p_a`` and ``e_u``. Angles are ``atan2(|u x v|, u . v)`` in ``[0, pi]``.
    """

    name: str
    joints: tuple[str, ...]
    kind: str
    unit: str
    description: str


def _spec(name: str, kind: str, *joints: str) -> FeatureSpec:
    a, b = joints[0], joints[1]
    formula = {
        "front": f"(p_{a} - p_{b}) . e_f / s: {a} ahead of the frontal plane through {b}",
        "right": f"(p_{a} - p_{b}) . e_r / s: {a} out to the right of {b}",
        "left": f"(p_{a} - p_{b}) . (-e_r) / s: {a} out to the left of {b}",
        "above": f"(p_{a} - p_{b}) . e_u / s: {a} above the horizontal plane through {b}",
        "distance": f"|p_{a} - p_{b}| / s",
        "bend": f"angle(p_{b} - p_{a}, p_{joints[-1]} - p_{b}); 0 = straight",
        "tilt": f"angle(p_{b} - p_{a}, e_u); 0 = upright, pi/2 = horizontal",
    }[kind]
    unit = "rad" if kind in ("bend", "tilt") else "body"
    return FeatureSpec(name, tuple(joints), kind, unit, formula)


#: The 19 pose features, in column order (velocities follow in the same order).
FEATURES: tuple[FeatureSpec, ...] = (
    _spec("r_hand_front", "front", "r_wrist", "root"),
    _spec("l_hand_front", "front", "l_wrist", "root"),
    _spec("r_foot_front", "front", "r_ankle", "root"),
    _spec("l_foot_front", "front", "l_ankle", "root"),
    _spec("r_hand_side", "right", "r_wrist", "root"),
    _spec("l_hand_side", "left", "l_wrist", "root"),
    _spec("r_hand_up", "above", "r_wrist", "neck"),
    _spec("l_hand_up", "above", "l_wrist", "neck"),
    _spec("r_foot_up", "above", "r_ankle", "root"),
    _spec("l_foot_up", "above", "l_ankle", "root"),
    _spec("r_hand_head", "distance", "r_wrist", "head"),
    _spec("l_hand_head", "distance", "l_wrist", "head"),
    _spec("hands_apart", "distance", "r_wrist", "l_wrist"),
    _spec("feet_apart", "distance", "r_ankle", "l_ankle"),
    _spec("r_elbow_bend", "bend", "r_shoulder", "r_elbow", "r_wrist"),
    _spec("l_elbow_bend", "bend", "l_shoulder", "l_elbow", "l_wrist"),
    _spec("r_knee_bend", "bend", "r_hip", "r_knee", "r_ankle"),
    _spec("l_knee_bend", "bend", "l_hip", "l_knee", "l_ankle"),
    _spec("torso_tilt", "tilt", "root", "neck"),
)

N_POSE_FEATURES: int = 19
#: Root motion, after the velocities. With ``r_i`` the root's horizontal position (x, z),
#: ``e_r``/``e_f`` and ``s`` of frame ``i`` (see the module doc) and ``dr = r_i - r_{i-1}``:
#: ``root_forward = (dr . e_f) / s * rate_hz`` and ``root_right = (dr . e_r) / s * rate_hz``
#: (body units per second), ``turn_left = atan2(e_r[i-1] x e_r[i] . e_u, e_r[i-1] . e_r[i])
#: * rate_hz`` (rad/s, positive when the body turns to its left). 0 at a segment's first frame.
ROOT_MOTION_NAMES: tuple[str, ...] = ("root_forward", "root_right", "turn_left")
N_ROOT_FEATURES: int = len(ROOT_MOTION_NAMES)
N_FEATURES: int = 2 * N_POSE_FEATURES + N_ROOT_FEATURES
#: 41 column names: the 19 pose names, ``d_<name>`` (per second) in the same order, then
#: :data:`ROOT_MOTION_NAMES`.
FEATURE_NAMES: tuple[str, ...] = (
    tuple(f.name for f in FEATURES) + tuple(f"d_{f.name}" for f in FEATURES) + ROOT_MOTION_NAMES
)
S_ROOT = slice(2 * N_POSE_FEATURES, N_FEATURES)
N_JOINTS: int = len(CANONICAL_JOINTS)

# Everything _pose_features needs is one gather of difference vectors p_A - p_B, laid
# out in blocks, because per-call numpy overhead, not arithmetic, dominates 1-frame
# pushes. Built from FEATURES so that the table is the single source of truth.
_J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
_PLANE_KINDS = ("front", "right", "left", "above")
_plane = [(c, f) for c, f in enumerate(FEATURES) if f.kind in _PLANE_KINDS]
_dist = [(c, f) for c, f in enumerate(FEATURES) if f.kind == "distance"]
_ang = [(c, f) for c, f in enumerate(FEATURES) if f.kind in ("bend", "tilt")]
_pairs: list[tuple[str, str]] = (
    [(f.joints[0], f.joints[1]) for _, f in _plane]
    + [(f.joints[0], f.joints[1]) for _, f in _dist]
    + [("l_shoulder", "l_elbow"), ("r_shoulder", "r_elbow")]
    + [(j, "root") for j in CANONICAL_JOINTS[1:]]
    + [("r_hip", "l_hip"), ("r_shoulder", "l_shoulder"), ("neck", "root")]
    + [(f.joints[1], f.joints[0]) for _, f in _ang]
    + [(f.joints[2], f.joints[1]) if f.kind == "bend" else ("root", "root") for _, f in _ang]
)
_N_PAIRS = len(_pairs)
_IAB = np.array([_J[a] for a, _ in _pairs] + [_J[b] for _, b in _pairs], dtype=np.intp)
_n_p, _n_d, _n_a = len(_plane), len(_dist), len(_ang)
_S_PLANE = slice(0, _n_p)
_S_DIST = slice(_n_p, _n_p + _n_d)
_HUM = (_n_p + _n_d, _n_p + _n_d + 1)
_S_EXT = slice(_HUM[1] + 1, _HUM[1] + N_JOINTS)
_S_AXIS = slice(_S_EXT.stop, _S_EXT.stop + 3)
_S_U = slice(_S_AXIS.stop, _S_AXIS.stop + _n_a)
_S_V = slice(_S_U.stop, _S_U.stop + _n_a)
_n_front = sum(f.kind == "front" for _, f in _plane)
_n_side = sum(f.kind in ("right", "left") for _, f in _plane)
_S_FRONT = slice(0, _n_front)
_S_SIDE = slice(_n_front, _n_front + _n_side)
_S_ABOVE = slice(_n_front + _n_side, _n_p)
_SIDE_SIGN = np.array([1.0 if f.kind == "right" else -1.0 for _, f in _plane[_S_SIDE]])
# "tilt" measures against e_u: its V vector is p_root - p_root (zero) plus e_u, so
# V = gathered + _V_OFFSET and |V|^2 = gathered |V|^2 + _VSQ_OFFSET, both exactly.
_V_OFFSET = np.zeros((3, 1, _n_a))
_V_OFFSET[1, 0, [i for i, (_, f) in enumerate(_ang) if f.kind == "tilt"]] = 1.0
_VSQ_OFFSET = _V_OFFSET[1, 0].copy()
_REL_EPS = 1e-6  # relative length below which a humerus or right axis counts as absent

# The table is grouped front | right, left | above | distance | bend, tilt so that every
# block of output columns is a slice.
if not (
    len(FEATURES) == N_POSE_FEATURES == _n_p + _n_d + _n_a
    and [c for c, _ in _plane + _dist + _ang] == list(range(N_POSE_FEATURES))
    and [f.kind for _, f in _plane] == sorted((f.kind for _, f in _plane), key=_PLANE_KINDS.index)
    and _N_PAIRS == _S_V.stop
):
    raise RuntimeError("FEATURES must be grouped by kind, planes first")  # invariant


def column_weights(root_weight: float = 1.0) -> NDArray[np.float64]:
    """Vocabulary column weights for :data:`FEATURE_NAMES`: 1, and ``root_weight`` for root motion.

    k-means weighs a column by its spread; after z-scoring every column has spread 1, and
    this lets the three root-motion columns, which alone tell walking forward from walking
    backward or sideways, count ``root_weight`` times as much (see ``Vocabulary(weights=)``).

    Parameters
    ----------
    root_weight : float, default 1.0
        Finite and > 0.

    Returns
    -------
    float64 (41,)

    Examples
    --------
    >>> w = column_weights(4.0)
    >>> w.shape, float(w[0]), float(w[FEATURE_NAMES.index("turn_left")])
    ((41,), 1.0, 4.0)
    """
    weights = np.ones(N_FEATURES)
    weights[S_ROOT] = check_rate(root_weight, "root_weight")  # same rule: finite and > 0
    return weights


def pose_features(positions: ArrayLike) -> NDArray[np.float32]:
    """The 19 pose features of every frame (see :data:`FEATURES`).

    Parameters
    ----------
    positions : float (n_frames, 15, 3), Y-up, any length unit
        Canonical joint positions in the order of ``CANONICAL_JOINTS``; any real dtype.

    Returns
    -------
    float32 (n_frames, 19)
        Body units and radians; finite for every finite input, degenerate poses included.

    Raises
    ------
    ValueError
        If the shape is not ``(n_frames, 15, 3)`` or a value is not finite.

    Examples
    --------
    A T-pose whose right forearm points 0.3 forward from an elbow 0.3 from the shoulder:

    >>> p = np.array([[0, 1, 0], [0, 1.5, 0], [0, 1.7, 0],           # root neck head
    ...               [.1, 1, 0], [.1, .55, 0], [.1, .1, 0],         # left leg
    ...               [-.1, 1, 0], [-.1, .55, 0], [-.1, .1, 0],      # right leg
    ...               [.2, 1.5, 0], [.5, 1.5, 0], [.8, 1.5, 0],      # left arm
    ...               [-.2, 1.5, 0], [-.5, 1.5, 0], [-.5, 1.5, .3]])  # right arm
    >>> f = pose_features(p[None])
    >>> f.shape
    (1, 19)
    >>> [round(float(f[0, FEATURE_NAMES.index(n)]), 4) for n in ("r_hand_front", "r_elbow_bend")]
    [1.0, 1.5708]
    """
    return _pose_features(check_positions(positions, N_JOINTS, "positions")).astype(np.float32)


def relational_features(
    positions: ArrayLike, rate_hz: float = ANALYSIS_RATE_HZ
) -> NDArray[np.float32]:
    """Pose features, their backward-difference velocities and root motion, 41 columns.

    ``d_f[i] = (f[i] - f[i-1]) * rate_hz`` and ``d_f[0] = 0``: backward so that the live
    path, which only knows the past, computes the same values; the root-motion columns
    (:data:`ROOT_MOTION_NAMES`) are backward differences too and 0 at frame 0.

    Parameters
    ----------
    positions : float (n_frames, 15, 3), Y-up, any length unit
        Canonical positions already on a uniform grid (see :func:`resample`).
    rate_hz : float, default ANALYSIS_RATE_HZ
        Frame rate of ``positions`` in hertz.

    Returns
    -------
    float32 (n_frames, 41)
        Columns ``FEATURE_NAMES``: 19 pose features, 19 velocities per second, then
        forward and rightward root speed (body units/s) and turn rate (rad/s).

    Raises
    ------
    ValueError
        On a wrong shape, non-finite values or a rate that is not finite and > 0.
    """
    rate = check_rate(rate_hz)
    pose, body = pose_and_body(check_positions(positions, N_JOINTS, "positions"))
    out = np.zeros((pose.shape[0], N_FEATURES), dtype=np.float32)
    out[:, :N_POSE_FEATURES] = pose
    out[1:, N_POSE_FEATURES:S_ROOT.start] = (pose[1:] - pose[:-1]) * rate
    out[1:, S_ROOT] = root_motion(body[:-1], body[1:], rate)
    return out


def _pose_features(pos: NDArray[np.float64]) -> NDArray[np.float64]:
    """Float64 pose features; assumes ``pos`` is valid float64 ``(n, 15, 3)``."""
    return pose_and_body(pos)[0]


def root_motion(
    before: NDArray[np.float64], after: NDArray[np.float64], rate_hz: float | NDArray[np.float64]
) -> NDArray[np.float64]:
    """Root-motion columns from the body frames of consecutive grid frames, (n, 3).

    ``rate_hz``: one rate, or one per row ``(n,)`` (the live batch mixes streams).

    ``before``/``after`` are ``(n, 5)`` rows ``(root_x, root_z, r_x, r_z, s)`` from
    :func:`pose_and_body`; element-wise only, so live and offline give the same bits.
    """
    dx, dz = after[:, 0] - before[:, 0], after[:, 1] - before[:, 1]
    rx, rz, inv = after[:, 2], after[:, 3], rate_hz / after[:, 4]
    px, pz = before[:, 2], before[:, 3]
    out = np.empty((after.shape[0], N_ROOT_FEATURES))
    out[:, 0] = (dx * rz - dz * rx) * inv  # e_f = (r_z, 0, -r_x)
    out[:, 1] = (dx * rx + dz * rz) * inv
    # A turn by +a about +Y takes e_r = (1, 0) to (cos a, -sin a): sin a = p_z r_x - p_x r_z.
    out[:, 2] = np.arctan2(pz * rx - px * rz, px * rx + pz * rz) * rate_hz
    return out


def pose_and_body(pos: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Float64 pose features ``(n, 19)`` and body frames ``(n, 5)``; ``pos`` valid ``(n, 15, 3)``.

    A body frame row is ``(root_x, root_z, r_x, r_z, s)``: the root's horizontal position,
    the unit right axis and the body size, which :func:`root_motion` differences. Only
    element-wise operations touch a frame's values, so a frame gives the same bits alone
    or inside a batch (the live/offline equality depends on it).
    """
    # Component-major gather: x, y, z come out as contiguous (n, K) blocks.
    g = pos.transpose(2, 0, 1).take(_IAB, axis=2)
    d = g[..., :_N_PAIRS] - g[..., _N_PAIRS:]
    x, y, z = d
    sq = x * x + y * y + z * z
    length = np.sqrt(sq)
    humerus = 0.5 * (length[:, _HUM[0]] + length[:, _HUM[1]])
    extent = length[:, _S_EXT].max(axis=1)
    ok = humerus > _REL_EPS * extent
    # Python-level tests here and below only skip work: the general np.where keeps the
    # very same values where the normal case holds, so a frame's bits never depend on
    # the batch it came in.
    size = humerus if ok.all() else np.where(ok, humerus, np.where(extent > 0.0, extent, 1.0))
    inv = (1.0 / size)[:, None]

    # Right axis (x, z): hips, else shoulders, else the spine's horizontal direction taken
    # as forward and turned right (e_f x e_u = (-f_z, 0, f_x)); first longer than 1e-6 s.
    k = _S_AXIS.start
    rx, rz = x[:, k : k + 1], z[:, k : k + 1]
    rn = np.hypot(rx, rz)
    ok = rn > _REL_EPS * size[:, None]
    if not ok.all():
        rx, rz, rn = _fallback_axis(x, z, rx, rz, rn, ok, size)
    rx, rz = rx / rn, rz / rn

    xp, zp = x[:, _S_PLANE], z[:, _S_PLANE]
    front = xp[:, _S_FRONT] * rz - zp[:, _S_FRONT] * rx  # e_f = e_u x e_r = (r_z, 0, -r_x)
    side = (xp[:, _S_SIDE] * rx + zp[:, _S_SIDE] * rz) * _SIDE_SIGN
    above = y[:, _S_PLANE][:, _S_ABOVE]
    lengths = np.concatenate((front, side, above, length[:, _S_DIST]), axis=1) * inv

    # angle = atan2(|u x v|, u . v) with |u x v|^2 = |u|^2 |v|^2 - (u . v)^2 (Lagrange):
    # reuses the squared lengths; float64 cancellation costs ~1e-8 rad near 0 and pi.
    u, v = d[..., _S_U], d[..., _S_V] + _V_OFFSET
    dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    cross_sq = sq[:, _S_U] * (sq[:, _S_V] + _VSQ_OFFSET) - dot * dot
    angles = np.arctan2(np.sqrt(np.maximum(cross_sq, 0.0)), dot)
    body = np.concatenate((pos[:, 0, ::2], rx, rz, size[:, None]), axis=1)
    return np.concatenate((lengths, angles), axis=1), body


def _fallback_axis(
    x: NDArray[np.float64],
    z: NDArray[np.float64],
    rx: NDArray[np.float64],
    rz: NDArray[np.float64],
    rn: NDArray[np.float64],
    ok: NDArray[np.bool_],
    size: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Right axis for frames whose hips are vertically aligned (rare; see module doc)."""
    k = _S_AXIS.start
    sx, sz = x[:, k + 1 : k + 2], z[:, k + 1 : k + 2]
    fx, fz = -z[:, k + 2 : k + 3], x[:, k + 2 : k + 3]
    sn, fn = np.hypot(sx, sz), np.hypot(fx, fz)
    ok_s = sn > _REL_EPS * size[:, None]
    # A fully collapsed body has no right; world +X keeps the frame defined (its plane
    # features are all zero anyway).
    ok_f = fn > 0.0
    rx = np.where(ok, rx, np.where(ok_s, sx, np.where(ok_f, fx, 1.0)))
    rz = np.where(ok, rz, np.where(ok_s, sz, np.where(ok_f, fz, 0.0)))
    rn = np.where(ok, rn, np.where(ok_s, sn, np.where(ok_f, fn, 1.0)))
    return rx, rz, rn

