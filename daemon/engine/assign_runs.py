"""The fused word search's array passes: rows with a bias column, the nearest words of each block, their weights.

:class:`~motionwords.daemon.engine.assign.FusedKernel` maps frames to soft words in a few
passes: one matrix product per run of equal-sized blocks straight into that run's scores
(the bias folded in as one more column: :func:`augmented_rows`, :func:`bias_columns`), an
in-place search for the nearest ``n`` words of every block (:func:`nearest_ranks`), and
:func:`soft_weights`. Every value is the one the plain formulas give, bit for bit and tie for
tie; the tests compare them on random and real-shaped inputs.

Why a folded bias can give the same bits: OpenBLAS (SkylakeX kernel) computes most elements
of a double matrix product as one chain of fused multiply-adds over the shared axis, in
ascending order from 0. Round-to-nearest is symmetric under negation, so with ``-a`` such a
chain gives ``-(x . a)`` exactly, and a last column of 1s against ``bias`` ends it with
``fl(bias - x . a)``: the subtraction the plain formula makes after the product. Leading
columns of 0s add exact zeros, so a block's product may start at its first column. Not every
element is such a chain (this BLAS sums the last 1-4 columns of a product another way, and a
probe does not always see that: with few terms the two sums rarely differ), so the kernel folds
only when the plain product has whole panels of :data:`PANEL_WORDS` columns (432 words by
default), pads each folded product to whole panels too, and keeps a run's fold only if
:func:`folds_exactly` finds the plain bits on probe rows (other BLAS libraries may differ).
Numpy only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

__all__ = ["augmented_rows", "bias_columns", "folds_exactly", "smallest", "nearest_ranks", "soft_weights",
           "SEQUENTIAL_SUM_BELOW", "PROBE_ROWS", "PANEL_WORDS"]

#: ``numpy.sum`` over fewer than this many values along a row adds them one after the other
#: (from 8 on it sums pairwise): :func:`soft_weights` adds that few ranks itself, in that order.
SEQUENTIAL_SUM_BELOW = 8

#: Row counts :func:`folds_exactly` probes (a lone row, small and odd blocks of rows, many).
PROBE_ROWS = (1, 2, 3, 5, 8, 13, 31, 64, 130, 257)

#: BLAS computes a product's last few columns (and a one-column product) with other sums than
#: its full panels of columns: :func:`bias_columns` pads the words to a multiple of this, and
#: the kernel folds only when the plain product (every word of every block) has no partial panel.
PANEL_WORDS = 16


def bias_columns(a: NDArray[np.float64], bias: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[-a; bias]``, float64 (n_features + 1, n_padded), C-contiguous, read-only.

    The first ``n_words`` columns of ``augmented_rows(x) @`` it are ``bias - x @ a`` where the
    product's sums are chains (see the module doc and :func:`folds_exactly`); columns of 0s
    pad it to a multiple of :data:`PANEL_WORDS`, so that every word is in a full panel.
    """
    n_words = a.shape[1]
    out = np.zeros((a.shape[0] + 1, -(-n_words // PANEL_WORDS) * PANEL_WORDS))
    np.negative(a, out=out[:-1, :n_words])
    out[-1, :n_words] = bias
    out.flags.writeable = False
    return out


def folds_exactly(plain: Callable[[NDArray[np.float64]], NDArray[np.float64]], folded: NDArray[np.float64],
                  first: int, n_features: int) -> bool:
    """True when the folded product gives the plain scores' bits on every probe row (seeded, fixed).

    ``plain(x)`` returns the plain scores of the run's words for float64 rows ``x`` (n, n_features);
    ``folded`` is the run's :func:`bias_columns` from feature column ``first`` on. Rows of each
    count in :data:`PROBE_ROWS`, of several magnitudes: a product whose sums are not chains
    differs in the last bit on a good share of them.
    """
    rng = np.random.default_rng(0)
    for n in PROBE_ROWS:
        x = rng.normal(size=(n, n_features)) * rng.choice([0.1, 1.0, 10.0, 100.0], size=(n, 1))
        want = plain(x)
        if not np.array_equal((augmented_rows(x)[:, first:] @ folded)[:n, :want.shape[1]], want):
            return False
    return True


def augmented_rows(x: NDArray[np.number]) -> NDArray[np.float64]:
    """The rows as float64 with a last column of 1s, float64 (n, n_features + 1); a lone row comes twice.

    BLAS computes a single row with gemv, whose sums round differently from gemm's in the last
    bit: a lone row is therefore repeated (use the first row of the product), so a frame gets
    the same words alone (the live path), with a clip (the build) or with other streams' rows.
    ``x`` (n, n_features), any real dtype (converted exactly as ``astype(np.float64)`` does).
    """
    n, width = x.shape
    rows = np.empty((2 if n == 1 else n, width + 1))
    rows[:n, :width] = x
    if n == 1:
        rows[1, :width] = rows[0, :width]
    rows[:, width] = 1.0
    return rows


def smallest(scores: NDArray[np.float64], n_nearest: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The ``n_nearest`` smallest along the last axis, in order (score, then the lower column on ties).

    ``scores`` (n_rows, n_groups, n_columns) float64, ``1 <= n_nearest <= n_columns``, an
    array the caller no longer needs (searched in place, see :func:`nearest_ranks`). Returns
    the columns and their values, (n_rows, n_groups, n_nearest) each.
    """
    n_rows, n_groups, _ = scores.shape
    ids = np.empty((n_rows, n_groups, n_nearest), dtype=np.intp)
    values = np.empty((n_rows, n_groups, n_nearest))
    for j, (column, value) in enumerate(nearest_ranks(scores, n_nearest)):
        ids[:, :, j] = column
        values[:, :, j] = value
    return ids, values


def nearest_ranks(scores: NDArray[np.float64], n_nearest: int) -> Iterator[
        tuple[NDArray[np.intp], NDArray[np.float64]]]:
    """:func:`smallest` rank by rank: the column (n_rows, n_groups) and value of rank 0, 1, ... in turn.

    One argmin per rank, the found minimum then masked with +inf in place (``scores`` is
    overwritten; a strided view is copied first: argmin copies it at every call otherwise).
    For a few of a few hundred columns this is many times faster than ``argpartition`` plus
    a sort, and ties follow the same (score, id) order: argmin takes the first minimum.
    """
    work = np.ascontiguousarray(scores)
    n_rows, n_groups, n_columns = work.shape
    flat = work.reshape(-1)
    line_start = np.arange(0, n_rows * n_groups * n_columns, n_columns).reshape(n_rows, n_groups)
    for j in range(n_nearest):
        column = work.argmin(axis=2)
        at = line_start + column
        yield column, flat.take(at)
        if j + 1 < n_nearest:
            flat.put(at, np.inf)


def soft_weights(near_scores: NDArray[np.float64], width_tau: NDArray[np.float64],
                 block_weight: NDArray[np.float64], min_weight: float) -> NDArray[np.float32]:
    """The soft weights of the nearest words, float32 (n_rows, n_groups * n_nearest), group-major.

    ``near_scores`` (n_nearest, n_groups, n_rows): the scores ``s`` rank by rank, nearest first
    (:func:`nearest_ranks`' values); ``width_tau``, ``block_weight`` (n_groups, 1). Each weight
    is ``w_j = exp(-2 (s_j - s_0) / (width tau))``, 0 below ``min_weight``, then times
    ``block_weight / sum_j w_j``: the operations, order and rounding of those formulas over
    (n_rows, n_groups, n_nearest) arrays (numpy sums fewer than :data:`SEQUENTIAL_SUM_BELOW`
    values one after the other, and more pairwise along a row: both kept), laid out rank-major
    so that every pass runs over contiguous rows.
    """
    n_nearest, _, n_rows = near_scores.shape
    w = near_scores - near_scores[0]
    w *= -2.0
    w /= width_tau
    np.exp(w, out=w)
    np.putmask(w, w < min_weight, 0.0)
    if n_nearest < SEQUENTIAL_SUM_BELOW:
        total = w[0]
        for j in range(1, n_nearest):
            total = total + w[j]
    else:
        total = np.ascontiguousarray(w.transpose(2, 1, 0)).sum(axis=2).T
    w *= block_weight / total
    out = np.empty((n_rows, w.shape[1], n_nearest), dtype=np.float32)
    out[...] = w.transpose(2, 1, 0)
    return out.reshape(n_rows, w.shape[1] * n_nearest)
