"""Dense scoring of a query against every document of an index: the reference every faster path must equal.

:func:`query_vector` turns a word histogram into the query's scored words and their
L2-normalised tf-idf weights; :func:`dense_scores` sums ``q_w * weight_dw`` into every
document's score, touching only the postings of the query's words (the formulas are in
:class:`~motionwords.daemon.engine.index.MotionIndex`'s docstring). The order of that sum
is part of the answer: every document's score is added up over the query's words in
ascending word id, starting from 0.0, whichever way the postings are visited, so equal
inputs give equal bits here, in the pruned top-K path (``index_topk.py``) and in every
ranking. Ranking the scores lives in ``index_ranking.py``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["LOOP_ABOVE_POSTINGS", "query_vector", "dense_scores", "checked_counts", "checked_rank_args"]

#: Touched postings above which a query is scored word by word rather than with one
#: gathered bincount (measured here: the gather's index arrays cost more than the loop's
#: per-word overhead from some tens of thousands of postings on).
LOOP_ABOVE_POSTINGS = 32_768


def query_vector(counts: NDArray[np.float64], query_idf: NDArray[np.float64]) -> tuple[
        NDArray[np.int64], NDArray[np.float64]]:
    """The query's scored words (ascending ids) and their weights ``q_w / ||q||_2``.

    ``counts`` float64 (n_words,), finite, >= 0; ``query_idf`` the idf with 0 for stop
    words. Both arrays are empty when no word of the query scores.
    """
    q = counts * query_idf
    words = np.flatnonzero(q)
    q = q[words]
    if words.shape[0]:
        q /= np.sqrt(q @ q)
    return words, q


def dense_scores(indptr: NDArray[np.int64], docs: NDArray[np.int32], weights: NDArray[np.float32],
                 words: NDArray[np.int64], q: NDArray[np.float64], n_docs: int) -> NDArray[np.float64]:
    """Every document's cosine score, float64 (n_docs,), clipped to at most 1.

    ``words``, ``q`` from :func:`query_vector`; ``indptr``, ``docs``, ``weights`` the
    index's CSR postings. Each score is ``sum_w fl(weight_dw * q_w)`` added in ascending
    ``w`` from 0.0.
    """
    if words.shape[0] == 0:
        return np.zeros(n_docs)
    starts = indptr[words]
    lengths = indptr[words + 1] - starts
    ends = np.cumsum(lengths)
    if int(ends[-1]) < LOOP_ABOVE_POSTINGS:
        # Small: one gather over the words' posting slices, one weighted bincount (which
        # adds in the order of its input: words ascending within every document). The
        # positions are index_postings.ranges(starts, lengths), built in place.
        shift = starts - ends
        shift += lengths
        pos = np.repeat(shift, lengths)
        pos += np.arange(int(ends[-1]))
        contrib = weights[pos] * np.repeat(q, lengths)
        scores = np.bincount(docs[pos], weights=contrib, minlength=n_docs).astype(np.float64, copy=False)
    else:
        # Large: word by word into the scores, without materialising every touched position.
        # Ids are distinct within a word, so the unbuffered add.at adds each posting once,
        # exactly as a fancy ``+=`` would, in one pass instead of a gather and a scatter.
        scores = np.zeros(n_docs)
        for a, b, weight in zip(starts.tolist(), (starts + lengths).tolist(), q):
            np.add.at(scores, docs[a:b], weights[a:b] * weight)
    # float32 weights can carry a cosine of 1 to 1 + 1e-7; keep the documented range.
    return np.minimum(scores, 1.0, out=scores)


def checked_counts(counts: ArrayLike, n_words: int) -> NDArray[np.float64]:
    """A query histogram as float64 (n_words,) after checking it (``ValueError`` unless finite, >= 0, that shape)."""
    c = np.asarray(counts)
    if c.shape != (n_words,) or c.dtype.kind not in "fiu":
        raise ValueError(f"counts must be numbers of shape ({n_words},); got {c.dtype} {c.shape}")
    c = c.astype(np.float64, copy=False)
    # min >= 0 fails on a NaN or a negative count, max < inf on +inf: two passes for the four checks.
    if not (c.min() >= 0.0 and c.max() < np.inf):
        raise ValueError("counts must be finite and non-negative")
    return c


def checked_rank_args(top_k: int | None, exclude_clip: int | Sequence[int] | None, n_clips: int) -> tuple[
        int | None, NDArray[np.int64] | None]:
    """``top_k`` as an int (or None) and the excluded clip ids as int64, after checking them (``ValueError``)."""
    if top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer)) or top_k < 1):
        raise ValueError(f"top_k must be an int >= 1 or None; got {top_k!r}")
    k = None if top_k is None else int(top_k)
    if exclude_clip is None:
        return k, None
    if isinstance(exclude_clip, (int, np.integer)) and not isinstance(exclude_clip, (bool, np.bool_)) \
            and 0 <= exclude_clip < n_clips:
        return k, np.array([exclude_clip], dtype=np.int64)  # one clip id (a query's own clip): no array checks
    excluded = np.atleast_1d(np.asarray(exclude_clip))
    if excluded.size and (excluded.dtype.kind not in "iu" or excluded.min() < 0 or excluded.max() >= n_clips):
        raise ValueError(f"exclude_clip must be clip ids in [0, {n_clips}); got {exclude_clip!r}")
    return k, excluded.astype(np.int64)
