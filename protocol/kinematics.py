"""Forward kinematics: BVH channel values -> world joint positions, vectorised over frames.

This module turns a :class:`~motionwords.protocol.bvh.Motion` into every joint's world
position in every frame, in file units and the file's own axes, with one batched step per
tree depth and never a per-frame loop; the index plan it builds from a skeleton's
structure is cached per rig. Reading and writing BVH text, and the :class:`Skeleton` and
:class:`Motion` containers, live in :mod:`motionwords.protocol.bvh`; mapping joint names
onto canonical joints and fixing the up axis live in :mod:`motionwords.protocol.rigs`.

Glossary: ``R`` a 3x3 rotation, ``G_j`` joint ``j``'s world rotation, ``L_j`` its local
rotation from its rotation channels, ``t_j`` its local translation, ``p_j`` its world
position. BVH convention: ``v_parent = R_ch1 R_ch2 R_ch3 v_local`` with the elementary
rotations in channel order (intrinsic), angles in degrees; then ``G_j = G_parent L_j`` and
``p_j = p_parent + G_parent t_j``. ``t_j`` is the OFFSET, with each component that has a
position channel replaced by that channel's value (BVH position channels are the local
translation, not an addition to the OFFSET). Inner joints (the root and every joint with
children) are numbered ``k``, leaves ``l``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.bvh import CHANNEL_NAMES, Motion, Skeleton
from motionwords.protocol.errors import BvhError

__all__ = ["forward_kinematics"]

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def forward_kinematics(motion: Motion) -> NDArray[np.float32]:
    """World position of every joint in every frame.

    Parameters
    ----------
    motion : Motion
        ``values`` float64 (n_frames, n_channels), rotations in degrees.

    Returns
    -------
    positions : float32 (n_frames, n_joints, 3)
        In file units and the file's own axes (up axis untouched), joints in file order.
        ``G_j = G_parent L_j``, ``p_j = p_parent + G_parent t_j`` (see the module
        docstring), one batched step per tree depth, never per frame. Computed in
        float32: off a float64 reference by at most ~3e-7 of the largest coordinate
        (a few float32 ulps) on the three shared data sets.

    Raises
    ------
    BvhError
        ``values`` is not (n_frames, skeleton.n_channels); the skeleton is inconsistent
        (``parents[j] >= j``, unknown channel name); or a position comes out NaN/inf
        (NaN/inf in ``values`` or ``offsets``, or beyond float32).

    Examples
    --------
    >>> sk = Skeleton(("a", "b"), np.array([-1, 0], np.int32),
    ...               np.array([[0.0, 0, 0], [1.0, 0, 0]]), (("Zrotation",), ()))
    >>> (forward_kinematics(Motion(sk, 1.0, np.array([[90.0]])))[0].round(6) + 0.0).tolist()
    [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    """
    sk = motion.skeleton
    values = np.asarray(motion.values)
    if values.ndim != 2 or values.shape[1] != sk.n_channels or not np.issubdtype(values.dtype, np.number):
        raise BvhError(f"values must be numbers of shape (n_frames, {sk.n_channels}), "
                       f"got {values.dtype} {values.shape}", path=motion.path)
    if np.shape(sk.offsets) != (sk.n_joints, 3):
        raise BvhError(f"offsets must be ({sk.n_joints}, 3), got {np.shape(sk.offsets)}", path=motion.path)
    try:
        plan = _fk_plan(tuple(map(tuple, sk.channels)), np.asarray(sk.parents, dtype=np.int64).tobytes())
    except ValueError as exc:
        raise BvhError(f"inconsistent skeleton: {exc}", path=motion.path) from None
    with np.errstate(invalid="ignore", over="ignore"):  # reported below, once
        positions = _forward_kinematics(plan, sk, values)
    if not np.isfinite(positions).all():
        raise BvhError("positions are not finite: values or offsets hold NaN/inf or exceed float32", path=motion.path)
    return positions


def _forward_kinematics(plan: _FkPlan, sk: Skeleton, values: NDArray[np.floating]) -> NDArray[np.float32]:
    n_frames = values.shape[0]
    if n_frames == 0:  # the (row, frame) reshapes below cannot infer a row count from 0
        return np.empty((0, sk.n_joints, 3), dtype=np.float32)
    # Layout: matrix entries first, then joints, frames last, so each depth level is one
    # einsum over contiguous (joints, frames) blocks (np.matmul on stacks of 3x3 makes
    # one BLAS call per matrix, ~4x slower). float32 throughout: numpy's float64 sin/cos
    # are scalar libm calls (~20x slower than its SIMD float32 ones) and float32 halves
    # the memory traffic; the result stays within a few float32 ulps of a float64 FK.
    vt = np.ascontiguousarray(values.T, dtype=np.float32)
    offsets = np.asarray(sk.offsets, dtype=np.float32).ravel()
    local = np.empty((4, 4, plan.n_inner, n_frames), dtype=np.float32)  # [[L_k, t_k], [0, 1]], inner joints
    leaf_t = np.empty((3, plan.n_leaves, n_frames), dtype=np.float32)  # t_l, leaves
    angle = np.empty((3, plan.n_inner, n_frames), dtype=np.float32)
    for array, fill in zip((local, leaf_t, angle), plan.fills):
        # One flat row index into a (row, frame) view: numpy's fastest scatter path.
        rows = array.reshape(-1, n_frames)
        rows[fill.from_column] = vt[fill.column]
        if fill.offset.size:
            rows[fill.from_offset] = offsets[fill.offset][:, None] if array is not angle else 0.0
    local[3, :3], local[3, 3] = 0.0, 1.0
    angle.reshape(-1, n_frames)[...] *= plan.angle_scale[:, None]
    trig = np.empty((3, 3, plan.n_inner, n_frames), dtype=np.float32)  # [sin, cos, -sin]
    np.sin(angle, out=trig[0])
    np.cos(angle, out=trig[1])
    np.negative(trig[0], out=trig[2])
    for members, targets in plan.groups:
        _euler_matrices(trig[:, :, members], local, targets)

    world = np.empty((3, 4, plan.n_inner, n_frames), dtype=np.float32)  # [G_k | p_k]
    world[:, :, 0] = local[:3, :, 0]
    for lo, hi, k_par in plan.levels:
        # [G_par | p_par] [[L, t], [0, 1]] = [G_par L | G_par t + p_par]. The gather
        # copies on purpose: einsum is fastest on contiguous operands.
        np.einsum("ikmn,kjmn->ijmn", world[:, :, k_par], local[:, :, lo:hi], out=world[:, :, lo:hi])
    # Leaves depend only on their (inner) parents: one step for all of them.
    w_par = world[:, :, plan.leaf_parent]
    leaf_p = np.einsum("ikmn,kmn->imn", w_par[:, :3], leaf_t)
    leaf_p += w_par[:, 3]
    out = np.empty((n_frames, sk.n_joints, 3), dtype=np.float32)
    out_t = out.transpose(2, 1, 0)  # (3, n_joints, n_frames) view
    out_t[:, plan.inner] = world[:, 3]
    out_t[:, plan.leaves] = leaf_p
    return out


def _euler_matrices(trig, out, targets) -> None:
    """Write the local rotations of one group of joints sharing a rotation order.

    ``trig`` : (3, 3, k, n) = (sin, cos, -sin) of the (sign-folded) angles of the
    channel slots. For the order (a, b, c) with P the permutation matrix ``P e_x = e_a,
    P e_y = e_b, P e_z = e_c``: ``R_a(α)R_b(β)R_c(γ) = P Rx(dα) Ry(dβ) Rz(dγ) Pᵀ`` with
    ``d = det P`` (an odd relabelling of the axes reverses the sense of rotation; ``d``
    is folded into the angles), so every order is the closed form of X-Y-Z::

        Rx Ry Rz = [[cb cc,              -cb sc,              sb    ],
                    [ca sc + sa sb cc,    ca cc - sa sb sc,  -sa cb ],
                    [sa sc - ca sb cc,    sa cc + ca sb sc,   ca cb ]]

    with entry ``[i, j]`` landing at ``[a_i, a_j]``; ``targets`` holds those indices.
    Rows 1-2, columns 0-1 are ``[ca, sa] ⊗ [sc, cc] - sb [-sa, ca] ⊗ [cc, -sc]``; the
    four 2-vectors are views of ``trig``, so a group costs ~10 numpy calls.
    """
    ca_sa, msa_ca = trig[1::-1, 0], trig[2:0:-1, 0]  # [ca, sa], [-sa, ca]
    sb, cb = trig[0, 1], trig[1, 1]
    sc_cc, cc_msc = trig[0:2, 2], trig[1:3, 2]  # [sc, cc], [cc, -sc]
    row0, m02, block, col2 = targets
    out[row0] = cb * cc_msc
    out[m02] = sb
    rows = ca_sa[:, None] * sc_cc[None]
    rows -= (sb * msa_ca)[:, None] * cc_msc[None]
    out[block] = rows
    out[col2] = cb * msa_ca


@functools.lru_cache(maxsize=64)
def _fk_plan(channels: tuple[tuple[str, ...], ...], parents_bytes: bytes) -> _FkPlan:
    # Keyed on the structure only (offsets differ per file): a library of one rig
    # builds its plan once.
    return _FkPlan(channels, np.frombuffer(parents_bytes, dtype=np.int64).tolist())


def _euler_targets(order: tuple[int, ...], members: list[int]) -> tuple:
    """``(members, targets)`` for :func:`_euler_matrices`: index tuples into ``local``."""
    a, b, c = order
    cols, rows = np.array([a, b]), np.array([b, c])
    members = sorted(members)
    if members == list(range(members[0], members[0] + len(members))):
        m = slice(members[0], members[0] + len(members))
        return m, ((a, cols, m), (a, c, m), (rows[:, None], cols[None, :], m), (rows, c, m))
    ids = np.asarray(members, dtype=np.intp)
    return ids, ((a, cols[:, None], ids[None, :]), (a, c, ids),
                 (rows[:, None, None], cols[None, :, None], ids[None, None, :]), (rows[:, None], c, ids[None, :]))


class _Fill(NamedTuple):
    """How to fill the rows of one 2-D (row, frame) view: from channels, or constants."""

    from_column: NDArray[np.intp]  # rows ...
    column: NDArray[np.intp]  # ... copied from these channel columns
    from_offset: NDArray[np.intp]  # rows ...
    offset: NDArray[np.intp]  # ... set to these entries of the raveled OFFSETs (angles: to 0)


class _FkPlan:
    """Index arrays for :func:`_forward_kinematics`, derived from the skeleton's structure.

    Inner joints (the root and every joint with children) are numbered ``k`` by depth,
    so each depth level is a slice ``lo:hi``; only they get rotation matrices, as a
    leaf's own rotation moves nothing that is output. Leaves are numbered ``l`` in
    file order. A joint with fewer than 3 rotation channels gets the missing axes
    appended as angle-0 "padding" slots, so every joint has one of the 6 orders.
    """

    def __init__(self, channels: tuple[tuple[str, ...], ...], parents: list[int]) -> None:
        n_joints = len(parents)
        if not n_joints or parents[0] != -1 or any(not 0 <= q < j for j, q in enumerate(parents) if j):
            raise ValueError(f"need parents[0] == -1 and 0 <= parents[j] < j, got {parents}")
        if len(channels) != n_joints:
            raise ValueError(f"{len(channels)} channel lists for {n_joints} joints")
        unknown = {c for chans in channels for c in chans} - set(CHANNEL_NAMES.values())
        if unknown:
            raise ValueError(f"unknown channel names {sorted(unknown)}")
        is_inner = [j == 0 for j in range(n_joints)]
        depth = [0] * n_joints
        for j in range(1, n_joints):
            is_inner[parents[j]] = True
            depth[j] = depth[parents[j]] + 1
        inner = sorted((j for j in range(n_joints) if is_inner[j]), key=lambda j: (depth[j], j))
        leaves = [j for j in range(n_joints) if not is_inner[j]]
        slot = {old: k for k, old in enumerate(inner)} | {old: i for i, old in enumerate(leaves)}
        index = functools.partial(np.asarray, dtype=np.intp)
        self.n_inner, self.n_leaves = len(inner), len(leaves)
        self.inner, self.leaves = index(inner), index(leaves)  # file index of each k, each l
        self.leaf_parent = index([slot[parents[old]] for old in leaves])

        n_inner = len(inner)
        fills, orders = _fill_rows(channels, slot, is_inner, n_inner, len(leaves))
        self.fills = [_Fill(*map(index, fill)) for fill in fills]
        self.angle_scale = np.full(3 * n_inner, np.pi / 180.0, dtype=np.float32)
        self.groups = []
        for order, members in orders.items():
            # det of the permutation matrix: +1 for cyclic shifts of (x, y, z), -1 otherwise.
            if order not in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
                self.angle_scale[[s * n_inner + k for s in range(3) for k in members]] *= -1.0
            self.groups.append(_euler_targets(order, members))

        self.levels = []
        lo = 1
        while lo < len(inner):
            hi = lo
            while hi < len(inner) and depth[inner[hi]] == depth[inner[lo]]:
                hi += 1
            self.levels.append((lo, hi, index([slot[parents[old]] for old in inner[lo:hi]])))
            lo = hi


def _fill_rows(channels: tuple[tuple[str, ...], ...], slot: dict[int, int], is_inner: list[bool], n_inner: int,
               n_leaves: int) -> tuple[list[tuple[list[int], ...]], dict[tuple[int, ...], list[int]]]:
    """Row lists of :class:`_Fill` for local, leaf_t and angle, and the inner joints of each rotation order."""
    first_column = np.cumsum([0] + [len(c) for c in channels]).tolist()
    # Rows of local (3, 4, n_inner) [translation column 3], leaf_t (3, n_leaves), angle (3, n_inner).
    fills: list[tuple[list[int], ...]] = [([], [], [], []) for _ in range(3)]
    orders: dict[tuple[int, ...], list[int]] = {}
    for old, chans in enumerate(channels):
        k = slot[old]
        columns = {name: first_column[old] + c for c, name in enumerate(chans)}
        for axis, name in enumerate(("Xposition", "Yposition", "Zposition")):
            row = (axis * 4 + 3) * n_inner + k if is_inner[old] else axis * n_leaves + k
            fill = fills[0 if is_inner[old] else 1]
            if name in columns:
                fill[0].append(row)
                fill[1].append(columns[name])
            else:
                fill[2].append(row)
                fill[3].append(3 * old + axis)
        if is_inner[old]:
            rotations = [name for name in chans if name.endswith("rotation")]
            axes = [_AXIS[name[0]] for name in rotations]
            for s, name in enumerate(rotations):
                fills[2][0].append(s * n_inner + k)
                fills[2][1].append(columns[name])
            for s in range(len(axes), 3):  # padding slots: angle 0
                fills[2][2].append(s * n_inner + k)
                fills[2][3].append(0)
            orders.setdefault(tuple(axes + [a for a in range(3) if a not in axes]), []).append(k)
    return fills, orders
