"""The live, incremental twin of the offline feature pipeline: :class:`StreamFeaturizer`.

A stream's frames arrive in chunks of any size, at any (jittery) rate; the featurizer
keeps just enough state (last source frame, next grid index, last pose row and body
frame) to return, per push, exactly the 41-D rows that
``relational_features(resample(positions, times_s)[0])`` gives for the grid points that
became known, plus the two live-only rules (out-of-order frames dropped, long gaps
restart the grid). For the live path a push comes in two halves: :meth:`StreamFeaturizer.advance`
resamples a frame into a :class:`GridStep` (grid poses, no rows yet), and :func:`finish_many`
makes the rows of many featurizers' steps in one numpy batch (the fixed cost of one call
dominates a single row). The feature code itself is ``features.py``'s, shared with offline.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.features import (
    N_FEATURES,
    N_JOINTS,
    N_POSE_FEATURES,
    S_ROOT,
    pose_and_body,
    root_motion,
)
from motionwords.daemon.engine.resample import (
    ANALYSIS_RATE_HZ,
    check_positions,
    check_rate,
    check_times,
    grid_count,
    grid_times,
    interpolate,
)

__all__ = ["StreamFeaturizer", "GridStep", "finish_many"]

_NO_ROWS = np.empty((0, N_FEATURES), dtype=np.float32)  # copied out: callers own what push returns


@dataclass(slots=True, eq=False)
class GridStep:
    """What one frame completed on a featurizer's grid, waiting for its feature rows.

    Attributes
    ----------
    featurizer : StreamFeaturizer
        The featurizer that made it; its steps must be finished in the order made.
    positions : float64 (n, 15, 3), n >= 1
        The new grid poses (canonical joints, Y-up).
    first : bool
        Whether the step opens a segment (its first row has no row before it).
    t_s : float
        Grid time of the last pose, seconds.
    """

    featurizer: StreamFeaturizer
    positions: NDArray[np.float64]
    first: bool
    t_s: float


class StreamFeaturizer:
    """Live twin of ``relational_features(resample(positions, times_s)[0])``.

    Frames arrive in chunks of any size (1 included); :meth:`push` returns exactly the
    41-D rows the offline pipeline gives for the grid points that became known, because
    it keeps the last source frame, the next grid index, the last pose row and body frame
    (root, right axis, size), and uses
    the same causal interpolation and element-wise feature code.

    Two live-only rules: a frame whose time is ``<=`` the last accepted time is ignored
    and counted in ``n_dropped_out_of_order``; a frame more than ``max_gap_s`` after the
    last accepted one starts a new segment (new grid at its time, velocity 0 again),
    counted in ``n_gap_restarts``. Without drops or gaps the output equals the offline
    rows; with gaps it equals the offline rows of each segment, concatenated.

    Parameters
    ----------
    rate_hz : float, default ANALYSIS_RATE_HZ
        Output grid rate in hertz.
    max_gap_s : float, default 1.0
        Largest time step, in seconds, still interpolated across.
    """

    def __init__(self, rate_hz: float = ANALYSIS_RATE_HZ, max_gap_s: float = 1.0) -> None:
        self.rate_hz = check_rate(rate_hz)
        self.max_gap_s = check_rate(max_gap_s, "max_gap_s")  # same rule: finite and > 0
        # Pose row (1, 19) and body frame (1, 5) of the last row made: the row before the
        # next one while its segment goes on. Never read for a segment's first row, so
        # reset() leaves them be (steps taken before it may still be finishing).
        self._last_pose: NDArray[np.float64] | None = None
        self._last_body: NDArray[np.float64] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next frame starts a new grid; counters go back to 0."""
        self.n_dropped_out_of_order = 0
        self.n_gap_restarts = 0
        self._last_pos: NDArray[np.float64] | None = None
        # The last frame, not yet turned into _last_pos (advance_lazy): (its data, the turning function).
        self._pending: tuple[Any, Callable[[Any], NDArray[np.float64]]] | None = None
        self._last_t = -np.inf
        self._t0 = 0.0
        self._next_k = 0
        # Time of grid point _next_k (t0 + k / rate, grid_count's very expression): a
        # frame before it completes no row, which advance decides without numpy.
        self._next_grid_t = -np.inf

    def push(self, positions: ArrayLike, times_s: ArrayLike) -> NDArray[np.float32]:
        """Feed frames; return the grid rows they complete.

        Parameters
        ----------
        positions : float (n_frames, 15, 3), Y-up, any length unit
            Canonical positions of the new frames.
        times_s : float (n_frames,), seconds
            Their capture times; out-of-order frames are dropped, not an error.

        Returns
        -------
        float32 (n_rows, 41)
            Rows for every grid time ``<=`` the latest accepted frame time not returned yet.

        Raises
        ------
        ValueError
            On a wrong shape or non-finite positions or times.
        """
        pos = check_positions(positions, N_JOINTS, "positions")
        times = check_times(times_s, pos.shape[0])
        if times.shape[0] == 1:
            # A copy: for float64 input pos may be the caller's buffer, which it may reuse.
            rows = self._push_frame(pos[0].copy(), float(times[0]))
            return _NO_ROWS.copy() if rows is None else rows
        return self._push(pos, times)

    def _push_frame(self, pos: NDArray[np.float64], t: float) -> NDArray[np.float32] | None:
        """:meth:`push` of one frame without validation; None when it completes no row.

        ``pos`` is float64 ``(15, 3)``, finite, and kept as the stream's last frame (the
        caller hands it over and must not change it); ``t`` a finite float, seconds. The
        live hot path: a frame between two grid points costs a few float comparisons.
        """
        step = self.advance(pos, t)
        return None if step is None else self.finish(step)

    def advance(self, pos: NDArray[np.float64], t: float) -> GridStep | None:
        """The first half of a one-frame push: resample, leave the feature rows for later.

        ``pos`` float64 ``(15, 3)``, finite, kept as the stream's last frame (the caller
        hands it over); ``t`` a finite float, seconds. Not validated: the live path's
        frames were checked when decoded. Moves the resampling state (last frame, grid)
        past the frame and returns the grid poses it completes, or None (most frames
        between two grid points: a few float comparisons). Their rows come from
        :meth:`finish` or, for several featurizers' steps at once, :func:`finish_many`.
        """
        if self._pending is not None:
            self._settle()
        t_prev = self._last_t
        if t <= t_prev:
            self.n_dropped_out_of_order += 1
            return None
        if t - t_prev > self.max_gap_s:
            self.n_gap_restarts += self._last_pos is not None
            return self._advance_segment(pos[None], np.array([t]), new_segment=True)
        p_prev = self._last_pos
        self._last_pos, self._last_t = pos, t
        if t < self._next_grid_t:
            return None
        if p_prev is None:
            raise RuntimeError("continued a segment that was never started")  # invariant
        k_stop = grid_count(self._t0, t, self.rate_hz)
        grid_t = grid_times(self._t0, self._next_k, k_stop, self.rate_hz)
        self._set_next_k(k_stop)
        # Every new grid time lies in (t_prev, t]: interpolate()'s formula, one bracket.
        w = ((grid_t - t_prev) / (t - t_prev))[:, None, None]
        return self._step((1.0 - w) * p_prev + w * pos, False)

    def advance_lazy(self, data: Any, t: float, pose: Callable[[Any], NDArray[np.float64]]) -> GridStep | None:
        """``advance(pose(data), t)``, calling ``pose`` only for the frames the grid reads.

        A frame between two grid points of a going segment only moves the clock: its pose
        is made when a later frame needs it as the frame before (at most once), so at 120 Hz
        onto a 30 Hz grid half of the frames never make theirs. ``pose`` must give the same
        array whenever it is called (``data`` read-only).
        """
        if t < self._next_grid_t and self._last_t < t and t - self._last_t <= self.max_gap_s:
            self._pending, self._last_t = (data, pose), t
            return None
        return self.advance(pose(data), t)

    def _settle(self) -> None:
        assert self._pending is not None
        data, pose = self._pending
        self._pending = None
        self._last_pos = pose(data)

    def rows_at(self, t: float) -> int:
        """Rows a frame at time ``t`` would complete, gaps and drops aside (a peek; nothing changes)."""
        if t < self._next_grid_t or t <= self._last_t:
            return 0
        if t - self._last_t > self.max_gap_s:
            return 1  # a new segment opens at t
        return grid_count(self._t0, t, self.rate_hz) - self._next_k

    def _push(self, pos: NDArray[np.float64], times: NDArray[np.float64]) -> NDArray[np.float32]:
        """:meth:`push` without validation: ``pos`` float64 (n, 15, 3), ``times`` float64 (n,)."""
        if self._pending is not None:
            self._settle()
        if times.shape[0] == 0:
            return _NO_ROWS.copy()
        # A frame is accepted iff it is later than everything before it (dropped frames
        # never raise the running maximum, so this equals "later than the last accepted").
        before = np.maximum.accumulate(np.concatenate(([self._last_t], times[:-1])))
        keep = times > before
        n_drop = int(times.shape[0] - np.count_nonzero(keep))
        if n_drop:
            self.n_dropped_out_of_order += n_drop
            pos, times = pos[keep], times[keep]
            if times.shape[0] == 0:
                return _NO_ROWS.copy()
        # A step larger than max_gap_s (or the very first frame: step = inf) opens a segment.
        starts = np.flatnonzero(np.diff(times, prepend=self._last_t) > self.max_gap_s)
        if starts.shape[0] == 0:
            return self._push_segment(pos, times, new_segment=False)
        self.n_gap_restarts += starts.shape[0] - (1 if self._last_pos is None else 0)
        bounds = [0, *starts.tolist(), times.shape[0]]
        parts = [
            self._push_segment(pos[lo:hi], times[lo:hi], new_segment=lo in bounds[1:-1])
            for lo, hi in zip(bounds[:-1], bounds[1:])
            if hi > lo
        ]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _set_next_k(self, k: int) -> None:
        self._next_k = k
        self._next_grid_t = self._t0 + k / self.rate_hz

    def _step(self, grid_pos: NDArray[np.float64], first: bool) -> GridStep:
        return GridStep(self, grid_pos, first, self._t0 + (self._next_k - 1) / self.rate_hz)

    def _push_segment(
        self, pos: NDArray[np.float64], times: NDArray[np.float64], new_segment: bool
    ) -> NDArray[np.float32]:
        step = self._advance_segment(pos, times, new_segment)
        return _NO_ROWS.copy() if step is None else self.finish(step)

    def _advance_segment(
        self, pos: NDArray[np.float64], times: NDArray[np.float64], new_segment: bool
    ) -> GridStep | None:
        t_prev, p_prev = self._last_t, self._last_pos
        if new_segment:
            self._t0 = float(times[0])
            self._set_next_k(0)
        # A copy: for float64 input pos may be the caller's buffer, which it may reuse.
        self._last_pos, self._last_t = pos[-1].copy(), float(times[-1])
        k_stop = grid_count(self._t0, self._last_t, self.rate_hz)
        if k_stop <= self._next_k:
            return None
        grid_t = grid_times(self._t0, self._next_k, k_stop, self.rate_hz)
        self._set_next_k(k_stop)
        if new_segment:
            grid_pos = interpolate(pos, times, grid_t)
        elif p_prev is None:
            raise RuntimeError("continued a segment that was never started")  # invariant
        elif times.shape[0] == 1:
            # Every new grid time lies in (t_prev, t]: interpolate()'s formula, one bracket.
            w = ((grid_t - t_prev) / (self._last_t - t_prev))[:, None, None]
            grid_pos = (1.0 - w) * p_prev + w * pos[0]
        else:
            src_pos = np.concatenate((p_prev[None], pos))
            grid_pos = interpolate(src_pos, np.concatenate(([t_prev], times)), grid_t)
        return self._step(grid_pos, new_segment)

    def finish(self, step: GridStep) -> NDArray[np.float32]:
        """The 41-D rows, float32 ``(n, 41)``, of a step this featurizer made (in order)."""
        grid_pos, first = step.positions, step.first
        pose, body = pose_and_body(grid_pos)
        if first:
            last, last_body = pose[:1], body[:1]
        else:
            assert self._last_pose is not None and self._last_body is not None  # set by the step before
            last, last_body = self._last_pose, self._last_body
        prev = last if pose.shape[0] == 1 else np.concatenate((last, pose[:-1]))
        prev_body = last_body if body.shape[0] == 1 else np.concatenate((last_body, body[:-1]))
        # Kept as (1, width) rows, ready to stand in for "the row before" next time.
        self._last_pose, self._last_body = pose[-1:], body[-1:]
        out = np.empty((pose.shape[0], N_FEATURES), dtype=np.float32)
        out[:, :N_POSE_FEATURES] = pose
        # (f - f) * rate is exactly 0 for the first row of a segment, as offline.
        out[:, N_POSE_FEATURES:S_ROOT.start] = (pose - prev) * self.rate_hz
        out[:, S_ROOT] = root_motion(prev_body, body, self.rate_hz)
        if first:
            # Offline sets row 0's root motion to 0; here it is a frame against itself,
            # which is 0 too (atan2(0, 1) = 0), but say so explicitly rather than rely on it.
            out[0, S_ROOT] = 0.0
        return out


