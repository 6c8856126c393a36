"""The order re-ranker's DTW kernels in numpy: one query against many candidates, all at once.

:func:`banded_dtw` is the offline kernel (``OrderReranker.costs`` without dtaidistance): the
Sakoe-Chiba band of each pair is stored as a strip of ``B`` cells per query frame (``B`` the
widest band of the candidates, a few cells at 5 Hz), so each of the query's ``n`` rows is one
numpy pass over a (candidates, ``B``) array, whatever the candidates' lengths, and the frame
costs are computed only inside the band. :func:`batch_dtw` is the general kernel over padded
(candidates, frames) rows: no band, or the subsequence DTW of the live window
(``order_live.py``). Both compute ``D[i, j] = |q_i - s_j|^2 + min(D[i-1, j-1], D[i-1, j],
D[i, j-1])`` as ``dtw.dtw_distance`` (whose result is ``sqrt`` of this), equal to rounding.
Nothing here knows the library; ``order.py`` owns the sequences.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.dtw import band_frames

__all__ = ["banded_dtw", "batch_dtw", "band_windows"]

#: A group's fixed cost per query frame in :func:`banded_dtw`, in strip cells: about four numpy
#: calls' overhead (~1.5 us each) at ~4 ns a cell.
_GROUP_CELLS = 1500


def band_windows(band: int | float | None, n: int, lengths: NDArray[np.intp]) -> NDArray[np.intp] | None:
    """``dtw.band_frames(band, n, m)`` for every ``m`` of ``lengths`` at once (None: no band).

    The same integers: a float share is ``max(1, round(band * max(n, m)))``, and numpy's
    ``rint`` rounds halves to even as Python's ``round`` does.
    """
    band_frames(band, n, n)  # validates, raises ValueError as the scalar rule does
    if band is None:
        return None
    if isinstance(band, (int, np.integer)):
        return np.full(lengths.shape, int(band), dtype=np.intp)
    return np.maximum(1, np.rint(float(band) * np.maximum(n, lengths))).astype(np.intp)


def banded_dtw(query: NDArray[np.float64], frames: NDArray[np.float64], starts: NDArray[np.intp],
               lengths: NDArray[np.intp], band: int | float | None) -> NDArray[np.float64]:
    """Summed squared-Euclidean cost of the best banded DTW path, one query against many candidates.

    Candidate ``c`` is ``frames[starts[c] : starts[c] + lengths[c]]``. Its band (``dtw.
    band_frames`` of the pair, as dtaidistance's ``window``) allows cell ``(i, j)`` when ``lo_c
    <= j - i <= hi_c``. Rows run along the shorter of the two sequences (DTW and the band are
    symmetric; a long query against short clips would otherwise pad every strip to the
    query's length), and the strip of row ``i`` holds ``j = i + lo_c + t`` for ``t`` in ``[0,
    B)``, so ``D[i-1, j-1]`` is the previous strip's cell ``t``, ``D[i-1, j]`` its cell ``t +
    1`` and ``D[i, j-1]`` this strip's cell ``t - 1``. A row is ``E[t] = c[i, t] + min(P[t],
    P[t+1])``, then the horizontal steps ``D[t] = S[t] + min_{u <= t}(E[u] - S[u])`` with ``S``
    the strip's prefix sum of costs (``np.minimum.accumulate``), as in :func:`batch_dtw`.

    Parameters
    ----------
    query : float64 (n, d)
    frames : float64 (n_frames, d)
        The candidates' frames (e.g. a whole library, clip after clip).
    starts, lengths : int (k,)
        First row in ``frames`` and frames (>= 1) of each candidate.
    band : int, float or None
        Sakoe-Chiba window (``dtw.band_frames``, per pair); None: none.

    Returns
    -------
    float64 (k,)
        ``dtw.dtw_distance(query, candidate, band) ** 2`` for each, to rounding.

    Examples
    --------
    >>> q = np.array([[0.0], [1.0], [2.0]])
    >>> f = np.array([[0.0], [1.0], [1.0], [2.0], [1.0], [3.0]])
    >>> banded_dtw(q, f, np.array([0, 4]), np.array([4, 2]), 1).round(3).tolist()
    [0.0, 2.0]
    """
    n = query.shape[0]
    lengths = np.asarray(lengths, dtype=np.intp)
    starts = np.asarray(starts, dtype=np.intp)
    w = band_windows(band, n, lengths)
    if w is None:  # every cell
        lo, hi = np.full(lengths.shape, -(n - 1), dtype=np.intp), lengths - 1
    else:  # the band's diagonals, j - i in [lo, hi]
        lo = -np.maximum(0, n - lengths) - w + 1
        hi = np.maximum(0, lengths - n) + w - 1
    # Rows along the shorter sequence: a swapped pair has i along the candidate, j along the
    # query, and j - i in [-hi, -lo]. Diagonals are clipped to the matrix.
    swap = lengths < n
    rows = np.where(swap, lengths, n)
    other = np.where(swap, n, lengths)
    lo, hi = np.where(swap, -hi, lo), np.where(swap, -lo, hi)
    lo, hi = np.maximum(lo, -(rows - 1)), np.minimum(hi, other - 1)
    full, offsets = _frame_costs(query, frames, starts, lengths)
    # Cell (i, t) in full, flat: row offset + j, column i, or swapped row offset + i, column
    # j; either way base + t step + i (n + 1).
    base = offsets * n + np.where(swap, lo, lo * n)
    step = np.where(swap, 1, n)
    return _strips(full.reshape(-1), n, rows, other, lo, hi, base, step)


def _frame_costs(query: NDArray[np.float64], frames: NDArray[np.float64], starts: NDArray[np.intp],
                 lengths: NDArray[np.intp]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """``|s_p - q_i|^2`` of the candidates' frames one after the other (no padding) against the
    query's, float64 (sum of lengths, n), one 2-D product; and where each candidate starts."""
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.intp)
    mine = frames[np.repeat(starts - offsets, lengths) + np.arange(int(lengths.sum()))]
    full = mine @ query.T
    full *= -2.0
    full += (query * query).sum(axis=1)[None, :]
    full += (mine * mine).sum(axis=1)[:, None]
    np.maximum(full, 0.0, out=full)
    return full, offsets


