"""Order-aware re-ranking of the vector-space model's top candidates by banded DTW.

A bag of motion words ignores the order of a motion's phases; dynamic time warping sees it.
:class:`DtwReranker` keeps every library clip's feature sequence, z-scored over the library's
frames (so every column weighs alike in the frame cost) and averaged over ``step`` frames, and
re-ranks the few candidates a cosine query returns: each gets the length-normalised banded DTW
cost ``dtw^2 / (n + m)`` between the query and the candidate (``dtw`` as in ``dtw.py``: square
root of the summed squared-Euclidean frame costs along the best path), and the candidates are
ordered by a fusion of their cosine and that cost. :func:`dtw_batch` computes one query
against many candidates in numpy alone (no dtaidistance), one anti-diagonal of all the cost
matrices at a time (:meth:`DtwReranker.costs` uses dtaidistance's C code instead when the
``dtw`` extra is installed; the two agree to rounding). The cosine scores themselves come from
``index.py``. This is the full-resolution reference (``[rerank] method = "dtw"``, offline
only, ~10x over the query budget); ``order.py`` holds the cheap re-ranker that ``motionwords
query`` and the live window use (``method = "order"``). Measured in ``tests/bench/
quality_order.py`` and ``cross_corpus.py``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.dtw import band_frames, dtw_matrix, has_fast_dtw

__all__ = ["FUSIONS", "DtwReranker", "decimate", "dtw_batch", "fuse"]

#: Accepted values of ``DtwReranker(fusion=...)`` and :func:`fuse`.
FUSIONS: tuple[str, ...] = ("rank", "minmax")

#: Floor of a column's standard deviation (as ``vocabulary.MIN_STD``).
_MIN_STD = 1e-3


def dtw_batch(query: ArrayLike, candidates: Sequence[ArrayLike], band: int | float | None = 0.1
              ) -> NDArray[np.float64]:
    """Banded DTW distance between one query and each candidate sequence.

    The same number as ``dtw.dtw_distance(query, c, band)`` for every candidate ``c`` (the
    frame cost is computed as ``|a|^2 + |b|^2 - 2 a.b``, floored at 0, so it may differ from
    it by float rounding). All cost matrices are padded to the longest candidate and the
    recursion ``D[i, j] = cost[i, j] + min(D[i-1, j-1], D[i-1, j], D[i, j-1])`` runs one
    anti-diagonal ``i + j = t`` at a time for every candidate at once, in a skewed layout
    where each diagonal is a contiguous row (no fancy indexing inside the loop).

    Parameters
    ----------
    query : float (n, d)
    candidates : sequence of float (m_k, d)
        Finite, at least one frame each, width ``d``.
    band : int, float or None
        Sakoe-Chiba window, resolved per pair by ``dtw.band_frames``.

    Returns
    -------
    float64 (n_candidates,)
        ``sqrt`` of each best path's summed cost.

    Examples
    --------
    >>> a = np.array([[0.0], [1.0], [2.0]])
    >>> dtw_batch(a, [a, np.array([[0.0], [1.0], [1.0], [2.0]]), np.array([[1.0], [3.0]])]).round(3).tolist()
    [0.0, 0.0, 1.414]
    """
    q = np.asarray(query, dtype=np.float64)
    cands = [np.asarray(c, dtype=np.float64) for c in candidates]
    if q.ndim != 2 or q.shape[0] < 1:
        raise ValueError(f"query must be 2-D (n_frames, n_features) with a frame; got shape {q.shape}")
    for k, c in enumerate(cands):
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] != q.shape[1]:
            raise ValueError(f"candidates[{k}] must be (m, {q.shape[1]}) with a frame; got shape {c.shape}")
    if not cands:
        return np.zeros(0)
    return _dtw_batch(q, cands, band)


def _dtw_batch(q: NDArray[np.float64], cands: list[NDArray[np.float64]], band: int | float | None
               ) -> NDArray[np.float64]:
    n, n_cands = q.shape[0], len(cands)
    lengths = np.array([c.shape[0] for c in cands])
    m = int(lengths.max())
    padded = np.zeros((n_cands, m, q.shape[1]))
    for k, c in enumerate(cands):
        padded[k, : c.shape[0]] = c
    # cost[k, i, j] = |q_i - c_kj|^2, +inf outside candidate k's band or past its end.
    cost = np.matmul(padded, q.T).transpose(0, 2, 1)
    cost *= -2.0
    cost += (q * q).sum(axis=1)[None, :, None]
    cost += (padded * padded).sum(axis=2)[:, None, :]
    np.maximum(cost, 0.0, out=cost)
    diff = (np.arange(m)[None, :] - np.arange(n)[:, None])[None]
    windows = [band_frames(band, n, mk) for mk in lengths.tolist()]
    outside = np.arange(m)[None, None, :] >= lengths[:, None, None]
    if band is not None:
        w = np.array(windows)[:, None, None]
        low = -np.maximum(0, n - lengths)[:, None, None] - w
        high = np.maximum(0, lengths - n)[:, None, None] + w
        outside = outside | (diff <= low) | (diff >= high)
    cost[np.broadcast_to(outside, cost.shape)] = np.inf
    # Skewed layout: row t holds the cells (i, t - i), i = 0 .. n - 1 (inf where j is out of range).
    n_diag = n + m - 1
    i_idx = np.arange(n)[None, :]
    j_idx = np.arange(n_diag)[:, None] - i_idx
    valid = (j_idx >= 0) & (j_idx < m)
    skew = np.full((n_cands, n_diag, n), np.inf)
    ii, tt = np.broadcast_to(i_idx, valid.shape)[valid], np.broadcast_to(np.arange(n_diag)[:, None], valid.shape)[valid]
    skew[:, tt, ii] = cost[:, ii, tt - ii]
    # acc[:, t + 1, i + 1] = D[i, t - i]; row 0 and column 0 are the border (inf).
    acc = np.full((n_cands, n_diag + 1, n + 1), np.inf)
    first = np.where(np.arange(n) == 0, 0.0, np.inf)[None, :]  # D[-1, -1] = 0 for cell (0, 0)
    for t in range(n_diag):
        lo, hi = max(0, t - m + 1), min(n, t + 1)
        # D[i-1, j-1] is on diagonal t-2 (acc row t-1, column i), D[i-1, j] on t-1 (acc row t,
        # column i), D[i, j-1] on t-1 (acc row t, column i+1).
        best = np.minimum(acc[:, t, lo:hi], acc[:, t, lo + 1:hi + 1])
        diag = acc[:, t - 1, lo:hi] if t >= 1 else first[:, lo:hi]
        np.minimum(best, diag, out=best)
        best += skew[:, t, lo:hi]
        acc[:, t + 1, lo + 1:hi + 1] = best
    # D[n-1, m_k-1] sits on diagonal n + m_k - 2, column n - 1.
    end = acc[np.arange(n_cands), n + lengths - 1, n]
    return np.sqrt(end)


def fuse(vsm_scores: ArrayLike, dtw_costs: ArrayLike, fusion: str = "rank", alpha: float = 0.5
         ) -> NDArray[np.intp]:
    """Order of candidates (best first) by a fusion of cosine and DTW cost.

    ``"rank"``: ``alpha * r_vsm + (1 - alpha) * r_dtw`` with ``r`` the 0-based rank in each
    list (cosine descending, cost ascending). ``"minmax"``: ``alpha * s_vsm + (1 - alpha) *
    s_dtw``, each min-max scaled to [0, 1] over the candidates (a constant list scales to 1),
    the cost reversed so that 1 is best. Ties keep the cosine order (candidates are given
    best cosine first).

    Parameters
    ----------
    vsm_scores : float (k,)
        Cosines, best first.
    dtw_costs : float (k,)
        Costs, lower is closer.
    fusion : {"rank", "minmax"}
    alpha : float in [0, 1]
        Weight of the cosine; 1 keeps the cosine order, 0 is the DTW order.

    Returns
    -------
    intp (k,)
        Positions into the candidate list, best first.

    Examples
    --------
    >>> fuse([0.9, 0.8, 0.7], [3.0, 1.0, 2.0], "rank", 0.5).tolist()
    [1, 0, 2]
    """
    s = np.asarray(vsm_scores, dtype=np.float64)
    d = np.asarray(dtw_costs, dtype=np.float64)
    if fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {FUSIONS}; got {fusion!r}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1]; got {alpha!r}")
    if s.shape != d.shape or s.ndim != 1:
        raise ValueError(f"scores and costs must be 1-D of one length; got {s.shape} and {d.shape}")
    if fusion == "rank":
        r_vsm = np.arange(s.shape[0], dtype=np.float64)
        r_dtw = np.empty(s.shape[0])
        r_dtw[np.argsort(d, kind="stable")] = np.arange(s.shape[0])
        key = alpha * r_vsm + (1.0 - alpha) * r_dtw
    else:
        key = -(alpha * _minmax(s) + (1.0 - alpha) * _minmax(-d))
    return np.argsort(key, kind="stable")


def _minmax(x: NDArray[np.float64]) -> NDArray[np.float64]:
    span = x.max() - x.min() if x.size else 0.0
    return np.ones_like(x) if span <= 0 else (x - x.min()) / span


class DtwReranker:
    """Re-rank a cosine ranking's top candidates by banded DTW on the clips' features.

    Parameters
    ----------
    n_candidates : int, default 10
        How many of the best cosine candidates are re-ranked (the rest keep their order).
    band : int, float or None, default 0.1
        Sakoe-Chiba window (``dtw.band_frames``) at the decimated rate.
    step : int, default 2
        Frames averaged into one before DTW (30 Hz -> 15 Hz); DTW costs O(n m) per pair.
        Used when ``length`` is None.
    columns : sequence of int or None, default None
        Feature columns compared (e.g. ``range(38)``: the limbs without root motion, which
        the cosine's root vocabulary already weighs); ``None``: every column.
    length : int or None, default None
        Resample every sequence (library clip, query, live window) to this many frames,
        each the mean of an equal share of the sequence (piecewise aggregate approximation),
        so that each DTW costs O(length^2) whatever the clips' durations; the band then
        applies to ``length``.
    fusion : {"rank", "minmax"}, default "rank"
        See :func:`fuse`.
    alpha : float, default 0.5
        Weight of the cosine in the fusion.

    Attributes
    ----------
    shift_, scale_ : float64 (n_features,)
        Per-column mean and standard deviation (floored at 1e-3) of the library's frames.
    sequences_ : list of float64 (m_i, n_features)
        Each library clip, scaled and decimated.
    """

    def __init__(self, n_candidates: int = 10, band: int | float | None = 0.1, step: int = 2,
                 fusion: str = "rank", alpha: float = 0.5, length: int | None = None,
                 columns: Sequence[int] | None = None) -> None:
        self.n_candidates = n_candidates
        self.band = band
        self.step = step
        self.length = length
        self.columns = columns
        self.fusion = fusion
        self.alpha = alpha

    def fit(self, clip_features: Sequence[ArrayLike]) -> DtwReranker:
        """Learn the scaling from the library's frames and keep every clip's sequence.

        Parameters
        ----------
        clip_features : sequence of float (n_frames_i, n_features)
            Library clips in index order (clip id = position).
        """
        self._check_params()
        cols = slice(None) if self.columns is None else list(self.columns)
        clips = [np.asarray(c, dtype=np.float64)[:, cols] for c in clip_features]
        if not clips or any(c.ndim != 2 or c.shape[0] < 1 or c.shape[1] != clips[0].shape[1] for c in clips):
            raise ValueError("clip_features must be non-empty 2-D arrays of one width")
        frames = np.concatenate(clips)
        self.shift_ = frames.mean(axis=0)
        self.scale_ = np.maximum(frames.std(axis=0), _MIN_STD)
        self.sequences_ = [self._prepare(c) for c in clips]
        return self

    def prepare(self, features: ArrayLike) -> NDArray[np.float64]:
        """Scale and shorten a feature sequence as the library's were: float64 (length or ceil(n / step), d)."""
        x = np.asarray(features, dtype=np.float64)
        return self._prepare(x if self.columns is None else x[:, list(self.columns)])

    def _prepare(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        x = (x - self.shift_) / self.scale_
        return decimate(x, self.step) if self.length is None else _aggregate(x, self.length)

    def costs(self, query: NDArray[np.float64], clips: Sequence[int]) -> NDArray[np.float64]:
        """``dtw^2 / (n + m)`` of a prepared query (:meth:`prepare`) against library clips."""
        seqs = [self.sequences_[c] for c in clips]
        # dtaidistance's C code when installed (the dtw extra), else the numpy batch: same number.
        dist = dtw_matrix([query], self.band, others=seqs, use_c=True)[0] if has_fast_dtw() \
            else _dtw_batch(query, seqs, self.band)
        return dist ** 2 / (query.shape[0] + np.array([s.shape[0] for s in seqs]))

    def rerank(self, query_features: ArrayLike, clips: ArrayLike, scores: ArrayLike
               ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Re-order the first ``n_candidates`` of a ranking (clips best first, their cosines).

        Returns the clips and scores in the new order; the scores stay the cosines (a
        consumer showing them sees what matched how well), only the order changes.
        """
        c = np.asarray(clips, dtype=np.int64)
        s = np.asarray(scores, dtype=np.float64)
        k = min(self.n_candidates, c.shape[0])
        if k < 2:
            return c, s
        order = fuse(s[:k], self.costs(self.prepare(query_features), c[:k].tolist()), self.fusion, self.alpha)
        return np.concatenate([c[:k][order], c[k:]]), np.concatenate([s[:k][order], s[k:]])

    def _check_params(self) -> None:
        for name in ("n_candidates", "step") + (("length",) if self.length is not None else ()):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"DtwReranker {name} must be an int >= 1; got {v!r}")
        band_frames(self.band, 1, 1)
        if self.fusion not in FUSIONS:
            raise ValueError(f"DtwReranker fusion must be one of {FUSIONS}; got {self.fusion!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"DtwReranker alpha must be in [0, 1]; got {self.alpha!r}")


def _aggregate(x: NDArray[np.float64], length: int) -> NDArray[np.float64]:
    """``length`` frames, frame ``b`` the mean of ``x`` over ``[b n / length, (b + 1) n / length)``.

    ``x`` is read as piecewise constant (frame ``i`` covers ``[i, i + 1)``), so a sequence
    shorter than ``length`` is stretched and a longer one averaged.
    """
    n = x.shape[0]
    integral = np.concatenate((np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)))
    edges = np.linspace(0.0, n, length + 1)
    whole = np.minimum(edges.astype(np.intp), n - 1)
    at_edges = integral[whole] + (edges - whole)[:, None] * x[whole]
    return np.diff(at_edges, axis=0) * (length / n)


def decimate(x: NDArray[np.float64], step: int) -> NDArray[np.float64]:
    """Mean of each run of ``step`` frames (the last run may be shorter)."""
    if step == 1:
        return np.ascontiguousarray(x)
    starts = np.arange(0, x.shape[0], step)
    sums = np.add.reduceat(x, starts, axis=0)
    return sums / np.diff(np.append(starts, x.shape[0]))[:, None]
