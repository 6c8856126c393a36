"""Retrieval metrics for query by example: AP, MAP, P@k, precision-recall and error matrices.

Pure functions over rankings given as relevance flags or label lists, best first; they know
nothing of motion words, indexes or files (the protocols that produce the rankings live in
``evaluate.py``, the printed and plotted report in ``eval_report.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RECALL_LEVELS", "MISSING", "average_precision", "precision_at_k", "precision_recall",
    "interpolated_precision", "category_means", "mean_average_precision", "top_k_error_matrix",
]

#: The 11 standard recall levels of interpolated precision-recall curves.
RECALL_LEVELS = np.linspace(0.0, 1.0, 11)

#: Clip-meta value standing in for a clip that lacks the hold-out column.
MISSING = "(none)"


def _as_relevant(relevant: ArrayLike) -> NDArray[np.bool_]:
    rel = np.asarray(relevant)
    if rel.ndim != 1 or rel.dtype.kind not in "biu":
        raise ValueError(f"relevant must be a 1-D bool array in rank order; got {rel.dtype} {rel.shape}")
    return rel.astype(bool)


def _n_relevant(rel: NDArray[np.bool_], n_relevant: int | None) -> int:
    found = int(rel.sum())
    total = found if n_relevant is None else int(n_relevant)
    if total < found:
        raise ValueError(f"n_relevant={total} but the ranking already holds {found} relevant items")
    if total == 0:
        raise ValueError("no relevant items: precision and recall are undefined for this query")
    return total


def average_precision(relevant: ArrayLike, n_relevant: int | None = None) -> float:
    """Average precision of one ranking: ``sum_k P@k * rel_k / n_relevant``.

    Parameters
    ----------
    relevant : bool (n_ranked,)
        Whether each result, best first, is relevant.
    n_relevant : int or None
        Relevant items in the whole library; defaults to those in ``relevant`` (a full
        ranking). A truncated ranking passes the true count, so missed items weigh as 0.

    Raises
    ------
    ValueError
        Malformed input, or no relevant item at all (AP is undefined).

    Examples
    --------
    >>> round(average_precision([1, 0, 1, 0]), 4)  # (1/1 + 2/3) / 2
    0.8333
    >>> average_precision([1, 0], n_relevant=2)  # (1/1 + 0) / 2
    0.5
    """
    rel = _as_relevant(relevant)
    total = _n_relevant(rel, n_relevant)
    ranks = np.flatnonzero(rel) + 1
    return float((np.arange(1, ranks.shape[0] + 1) / ranks).sum() / total)


def precision_at_k(relevant: ArrayLike, k: int = 10) -> float:
    """Share of the first ``k`` results that are relevant (a ranking shorter than ``k`` still
    divides by ``k``).

    >>> precision_at_k([1, 0, 1, 0], k=2), precision_at_k([1], k=4)
    (0.5, 0.25)
    """
    rel = _as_relevant(relevant)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an int >= 1; got {k!r}")
    return float(rel[:k].sum() / k)


def precision_recall(relevant: ArrayLike, n_relevant: int | None = None) -> tuple[NDArray, NDArray]:
    """Recall and precision after each rank; float64 (n_ranked,) each.

    >>> r, p = precision_recall([1, 0, 1, 0])
    >>> r.tolist(), np.round(p, 3).tolist()
    ([0.5, 0.5, 1.0, 1.0], [1.0, 0.5, 0.667, 0.5])
    """
    rel = _as_relevant(relevant)
    total = _n_relevant(rel, n_relevant)
    hits = np.cumsum(rel)
    return hits / total, hits / np.arange(1, rel.shape[0] + 1)


def interpolated_precision(
    relevant: ArrayLike, recall_levels: ArrayLike = RECALL_LEVELS, n_relevant: int | None = None
) -> NDArray[np.float64]:
    """Interpolated precision ``max_{k: recall_k >= r} P@k`` at each recall level ``r``
    (0 where the ranking never reaches ``r``); float64 (n_levels,).

    >>> interpolated_precision([0, 1, 1], recall_levels=[0.0, 0.5, 1.0]).tolist()
    [0.6666666666666666, 0.6666666666666666, 0.6666666666666666]
    """
    recall, precision = precision_recall(relevant, n_relevant)
    levels = np.asarray(recall_levels, dtype=np.float64)
    # Running max from the end: best precision at any rank at or after k.
    best_after = np.maximum.accumulate(precision[::-1])[::-1]
    first = np.searchsorted(recall, levels - 1e-12, side="left")
    out = np.zeros(levels.shape[0])
    ok = first < recall.shape[0]
    out[ok] = best_after[first[ok]]
    return out


def category_means(labels: Sequence[str], values: ArrayLike) -> dict[str, float]:
    """Mean of ``values`` per label, labels sorted: per-category AP from per-query APs.

    >>> category_means(["b", "a", "b"], [0.5, 1.0, 0.25])
    {'a': 1.0, 'b': 0.375}
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (len(labels),):
        raise ValueError(f"values must have one entry per label ({len(labels)}); got shape {v.shape}")
    lab = np.asarray(labels, dtype=object)
    return {c: float(v[lab == c].mean()) for c in sorted(set(labels))}