def _strip_groups(widths: NDArray[np.intp]) -> list[NDArray[np.intp]]:
    """Positions of ``widths`` in groups padded to their widest strip, cheapest overall.

    A group costs ``_GROUP_CELLS`` (numpy's per-call overhead, in cells) plus its cells
    (members x widest) per row: one long candidate among short ones gets a group of its own
    rather than widening every strip. Exact over the sorted widths (O(k^2), k is small).
    """
    order = np.argsort(widths, kind="stable")
    w = widths[order].tolist()
    k = len(w)
    best = [0.0] + [math.inf] * k  # best[e]: cheapest split of the first e
    cut = [0] * (k + 1)
    for end in range(1, k + 1):
        for begin in range(end):
            c = best[begin] + _GROUP_CELLS + (end - begin) * w[end - 1]
            if c < best[end]:
                best[end], cut[end] = c, begin
    groups, end = [], k
    while end > 0:
        groups.append(order[cut[end]:end])
        end = cut[end]
    return groups[::-1]


def _strips(costs: NDArray[np.float64], n: int, rows: NDArray[np.intp], other: NDArray[np.intp],
            lo: NDArray[np.intp], hi: NDArray[np.intp], base: NDArray[np.intp], step: NDArray[np.intp]
            ) -> NDArray[np.float64]:
    """The DTW of :func:`banded_dtw` on strips: candidate ``c`` has ``rows[c]`` rows of ``other[c]``
    columns, diagonals ``lo..hi``, and cell ``(i, t)``'s cost at ``costs[base + t step + i (n + 1)]``.

    Layout: one flat row of cells per row ``i``, the groups of :func:`_strip_groups` one after
    the other, in a group each candidate's strip padded to the group's widest plus one cell
    that stays at inf (its ``P[t + 1]`` at the strip's end, and the wall between two
    candidates). Each step of a row is one numpy call over the flat row, except the running
    minimum: one call per group, on a (members, width) view.
    """
    width = hi - lo + 1
    groups = _strip_groups(width)
    order = np.concatenate(groups)
    padded = np.concatenate([np.full(g.shape[0], int(width[g].max()) + 1, dtype=np.intp) for g in groups])
    first_cell = np.concatenate(([0], np.cumsum(padded)[:-1]))  # of each candidate, in `order`
    n_cells, n_rows = int(padded.sum()), int(rows.max())
    cand = np.repeat(order, padded)  # candidate of each cell
    t = np.arange(n_cells) - np.repeat(first_cell, padded)
    rel = lo[cand] + t  # j - i of each cell
    # Cell (i, t) is in the matrix when 0 <= i + rel < other and i < rows: lower <= i < upper.
    lower = np.maximum(-rel, 0)
    upper = np.where(t < width[cand], np.minimum(other[cand] - rel, rows[cand]), 0)  # padding: never
    i = np.arange(n_rows)[:, None]
    allowed = (i >= lower) & (i < upper)  # (n_rows, cells)
    cost = np.take(costs, (base[cand] + t * step[cand]) + i * (n + 1), mode="clip")  # outside: masked
    cost *= allowed  # 0 outside the band, so that the prefix sums stay finite
    prefix = np.empty_like(cost)  # along each strip, never across two candidates
    spans, at = [], 0
    for g in groups:
        cells = g.shape[0] * (int(width[g].max()) + 1)
        spans.append((at, at + cells, g.shape[0]))
        prefix[:, at:at + cells] = np.cumsum(cost[:, at:at + cells].reshape(n_rows, g.shape[0], -1),
                                             axis=2).reshape(n_rows, -1)
        at += cells
    before = np.where(allowed, cost - prefix, np.inf)
    after = np.where(allowed, prefix, np.inf)
    end = first_cell + ((other - 1) - (rows - 1) - lo)[order]  # each candidate's last cell
    result = np.empty(order.shape[0])
    result[order] = _run_rows(before, after, spans, end, rows[order] - 1)
    return result