def finish_many(steps: Sequence[GridStep]) -> list[NDArray[np.float32]]:
    """``[step.featurizer.finish(step) for step in steps]``, as one batch.

    The steps (in order per featurizer, any number of featurizers interleaved) share one
    :func:`~motionwords.daemon.engine.features.pose_and_body` call and one pass of the
    velocity and root-motion arithmetic, whose fixed numpy overhead dominates a single
    row. Every operation is element-wise per row (the previous row of each is gathered by
    index), so each row gets the bits :meth:`StreamFeaturizer.finish` would give it.
    Returns one (views of one) float32 array per step.
    """
    if len(steps) == 1:
        return [steps[0].featurizer.finish(steps[0])]
    pose, body = pose_and_body(np.concatenate([step.positions for step in steps]))
    n_rows = pose.shape[0]
    # prev[r]: the row before row r, as an index into pose followed by the seeds (the last
    # row of each continuing featurizer before this batch); a segment's first row is its own.
    prev = np.empty(n_rows, dtype=np.intp)
    rate = np.empty(n_rows)
    firsts: list[int] = []
    seeds: list[StreamFeaturizer] = []
    last_row: dict[StreamFeaturizer, int] = {}
    bounds: list[tuple[int, int]] = []
    r = 0
    for step in steps:
        f, first = step.featurizer, step.first
        k = step.positions.shape[0]
        if first:
            prev[r] = r
            firsts.append(r)
        elif f in last_row:
            prev[r] = last_row[f]
        else:
            prev[r] = n_rows + len(seeds)
            seeds.append(f)
        prev[r + 1 : r + k] = np.arange(r, r + k - 1)
        rate[r : r + k] = f.rate_hz
        last_row[f] = r + k - 1
        bounds.append((r, r + k))
        r += k
    if seeds:
        all_pose = np.concatenate([pose, *(f._last_pose for f in seeds)])
        all_body = np.concatenate([body, *(f._last_body for f in seeds)])
    else:
        all_pose, all_body = pose, body
    out = np.empty((n_rows, N_FEATURES), dtype=np.float32)
    out[:, :N_POSE_FEATURES] = pose
    out[:, N_POSE_FEATURES:S_ROOT.start] = (pose - all_pose[prev]) * rate[:, None]
    out[:, S_ROOT] = root_motion(all_body[prev], body, rate)
    out[firsts, S_ROOT] = 0.0  # as finish says: explicit rather than atan2(0, 1)
    for f, j in last_row.items():
        f._last_pose, f._last_body = pose[j : j + 1], body[j : j + 1]
    return [out[lo:hi] for lo, hi in bounds]
