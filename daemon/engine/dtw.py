"""Dynamic time warping between feature sequences: the baseline motion words are measured against.

:func:`dtw_distance` is a pure numpy reference (one anti-diagonal of the cumulative cost
matrix per step, so every cell of a diagonal is computed at once) and :func:`dtw_matrix`
computes many distances with dtaidistance's C implementation (``dtaidistance.dtw_ndim``, the
optional ``dtw`` extra, imported lazily), falling back to the reference when it is missing.
Both compute the same number: the local cost of matching frame ``a[i]`` with ``b[j]`` is the
squared Euclidean distance ``||a[i] - b[j]||^2``, summed along the cheapest monotone path from
``(0, 0)`` to ``(n - 1, m - 1)`` (steps right, down, diagonal, no step penalty), and the
result is the square root of that sum, as dtaidistance returns it. Normalising by length for
ranking is the caller's choice (``clients/evaluate.py`` does). Scaling the features is the
caller's job too. The live daemon uses only :func:`band_frames` and :func:`fast_dtw_module`
(through ``order.py``, when ``[rerank] method = "order"``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["dtw_distance", "dtw_matrix", "band_frames", "has_fast_dtw", "fast_dtw_module"]

log = logging.getLogger(__name__)

#: Cost-matrix cells computed per chunk by the numpy reference (bounds its memory: the
#: broadcast difference of a chunk holds this many cells times the feature width).
_CHUNK_CELLS = 1 << 16


def band_frames(band: int | float | None, n_a: int, n_b: int) -> int | None:
    """The Sakoe-Chiba window, in frames, that ``band`` means for sequences of these lengths.

    Parameters
    ----------
    band : int, float or None
        ``None``: no band. An int ``w >= 1``: ``w`` frames. A float in ``(0, 1]``: that share
        of the longer sequence, ``max(1, round(band * max(n_a, n_b)))`` frames.
    n_a, n_b : int
        Frames of the two sequences, >= 1.

    Returns
    -------
    int or None
        The window ``w`` in dtaidistance's sense: cell ``(i, j)`` is allowed when
        ``-max(0, n_a - n_b) - w < j - i < max(0, n_b - n_a) + w``, a band of half-width
        ``w`` around both the start-aligned and the end-aligned diagonal, so the end cell is
        always reachable. ``w = 1`` with equal lengths is the Euclidean (lock-step) distance.
        ``None`` means unconstrained.

    Raises
    ------
    ValueError
        A bool, a non-positive int, a float outside ``(0, 1]``, or another type.

    Examples
    --------
    >>> band_frames(0.1, 200, 150), band_frames(5, 200, 150), band_frames(None, 3, 4)
    (20, 5, None)
    """
    if band is None:
        return None
    if isinstance(band, bool) or not isinstance(band, (int, float, np.integer, np.floating)):
        raise ValueError(f"band must be None, an int of frames or a float share in (0, 1]; got {band!r}")
    if isinstance(band, (int, np.integer)):
        if band < 1:
            raise ValueError(f"band as frames must be >= 1; got {band}")
        return int(band)
    if not (math.isfinite(band) and 0.0 < band <= 1.0):
        raise ValueError(f"band as a share of the longer sequence must be in (0, 1]; got {band!r}")
    return max(1, round(float(band) * max(n_a, n_b)))


def dtw_distance(a: ArrayLike, b: ArrayLike, band: int | float | None = None) -> float:
    """DTW distance between two feature sequences (numpy reference implementation).

    ``D[i, j] = ||a[i] - b[j]||^2 + min(D[i-1, j-1], D[i-1, j], D[i, j-1])`` with
    ``D[-1, -1] = 0`` and cells outside the band at infinity; the result is
    ``sqrt(D[n-1, m-1])``. The recursion is evaluated one anti-diagonal (``i + j = k``) at a
    time, since every cell of diagonal ``k`` depends only on diagonals ``k-1`` and ``k-2``.

    Parameters
    ----------
    a : float (n, d)
    b : float (m, d)
        Feature sequences, finite, the same width ``d``; frames along the first axis.
    band : int, float or None
        Sakoe-Chiba window (see :func:`band_frames`).

    Returns
    -------
    float
        ``sqrt`` of the summed squared-Euclidean cost along the best path; 0 for identical
        sequences. Equals ``dtaidistance.dtw_ndim.distance(a, b, window=w)``.

    Raises
    ------
    ValueError
        Malformed sequences (not 2-D, empty, different widths, non-finite) or a bad band.

    Examples
    --------
    >>> a = np.array([[0.0], [1.0], [2.0]])
    >>> b = np.array([[0.0], [1.0], [1.0], [2.0]])
    >>> dtw_distance(a, b)  # b repeats a frame; warping absorbs it at no cost
    0.0
    >>> round(dtw_distance(a, b, band=1), 3)  # w=1 still follows the diagonals 0 and +1
    0.0
    """
    x = _as_sequence(a, "a")
    y = _as_sequence(b, "b")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"a has {x.shape[1]} features per frame and b has {y.shape[1]}; they must match")
    return _dtw_distance(x, y, band_frames(band, x.shape[0], y.shape[0]))


def _dtw_distance(x: NDArray[np.float64], y: NDArray[np.float64], window: int | None) -> float:
    """:func:`dtw_distance` without validation: float64 2-D, same width, window resolved."""
    n, m = x.shape[0], y.shape[0]
    cost = _cost_matrix(x, y)
    if window is not None:
        diff = np.arange(m)[None, :] - np.arange(n)[:, None]
        outside = (diff <= -max(0, n - m) - window) | (diff >= max(0, m - n) + window)
        cost[outside] = np.inf
    # acc has a border row and column: acc[i + 1, j + 1] is D[i, j], acc[0, 0] = 0.
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for k in range(n + m - 1):
        i = np.arange(max(0, k - m + 1), min(n, k + 1))
        j = k - i
        best = np.minimum(np.minimum(acc[i, j], acc[i, j + 1]), acc[i + 1, j])
        acc[i + 1, j + 1] = cost[i, j] + best
    return math.sqrt(acc[n, m])


def _cost_matrix(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared Euclidean distance of every frame pair, float64 (n, m).

    Computed from the differences rather than ``|x|^2 + |y|^2 - 2 x.y`` so that identical
    frames cost exactly 0 (the expansion leaves rounding residue); in row chunks to bound
    the memory of the broadcast.
    """
    n, m = x.shape[0], y.shape[0]
    out = np.empty((n, m))
    rows = max(1, _CHUNK_CELLS // max(m, 1))
    for start in range(0, n, rows):
        diff = x[start:start + rows, None, :] - y[None, :, :]
        out[start:start + rows] = np.einsum("ijk,ijk->ij", diff, diff)
    return out


def has_fast_dtw() -> bool:
    """True when dtaidistance's compiled DTW can be used (the ``dtw`` extra is installed)."""
    return _fast_module() is not None


def dtw_matrix(
    seqs: Sequence[ArrayLike],
    band: int | float | None = None,
    *,
    others: Sequence[ArrayLike] | None = None,
    use_c: bool | None = None,
) -> NDArray[np.float64]:
    """DTW distances between every pair of sequences, with dtaidistance's C code when present.

    Parameters
    ----------
    seqs : sequence of float (n_i, d)
        Row sequences; all with the same width ``d``.
    band : int, float or None
        Sakoe-Chiba window, resolved per pair by :func:`band_frames` (a float share
        therefore follows each pair's own lengths).
    others : sequence of float (m_j, d) or None
        Column sequences. ``None`` compares ``seqs`` with themselves: only the upper
        triangle is computed (the distance is symmetric) and the diagonal is 0.
    use_c : bool or None
        ``True`` requires dtaidistance (``ImportError`` without it), ``False`` forces the
        numpy reference, ``None`` uses C when available and otherwise the reference with an
        INFO note (much slower: seconds per long pair).

    Returns
    -------
    float64 (len(seqs), len(others or seqs))
        ``out[i, j] = dtw_distance(seqs[i], others[j], band)``.

    Raises
    ------
    ValueError
        Empty list, malformed sequence, mismatched widths or a bad band.
    ImportError
        ``use_c=True`` without dtaidistance.
    """
    rows = [_as_sequence(s, f"seqs[{i}]") for i, s in enumerate(seqs)]
    cols = rows if others is None else [_as_sequence(s, f"others[{j}]") for j, s in enumerate(others)]
    if not rows or not cols:
        raise ValueError("dtw_matrix needs at least one sequence on each side")
    width = rows[0].shape[1]
    for name, group in (("seqs", rows), ("others", cols)):
        for i, s in enumerate(group):
            if s.shape[1] != width:
                raise ValueError(f"{name}[{i}] has {s.shape[1]} features per frame; seqs[0] has {width}")
    for s in (rows[0], cols[0]):
        band_frames(band, s.shape[0], s.shape[0])  # validate once, before any work
    fast = _fast_module() if use_c is not False else None
    if use_c and fast is None:
        raise ImportError("dtw_matrix(use_c=True) needs dtaidistance: pip install 'motionwords[dtw]'")
    if fast is None and use_c is None:
        _note_fallback()
    symmetric = others is None
    out = np.zeros((len(rows), len(cols)))
    for i, x in enumerate(rows):
        for j in range(i + 1 if symmetric else 0, len(cols)):
            y = cols[j]
            window = band_frames(band, x.shape[0], y.shape[0])
            if fast is not None:
                # use_pruning stays off: its Euclidean upper bound is only a bound for equal
                # lengths, and an early stop would change the distance rather than speed it.
                out[i, j] = fast.distance(x, y, window=window, use_c=True, use_pruning=False)
            else:
                out[i, j] = _dtw_distance(x, y, window)
    if symmetric:
        out = out + out.T
    return out


_fallback_noted = False


def _note_fallback() -> None:
    """Say once per process that DTW runs on the slow reference (callers loop over queries)."""
    global _fallback_noted
    if not _fallback_noted:
        _fallback_noted = True
        log.info("dtaidistance is not installed; DTW falls back to the numpy reference (slow)")


def fast_dtw_module():  # -> module | None
    """``dtaidistance.dtw_ndim`` (its ``distance_fast`` is the C DTW), or None without the ``dtw`` extra."""
    return _fast_module()


def _fast_module():  # -> module | None
    """``dtaidistance.dtw_ndim`` when importable with its C extension, else None."""
    try:
        from dtaidistance import (
            dtw_cc,  # noqa: F401  (the compiled part; absent in pure installs)
            dtw_ndim,  # lazy: an optional extra
        )
    except ImportError:
        return None
    return dtw_ndim


def _as_sequence(seq: ArrayLike, name: str) -> NDArray[np.float64]:
    """Validate one feature sequence; return it as C-contiguous float64 (n, d)."""
    x = np.asarray(seq)
    if x.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a numeric array; got dtype {x.dtype}")
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{name} must be 2-D (n_frames, n_features) with at least one frame; got shape {x.shape}")
    x = np.ascontiguousarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        raise ValueError(f"{name} holds non-finite values")
    return x
