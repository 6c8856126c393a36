"""Resampling of joint positions onto the fixed analysis time grid.

Every clip, whatever its capture rate (BVH ``Frame Time``, 120 Hz optical capture,
jittery live streams), is linearly interpolated onto the grid ``t0 + k / rate_hz``
(``t0`` = first sample time, all ``k >= 0`` whose grid time is ``<= `` the last sample
time) before features are computed, so that velocities and motion words mean the same
thing at every source rate. A grid point depends only on the two samples bracketing it
(the last before it and the first at or after it), and the form ``(1 - w) p_a + w p_b``
is exact at both ends, which is what lets
:class:`motionwords.daemon.engine.stream_features.StreamFeaturizer` reproduce the offline grid
bit for bit from chunks. Features themselves live in
``features.py``; nothing here knows about joints or skeletons.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ANALYSIS_RATE_HZ", "frame_times", "resample"]

#: The canonical analysis rate: features, words and windows are all counted at 30 Hz.
ANALYSIS_RATE_HZ: float = 30.0


def check_rate(value: float, name: str = "rate_hz") -> float:
    """Return ``value`` as a float, or raise ValueError unless it is finite and > 0."""
    try:
        rate = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite number > 0; got {value!r}") from exc
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"{name} must be finite and > 0; got {value!r}")
    return rate


def frame_times(n_frames: int, frame_time_s: float) -> NDArray[np.float64]:
    """Sample times of a uniformly sampled clip (BVH ``Frame Time``), starting at 0.

    Parameters
    ----------
    n_frames : int
        Number of frames, ``>= 0``.
    frame_time_s : float
        Seconds between two frames, finite and ``> 0``.

    Returns
    -------
    times_s : float64 (n_frames,), seconds
        ``k * frame_time_s`` for ``k = 0 .. n_frames - 1``.

    Raises
    ------
    ValueError
        If ``n_frames`` is negative or ``frame_time_s`` is not a positive finite number.

    Examples
    --------
    >>> frame_times(3, 0.5).tolist()
    [0.0, 0.5, 1.0]
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 0:
        raise ValueError(f"n_frames must be an integer >= 0; got {n_frames!r}")
    step = float(frame_time_s)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"frame_time_s must be finite and > 0 s; got {frame_time_s!r}")
    return np.arange(int(n_frames), dtype=np.float64) * step