def _run_rows(before: NDArray[np.float64], after: NDArray[np.float64], spans: list[tuple[int, int, int]],
              end: NDArray[np.intp], last: NDArray[np.intp]) -> NDArray[np.float64]:
    """The row recursion of :func:`_strips`: ``end[c]`` of candidate ``c``'s row ``last[c]``."""
    n_rows, n_cells = before.shape
    row, spare = np.full(n_cells + 1, np.inf), np.full(n_cells + 1, np.inf)
    row[:n_cells] = after[0]  # D[0, j]: from (0, 0) rightwards
    # Per buffer: the views one row writes (a candidate's strip per line of a group's view).
    bufs = {id(buf): (buf[:n_cells], buf[1:], [buf[a:b].reshape(size, -1) for a, b, size in spans])
            for buf in (row, spare)}
    reads = {int(r): np.flatnonzero(last == r) for r in np.unique(last)}
    out = np.empty(last.shape[0])
    for r in range(n_rows):
        if r > 0:
            prev, prev_next, _ = bufs[id(row)]
            e, _, views = bufs[id(spare)]
            np.minimum(prev, prev_next, out=e)
            e += before[r]
            for v in views:
                np.minimum.accumulate(v, axis=1, out=v)
            e += after[r]
            spare, row = row, spare
        if r in reads:
            out[reads[r]] = row[end[reads[r]]]
    return out


