"""The rankings of several live windows at once: :func:`top_many`.

A group of frames (``StreamTable.handle_many``) often holds a ranking of each of many
streams (their hops fall on the same frame number). Each ranking is a few numpy calls on
one stream's document scores (the best document per clip, then the best clips), whose
fixed cost per call dominates; :func:`top_many` makes them on the scores of every such
window stacked as one 2-D array. Only element-wise operations, maxima and sorts run along
its rows, so each row gets the very bits, clips and tie order that
``IncrementalScorer.top`` gives its window alone (``scoring_tables.clip_best`` and
``top_k``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.scoring_tables import ScoringTables, TopK, clip_best, top_k

__all__ = ["top_many", "top_of"]

_NO_CLIPS = np.empty(0, dtype=np.int64)
_NO_SCORES = np.empty(0, dtype=np.float64)


def top_many(t: ScoringTables, dots: NDArray[np.float64], sq_norms: Sequence[float | None], k: int) -> list[TopK]:
    """``IncrementalScorer.top(k)`` of several windows from their raw state, one :class:`TopK` each.

    Each clip's maximum (exact whatever the order), scaled by the window's norm, then the
    best ``k`` clips of each row as ``top_k`` picks them (best first, ties by the lower clip
    id), and only for those the lowest document reaching the clip's maximum (clip_best's),
    so the per-document search runs on a few clips.

    Parameters
    ----------
    t : ScoringTables
        The tables every window scores against.
    dots : float64 (n_rows, n_docs)
        Each window's ``dot`` (``IncrementalScorer.ranking_input``); rows of windows whose
        scores are all 0 are not read.
    sq_norms : one float or None per row
        Each window's ``sq_norm``; None for a window whose scores are all 0 (no clip then).
    k : int
        Clips per ranking, >= 1.

    Raises
    ------
    ValueError
        For a read row that is not finite (a clip's maximum then matches none of its documents).
    """
    live = [i for i, sq in enumerate(sq_norms) if sq is not None]
    out = [TopK(_NO_CLIPS, _NO_SCORES, _NO_CLIPS)] * len(sq_norms)
    if not live or t.n_docs == 0:
        return out
    rows = dots if len(live) == dots.shape[0] else dots[live]
    s_sorted = rows if t.clip_order is None else rows[:, t.clip_order]
    seg_max = np.maximum.reduceat(s_sorted, t.clip_starts, axis=1)  # (n, filled clips), unscaled
    best = np.zeros((len(live), t.n_clips))
    best[:, t.clip_filled] = seg_max
    # Dividing by a positive constant keeps the order: scale only the maxima (as clip_scores).
    best /= np.sqrt(np.array([sq_norms[i] for i in live], dtype=np.float64))[:, None]
    np.clip(best, 0.0, 1.0, out=best)
    row, clips = _best_k(best, k)
    run = np.searchsorted(t.clip_filled, clips)  # a clip scoring > 0 has documents
    lo, lengths = t.clip_starts[run], t.clip_stops[run] - t.clip_starts[run]
    seg = np.repeat(np.arange(run.size), lengths)
    pos = np.arange(seg.size) - np.repeat(np.cumsum(lengths) - lengths - lo, lengths)
    hits = np.flatnonzero(s_sorted[row[seg], pos] == seg_max[row, run][seg])
    first = np.ones(hits.size, dtype=bool)
    first[1:] = seg[hits][1:] != seg[hits][:-1]
    docs = pos[hits[first]]
    if docs.size != run.size:
        raise ValueError("document scores must be finite to be ranked")
    if t.clip_order is not None:
        docs = t.clip_order[docs]
    clips, docs = clips.astype(np.int64, copy=False), docs.astype(np.int64, copy=False)
    shown, bounds = best[row, clips], np.searchsorted(row, np.arange(len(live) + 1)).tolist()
    for j, i in enumerate(live):
        a, b = bounds[j], bounds[j + 1]
        out[i] = TopK(clips[a:b], shown[a:b], docs[a:b])
    return out


def _best_k(best: NDArray[np.float64], k: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """top_k's clips of every row of ``best`` (n_rows, n_clips): (row, clip) pairs, row after row, best first.

    As ``top_k``: every clip tied with a row's k-th score is a candidate (argpartition picks
    any member of a tie), those > 0 sorted by (score descending, clip id), the first k kept.
    """
    n_rows, n_clips = best.shape
    if k < n_clips:
        kth = np.take_along_axis(best, np.argpartition(-best, k - 1, axis=1)[:, k - 1:k], axis=1)
        row, clip = np.nonzero((best >= kth) & (best > 0.0))
    else:
        row, clip = np.nonzero(best > 0.0)
    order = np.lexsort((clip, -best[row, clip], row))
    row, clip = row[order], clip[order]
    # Rank of each pair within its row (pairs are grouped by row): keep the first k.
    counts = np.bincount(row, minlength=n_rows)
    rank = np.arange(row.size) - np.repeat(np.cumsum(counts) - counts, counts)
    keep = rank < k
    return row[keep], clip[keep]


def top_of(t: ScoringTables, dot: NDArray[np.float64], sq_norm: float | None, k: int) -> TopK:
    """:func:`top_many` of one window, in 1-D (``IncrementalScorer.top``'s own arithmetic)."""
    if sq_norm is None:
        return top_k(*clip_best(t, np.zeros(t.n_docs)), k)
    best, best_doc = clip_best(t, dot)
    best /= np.sqrt(sq_norm)
    return top_k(np.clip(best, 0.0, 1.0, out=best), best_doc, k)
