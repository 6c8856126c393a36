"""Root motion averaged over the last moment: the drift and turn that a gait's sway hides.

The three root-motion columns (:data:`~motionwords.daemon.engine.features.ROOT_MOTION_NAMES`)
are per-frame backward differences. In a walk the pelvis sways and yaws with every stride, so
within one of bandai1's walks a frame's sideways speed swings with a standard deviation of
about 1 body unit/s and its turn rate 0.6 rad/s, around means that tell the walks apart by
less than that: walk-left drifts at -1.5, a walking turn (a quarter turn in 4 s) turns at 0.4
rad/s. ``build.root_smooth_s`` replaces each root-motion value by its mean over the last
``n = round(root_smooth_s * rate_hz)`` frames of its segment (frame ``i`` averages frames
``max(1, i - n + 1) .. i``; frame 0, whose root motion is 0 by definition, stays 0 and is not
counted). Over 0.5 s the in-walk spread falls to 0.66 (sideways) and 0.36 rad/s (turn), over
1 s (a stride) to 0.25 and 0.12, while the means stay. Only the root columns change; the 38
limb columns stay per frame.

Causal, so the live window gets it too: :class:`RootSmoother` keeps the last ``n - 1`` raw
values of a stream's segment, and a batch of any size gives every row the very bits the whole
clip at once gives it (each row is the same float64 sum, oldest first, zero-padded before the
segment, over the same float32 inputs). ``n <= 1`` leaves the rows as they are.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.features import N_FEATURES, N_ROOT_FEATURES, S_ROOT

__all__ = ["MAX_ROOT_SMOOTH_S", "RootSmoother", "smooth_frames", "smooth_root_motion"]

#: Largest ``build.root_smooth_s`` (seconds).
MAX_ROOT_SMOOTH_S: float = 5.0


def smooth_frames(smooth_s: float, rate_hz: float) -> int:
    """Frames averaged: ``round(smooth_s * rate_hz)``, at least 1 (1 = no smoothing).

    >>> smooth_frames(0.5, 30.0), smooth_frames(0.0, 30.0)
    (15, 1)
    """
    return max(1, round(float(smooth_s) * float(rate_hz)))


class RootSmoother:
    """Causal mean of the root-motion columns over the last ``n_frames`` of a segment.

    Parameters
    ----------
    n_frames : int
        Frames averaged, >= 1 (1 returns the rows unchanged).

    Examples
    --------
    >>> rows = np.zeros((4, N_FEATURES), np.float32)
    >>> rows[1:, S_ROOT.start] = [1.0, 3.0, 5.0]
    >>> RootSmoother(2).apply(rows, first=True)[:, S_ROOT.start].tolist()
    [0.0, 1.0, 2.0, 4.0]
    """

    def __init__(self, n_frames: int) -> None:
        if int(n_frames) != n_frames or n_frames < 1:
            raise ValueError(f"RootSmoother n_frames must be an integer >= 1; got {n_frames!r}")
        self.n_frames = int(n_frames)
        self.reset()

    def reset(self) -> None:
        """Start a new segment: the next row is its frame 0."""
        self._history = np.zeros((self.n_frames - 1, N_ROOT_FEATURES))
        self._seen = 0

    def apply(self, rows: NDArray[np.float32], first: bool) -> NDArray[np.float32]:
        """The next rows of the segment with their root columns averaged (a new array).

        Parameters
        ----------
        rows : float32 (m, 41)
            Consecutive feature rows of one stream; ``first``: ``rows[0]`` starts a segment.
        """
        if first:
            self.reset()
        if self.n_frames == 1 or rows.shape[0] == 0:
            self._seen += rows.shape[0]
            return rows
        if rows.ndim != 2 or rows.shape[1] != N_FEATURES:
            raise ValueError(f"rows must be (m, {N_FEATURES}); got {rows.shape}")
        m, n = rows.shape[0], self.n_frames
        ext = np.concatenate((self._history, rows[:, S_ROOT].astype(np.float64)))
        if self._seen == 0:
            ext[n - 1] = 0.0  # a segment's frame 0 has no root motion (it is 0 already)
        total = np.zeros((m, N_ROOT_FEATURES))
        for k in range(n):  # oldest first, whatever the batch: the same sum for every row
            total += ext[k : k + m]
        index = self._seen + np.arange(m)
        out = total / np.maximum(np.minimum(index, n), 1)[:, None]
        self._history = ext[m:].copy()
        self._seen += m
        smoothed = rows.copy()
        smoothed[:, S_ROOT] = out
        return smoothed


def smooth_root_motion(features: NDArray[np.float32], n_frames: int) -> NDArray[np.float32]:
    """A whole segment's feature rows, float32 (n, 41), root columns averaged (see the module doc).

    ``n_frames`` from :func:`smooth_frames`; 1 returns ``features`` itself.
    """
    return RootSmoother(n_frames).apply(features, first=True)