def mean_average_precision(aps: ArrayLike) -> float:
    """Mean of per-query average precisions (MAP); raises ``ValueError`` when empty."""
    a = np.asarray(aps, dtype=np.float64)
    if a.ndim != 1 or a.shape[0] == 0:
        raise ValueError(f"MAP needs a non-empty 1-D array of APs; got shape {a.shape}")
    return float(a.mean())


def top_k_error_matrix(
    query_labels: Sequence[str],
    ranked_labels: Sequence[Sequence[str | None] | NDArray[np.object_]],
    k: int = 10,
    categories: Sequence[str] | None = None,
) -> tuple[list[str], list[str], NDArray[np.float64]]:
    """For each query category, the share of its top-``k`` results that fall in each category.

    Parameters
    ----------
    query_labels : sequence of str, length n_queries
    ranked_labels : sequence of label sequences, length n_queries
        Labels of each query's results, best first (``None`` for an unlabelled clip, shown
        as ``"(none)"``).
    k : int
        Results per query counted.
    categories : sequence of str or None
        Result categories to show as columns (e.g. every library label, so that two
        methods' matrices line up); default: those found in the top ``k``.

    Returns
    -------
    rows, cols, share
        Sorted query categories, sorted result categories, and float64 (n_rows, n_cols):
        row ``c`` is the mean over the queries of category ``c`` of each query's top-``k``
        distribution, so every row sums to 1 (a query with no results is left out).

    Examples
    --------
    >>> rows, cols, m = top_k_error_matrix(["a", "a"], [["a", "b"], ["a", "a"]], k=2)
    >>> rows, cols, m.tolist()  # query 1: a 1/2, b 1/2; query 2: a 1; mean: a 3/4, b 1/4
    (['a'], ['a', 'b'], [[0.75, 0.25]])
    """
    if len(query_labels) != len(ranked_labels):
        raise ValueError(f"{len(query_labels)} query labels but {len(ranked_labels)} rankings")
    tops = [[MISSING if x is None else str(x) for x in list(r)[:k]] for r in ranked_labels]
    rows = sorted(set(query_labels))
    cols = sorted({x for t in tops for x in t} | set(categories or ()))
    col_of = {c: i for i, c in enumerate(cols)}
    share = np.zeros((len(rows), len(cols)))
    for r, label in enumerate(rows):
        dists = []
        for q, t in zip(query_labels, tops):
            if q == label and t:
                dists.append(np.bincount([col_of[x] for x in t], minlength=len(cols)) / len(t))
        if dists:
            share[r] = np.mean(dists, axis=0)
    return rows, cols, share