def resample(
    positions: ArrayLike, times_s: ArrayLike, rate_hz: float = ANALYSIS_RATE_HZ
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Linearly interpolate joint positions onto the grid ``t0 + k / rate_hz``.

    Grid time ``g_k = t0 + k / rate_hz`` (``t0 = times_s[0]``) exists for every
    ``k >= 0`` with ``g_k <= times_s[-1]``. With ``b`` the first sample whose time is
    ``>= g_k`` and ``a = b - 1``, ``w = (g_k - t_a) / (t_b - t_a)`` and the grid
    position is ``(1 - w) * p_a + w * p_b`` (exactly ``p_b`` when ``g_k == t_b``;
    ``p_0`` at ``k = 0``). There is no extrapolation and no gap rule.

    Parameters
    ----------
    positions : float (n_frames, n_joints, 3), any length unit
        Joint positions; any real dtype, converted to float64 once.
    times_s : float (n_frames,), seconds
        Sample times, finite and strictly increasing.
    rate_hz : float, default ANALYSIS_RATE_HZ
        Grid rate in hertz, ``> 0``.

    Returns
    -------
    grid_positions : float64 (n_grid, n_joints, 3), same unit as ``positions``
    grid_times_s : float64 (n_grid,), seconds
        ``n_grid = 0`` when ``n_frames = 0``, else ``>= 1``.

    Raises
    ------
    ValueError
        On a wrong shape, non-finite values, times that do not increase, or a bad rate.

    Examples
    --------
    >>> p = np.array([[[0.0, 0.0, 0.0]], [[3.0, 0.0, 0.0]]])   # one joint, 2 samples
    >>> grid, t = resample(p, [0.0, 0.1], rate_hz=30.0)
    >>> t.round(4).tolist(), grid[:, 0, 0].round(4).tolist()
    ([0.0, 0.0333, 0.0667, 0.1], [0.0, 1.0, 2.0, 3.0])
    """
    rate = check_rate(rate_hz)
    pos = check_positions(positions, n_joints=None, what="positions")
    times = check_times(times_s, pos.shape[0])
    if times.shape[0] > 1 and not bool(np.all(np.diff(times) > 0.0)):
        first = int(np.argmax(np.diff(times) <= 0.0)) + 1
        raise ValueError(
            f"times_s must be strictly increasing; times_s[{first}] = {times[first]!r} "
            f"follows {times[first - 1]!r}"
        )
    if times.shape[0] == 0:
        return pos.copy(), times.copy()
    t0 = float(times[0])
    grid_t = grid_times(t0, 0, grid_count(t0, float(times[-1]), rate), rate)
    return interpolate(pos, times, grid_t), grid_t


def check_positions(positions: ArrayLike, n_joints: int | None, what: str) -> NDArray[np.float64]:
    """Validate ``(n_frames, n_joints, 3)`` real finite positions; return them as float64."""
    arr = np.asarray(positions)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{what} must hold real numbers; got dtype {arr.dtype}")
    want = "(n_frames, n_joints, 3)" if n_joints is None else f"(n_frames, {n_joints}, 3)"
    if arr.ndim != 3 or arr.shape[2] != 3 or (n_joints is not None and arr.shape[1] != n_joints):
        raise ValueError(f"{what} must have shape {want}; got shape {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not bool(np.isfinite(arr).all()):
        frame = int(np.argmax(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)))
        raise ValueError(f"{what} must be finite; frame {frame} holds NaN or inf")
    return arr


def check_times(times_s: ArrayLike, n_frames: int) -> NDArray[np.float64]:
    """Validate ``(n_frames,)`` real finite times; return them as float64 (order unchecked)."""
    arr = np.asarray(times_s)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"times_s must hold real numbers of seconds; got dtype {arr.dtype}")
    if arr.shape != (n_frames,):
        raise ValueError(
            f"times_s must have shape ({n_frames},), one time per frame; got shape {arr.shape}"
        )
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not bool(np.isfinite(arr).all()):
        bad = int(np.argmax(~np.isfinite(arr)))
        raise ValueError(f"times_s must be finite; times_s[{bad}] = {arr[bad]!r}")
    return arr


#: Most steps grid_count moves its first estimate by. The product ``(t_last - t0) * rate``
#: is off by at most one grid step wherever a step is wider than the rounding of ``t0``;
#: needing more means the grid cannot be resolved at these times (e.g. ``t0 = 1e20``,
#: where ``t0 + 1 / 30 == t0``), which once meant a walk of millions of steps.
_MAX_GRID_CORRECTION = 4


def grid_count(t0: float, t_last: float, rate_hz: float) -> int:
    """Number of ``k >= 0`` with ``t0 + k / rate_hz <= t_last``, as evaluated in float64.

    Bounded work: raises ValueError when the times are too large for the grid to be
    resolved in float64 (a step of ``1 / rate_hz`` lost in the rounding of ``t0``).
    """
    if t_last < t0:
        return 0
    k = math.floor((t_last - t0) * rate_hz)
    # The product above can round across an integer; settle k on the very expression
    # grid_times evaluates, so offline and live paths agree on the last grid point.
    for _ in range(_MAX_GRID_CORRECTION + 1):
        if t0 + (k + 1) / rate_hz <= t_last:
            k += 1
        elif k > 0 and t0 + k / rate_hz > t_last:
            k -= 1
        else:
            return k + 1
    raise ValueError(f"times {t0!r} .. {t_last!r} s are too large for a {rate_hz:g} Hz grid in float64 "
                     "(one step is lost in their rounding)")


def grid_times(t0: float, k_start: int, k_stop: int, rate_hz: float) -> NDArray[np.float64]:
    """Grid times ``t0 + k / rate_hz`` for ``k_start <= k < k_stop``, float64 seconds."""
    return t0 + np.arange(k_start, k_stop, dtype=np.float64) / rate_hz


def interpolate(
    src_pos: NDArray[np.float64], src_t: NDArray[np.float64], grid_t: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Causal linear interpolation; assumes ``src_t`` increasing and ``grid_t`` inside it.

    Every grid time must satisfy ``src_t[0] <= g <= src_t[-1]``. The result for ``g``
    depends only on the two samples bracketing it, so a caller holding just the
    previous sample and the new ones gets the same bits as one holding the whole clip.
    """
    b = np.searchsorted(src_t, grid_t, side="left")
    a = np.maximum(b - 1, 0)
    t_a = src_t[a]
    span = src_t[b] - t_a
    has_span = span > 0.0
    w = np.where(has_span, (grid_t - t_a) / np.where(has_span, span, 1.0), 0.0)[:, None, None]
    # (1 - w) p_a + w p_b is exact at both ends (w = 0 and w = 1), unlike p_a + w (p_b - p_a).
    return (1.0 - w) * src_pos[a] + w * src_pos[b]