def batch_dtw(query: NDArray[np.float64], seqs: NDArray[np.float64], lengths: NDArray[np.intp],
              band: int | float | None, subsequence: bool = False) -> NDArray[np.float64]:
    """Summed squared-Euclidean cost of the best DTW path of one query against many sequences.

    ``D[i, j] = |q_i - s_j|^2 + min(D[i-1, j-1], D[i-1, j], D[i, j-1])`` as ``dtw.dtw_distance``
    (whose result is ``sqrt`` of this; equal to rounding), for every candidate at once. Row
    ``i`` is one pass: ``E[j] = c[i, j] + min(D[i-1, j-1], D[i-1, j])``, and the horizontal
    steps ``D[i, j] = min(E[j], c[i, j] + D[i, j-1])`` unroll to
    ``S[j] + min_{k <= j}(E[k] - S[k])`` with ``S`` the row's prefix sum of costs, so
    ``np.minimum.accumulate`` does them.

    Parameters
    ----------
    query : float64 (n, d)
    seqs : float64 (k, m, d)
        Candidates padded to a common length ``m``; candidate ``c`` holds ``lengths[c]`` frames.
    lengths : int (k,)
        Frames of each candidate, in [1, m].
    band : int, float or None
        Sakoe-Chiba window (``dtw.band_frames``, per pair); ignored when ``subsequence``.
    subsequence : bool
        The query may match any stretch of a candidate: free start and end in the candidate
        (``D[-1, j] = 0`` for every ``j``; the result is ``min_j D[n-1, j]``).

    Returns
    -------
    float64 (k,)

    Examples
    --------
    >>> q = np.array([[0.0], [1.0], [2.0]])
    >>> s = np.array([[[0.0], [1.0], [1.0], [2.0]], [[1.0], [3.0], [0.0], [0.0]]])
    >>> batch_dtw(q, s, np.array([4, 2]), None).round(3).tolist()
    [0.0, 2.0]
    >>> batch_dtw(np.array([[1.0], [2.0]]), s, np.array([4, 2]), None, subsequence=True).tolist()
    [0.0, 1.0]
    """
    n, (k, m, _) = query.shape[0], seqs.shape
    cols = np.arange(m)
    valid = cols[None, :] < lengths[:, None]  # (k, m)
    w = None if subsequence else band_windows(band, n, lengths)
    if w is None:
        allowed = valid[:, None, :]  # (k, 1, m): every row alike
    else:
        low = -np.maximum(0, n - lengths)[:, None, None] - w[:, None, None]
        high = np.maximum(0, lengths - n)[:, None, None] + w[:, None, None]
        diff = cols[None, None, :] - np.arange(n)[None, :, None]
        allowed = (diff > low) & (diff < high) & valid[:, None, :]
    # One 2-D product (not k batched ones, whose BLAS threads contended for the cores: 20x
    # slower on a busy machine; einsum's own loop had the same p99 stalls).
    cost = (seqs.reshape(k * m, -1) @ query.T).reshape(k, m, n).transpose(0, 2, 1)
    cost *= -2.0
    cost += (query * query).sum(axis=1)[None, :, None]
    cost += (seqs * seqs).sum(axis=2)[:, None, :]
    np.maximum(cost, 0.0, out=cost)
    cost *= allowed  # 0 outside the band, so that the prefix sums stay finite
    prefix = np.cumsum(cost, axis=2)
    penalty = np.where(allowed, 0.0, np.inf)
    # Per row: E - S (inf outside the band) before the running minimum, S (+ inf outside) after.
    before = cost - prefix
    before += penalty
    after = prefix + penalty
    # Rows carry a border column 0 at inf, so D[i-1, j-1] of j = 0 needs no special case.
    row = np.full((k, m + 1), np.inf)
    row[:, 1:] = (cost[:, 0] + penalty[:, 0]) if subsequence else after[:, 0]  # D[0, j]
    spare = np.full((k, m + 1), np.inf)
    for i in range(1, n):
        e = spare[:, 1:]
        np.minimum(row[:, 1:], row[:, :-1], out=e)
        e += before[:, i]
        np.minimum.accumulate(e, axis=1, out=e)
        e += after[:, i]
        spare, row = row, spare
    last = row[:, 1:]
    if subsequence:
        return np.where(valid, last, np.inf).min(axis=1)
    return last[np.arange(k), lengths - 1]
