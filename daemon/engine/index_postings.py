"""The postings of a TF-IDF index: counting documents' words into weighted CSR arrays, checking them.

:func:`count_postings` turns clips' word sequences (hard, or soft with weights) and a
:class:`~motionwords.daemon.engine.documents.DocumentTable` into an :class:`IndexArrays`: the
idf, the stop list and every document's L2-normalised TF-IDF weights grouped by word (the
formulas are in :class:`~motionwords.daemon.engine.index.MotionIndex`'s docstring).
:meth:`IndexArrays.checked` validates arrays that come from elsewhere (a loaded index) with the
same rules. Scoring queries and ranking clips live in ``index.py``; saving in ``store.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.documents import DocumentTable, check_positive

__all__ = ["IndexArrays", "count_postings", "count_keys", "ranges", "TF_VARIANTS", "BM25_K1", "BM25_B"]

#: Accepted values of ``MotionIndex(tf=...)``: how a document's word counts become its term
#: frequencies (the query always counts linearly, so the live window needs no change).
TF_VARIANTS: tuple[str, ...] = ("linear", "sublinear", "bm25")

#: BM25 saturation and length normalisation of ``tf="bm25"`` (Robertson's usual values).
BM25_K1 = 1.2
BM25_B = 0.75


@dataclass(frozen=True, slots=True, eq=False)
class IndexArrays:
    """A fitted index's learned arrays: what ``MotionIndex`` holds and ``store`` saves.

    Attributes
    ----------
    idf : float64 (n_words,)
    stop : bool (n_words,)
    indptr : int64 (n_words + 1,)
        Word ``w``'s postings are ``docs[indptr[w]:indptr[w + 1]]``.
    docs : int32 (nnz,)
        Document id of each posting, ascending within a word.
    weights : float32 (nnz,)
    doc_clip : int32 (n_docs,)
    doc_start_s, doc_end_s : float32 (n_docs,)
        Each document's span within its clip, seconds (end exclusive).
    n_clips : int
    rate_hz : float
    """

    # Typed loosely: fit() hands over its float64/int64 results, MotionIndex stores the dtypes above.
    idf: NDArray[Any]
    stop: NDArray[Any]
    indptr: NDArray[Any]
    docs: NDArray[Any]
    weights: NDArray[Any]
    doc_clip: NDArray[Any]
    doc_start_s: NDArray[Any]
    doc_end_s: NDArray[Any]
    n_clips: int
    rate_hz: float

    def checked(self) -> IndexArrays:
        """These arrays converted to their dtypes, after checking that they are consistent.

        Raises ``ValueError`` on: lengths, ``indptr`` not monotone from 0 to nnz, posting ids
        outside ``[0, n_docs)`` or not ascending within each word, ``doc_clip`` outside
        ``[0, n_clips)``, non-finite values, ``n_clips`` < 1 or ``rate_hz`` not > 0.
        """
        a = IndexArrays(
            idf=np.asarray(self.idf, dtype=np.float64), stop=np.asarray(self.stop),
            indptr=np.asarray(self.indptr), docs=np.asarray(self.docs),
            weights=np.asarray(self.weights, dtype=np.float32), doc_clip=np.asarray(self.doc_clip),
            doc_start_s=np.asarray(self.doc_start_s, dtype=np.float32),
            doc_end_s=np.asarray(self.doc_end_s, dtype=np.float32), n_clips=self.n_clips, rate_hz=self.rate_hz,
        )
        a._check_shapes()
        if not (isinstance(a.n_clips, (int, np.integer)) and a.n_clips >= 1):
            raise ValueError(f"n_clips must be an int >= 1; got {a.n_clips!r}")
        check_positive("rate_hz", a.rate_hz)
        a._check_postings()
        for name, values in (("idf", a.idf), ("weights", a.weights), ("doc_start_s", a.doc_start_s),
                             ("doc_end_s", a.doc_end_s)):
            if not np.isfinite(values).all():
                raise ValueError(f"{name} holds non-finite values")
        return a

    def _check_shapes(self) -> None:
        n_words = self.idf.shape[0] if self.idf.ndim == 1 else -1
        n_docs = self.doc_clip.shape[0] if self.doc_clip.ndim == 1 else -1
        nnz = self.docs.shape[0] if self.docs.ndim == 1 else -1
        checks = (
            (n_words >= 1, "idf must be 1-D and non-empty"),
            (self.stop.dtype == np.bool_ and self.stop.shape == (n_words,), f"stop must be bool ({n_words},)"),
            (self.indptr.dtype.kind in "iu" and self.indptr.shape == (n_words + 1,),
             f"indptr must be ints of shape ({n_words + 1},)"),
            (self.docs.dtype.kind in "iu" and nnz >= 0, "docs must be a 1-D int array"),
            (self.weights.shape == (nnz,), f"weights must have shape ({nnz},) like docs"),
            (self.doc_clip.dtype.kind in "iu" and n_docs >= 1, "doc_clip must be a non-empty 1-D int array"),
            (self.doc_start_s.shape == self.doc_end_s.shape == (n_docs,),
             f"doc_start_s and doc_end_s must have shape ({n_docs},) like doc_clip"),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def _check_postings(self) -> None:
        indptr, docs = self.indptr, self.docs
        nnz, n_docs = docs.shape[0], self.doc_clip.shape[0]
        if indptr[0] != 0 or indptr[-1] != nnz or (np.diff(indptr) < 0).any():
            raise ValueError(f"indptr must rise monotonically from 0 to nnz={nnz}")
        if nnz and (docs.min() < 0 or docs.max() >= n_docs):
            raise ValueError(f"posting document ids must lie in [0, n_docs={n_docs})")
        # Within a word the ids must strictly ascend; across a word boundary they may drop.
        rises = np.diff(docs.astype(np.int64)) > 0
        rises[indptr[1:-1][(indptr[1:-1] > 0) & (indptr[1:-1] < nnz)] - 1] = True
        if not rises.all():
            raise ValueError("posting document ids must strictly ascend within each word")
        if self.doc_clip.min() < 0 or self.doc_clip.max() >= self.n_clips:
            raise ValueError(f"doc_clip ids must lie in [0, n_clips={self.n_clips})")


def count_postings(
    clip_words: Sequence[ArrayLike],
    n_words: int,
    documents: DocumentTable,
    rate_hz: float,
    clip_weights: Sequence[ArrayLike] | None,
    stop_share: float,
    tf: str,
) -> IndexArrays:
    """Count every document's words and weigh them (``MotionIndex.fit``, which documents the arguments).

    Raises
    ------
    ValueError
        On a bad ``n_words`` or ``rate_hz``, word id, weight or document range.
    """
    if isinstance(n_words, bool) or not isinstance(n_words, (int, np.integer)) or n_words < 1:
        raise ValueError(f"n_words must be an int >= 1; got {n_words!r}")
    check_positive("rate_hz", rate_hz)
    words, offsets = _concat_clips(clip_words, n_words, soft=clip_weights is not None)
    weights = None if clip_weights is None else _concat_weights(clip_weights, words.shape)
    doc_clip, doc_start, doc_end = _checked_documents(documents, offsets)
    n_docs = doc_clip.shape[0]
    post_word, post_doc, counts = _count_pairs(words, weights, offsets, doc_clip, doc_start, doc_end)

    df = np.bincount(post_word, minlength=n_words)
    idf = np.where(df > 0, np.log(n_docs / np.maximum(df, 1)), 0.0)
    stop = df / n_docs > stop_share
    keep = ~stop[post_word] & (idf[post_word] > 0)
    post_word, post_doc, counts = post_word[keep], post_doc[keep], counts[keep]
    doc_len = doc_end - doc_start
    v = _term_frequency(tf, counts, doc_len, post_doc) * idf[post_word]
    norm = np.sqrt(np.bincount(post_doc, weights=v * v, minlength=n_docs))
    return IndexArrays(
        idf=idf,
        stop=stop,
        indptr=np.concatenate(([0], np.cumsum(np.bincount(post_word, minlength=n_words)))),
        docs=post_doc,
        weights=v / norm[post_doc],
        doc_clip=doc_clip,
        doc_start_s=doc_start / rate_hz,
        doc_end_s=doc_end / rate_hz,
        n_clips=offsets.shape[0] - 1,
        rate_hz=rate_hz,
    )


def _checked_documents(documents: DocumentTable, offsets: NDArray[np.int64]) -> tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(doc_clip, doc_start, doc_end) as int64, each document a non-empty range inside its clip."""
    n_clips = offsets.shape[0] - 1
    doc_clip = np.asarray(documents.doc_clip, dtype=np.int64)
    doc_start = np.asarray(documents.doc_start, dtype=np.int64)
    doc_end = np.asarray(documents.doc_end, dtype=np.int64)
    n_docs = doc_clip.shape[0]
    if not (doc_start.shape == doc_end.shape == (n_docs,)) or n_docs < 1:
        raise ValueError("documents must hold equal-length, non-empty doc_clip/doc_start/doc_end")
    if ((doc_clip < 0) | (doc_clip >= n_clips)).any():
        raise ValueError(f"documents refer to clips outside [0, {n_clips})")
    clip_len = np.diff(offsets)[doc_clip]
    bad = (doc_start < 0) | (doc_end <= doc_start) | (doc_end > clip_len)
    if bad.any():
        d = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"document {d} spans frames [{doc_start[d]}, {doc_end[d]}) of clip {doc_clip[d]}, "
            f"which has {clip_len[d]} words; a document must be a non-empty range inside its clip"
        )
    return doc_clip, doc_start, doc_end


def _count_pairs(words: NDArray[np.int64], weights: NDArray[np.float64] | None, offsets: NDArray[np.int64],
                 doc_clip: NDArray[np.int64], doc_start: NDArray[np.int64], doc_end: NDArray[np.int64]) -> tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[Any]]:
    """Every (word, document) pair with its count ``n_dw`` (summed weight when soft), in CSR order."""
    n_docs = doc_clip.shape[0]
    doc_len = doc_end - doc_start
    frame_doc = np.repeat(np.arange(n_docs), doc_len)
    frame_pos = ranges(offsets[doc_clip] + doc_start, doc_len)
    # key = word * N + doc orders the pairs by word, then document: the CSR order of postings.
    keys = words[frame_pos]  # a new array: made into the keys in place
    n_words = int(keys.max()) + 1 if keys.size else 1
    keys *= n_docs
    keys += frame_doc if weights is None else frame_doc[:, None]
    pair_weights = None if weights is None else weights[frame_pos].ravel()
    counts, present = count_keys(keys.ravel(), pair_weights, n_words * n_docs)
    post_word, post_doc = np.divmod(present, n_docs)
    return post_word, post_doc, counts


#: :func:`count_keys` counts into a dense array of every possible key while it holds at most
#: this many entries per key counted (no more memory than the keys themselves); beyond, it sorts.
DENSE_KEYS_PER_KEY = 2


def count_keys(keys: NDArray[np.int64], weights: NDArray[np.float64] | None, n_possible: int,
               dense: bool | None = None) -> tuple[NDArray[Any], NDArray[np.int64]]:
    """(counts, keys) of the distinct ``keys`` in ``[0, n_possible)`` with a count > 0, keys ascending.

    The counts are how often each key occurs (int64), or with ``weights`` the sum of its
    weights (float64), added in the order of ``keys``: bit for bit what
    ``np.unique(keys, return_inverse=True)`` and ``np.bincount(inverse, weights)`` give, without
    their sort. A dense ``np.bincount`` over every possible key when that array is small
    (:data:`DENSE_KEYS_PER_KEY`), else a stable sort of the keys (each key's weights stay in
    their order) and its runs. ``dense`` True or False chooses the path (None: that rule).
    """
    if dense is None:
        dense = n_possible <= DENSE_KEYS_PER_KEY * keys.shape[0]
    if dense:
        every = np.bincount(keys, weights=weights, minlength=n_possible)
        present = np.flatnonzero(every)
        return every[present], present
    order = np.argsort(keys, kind="stable")
    ordered = keys[order]
    starts = np.flatnonzero(np.concatenate(([True], ordered[1:] != ordered[:-1]))) if ordered.size else order
    if weights is None:
        counts: NDArray[Any] = np.diff(np.append(starts, ordered.shape[0]))
    else:
        run = np.empty(keys.shape[0], dtype=np.int64)
        run[order] = np.cumsum(np.concatenate(([False], ordered[1:] != ordered[:-1]))) if ordered.size else order
        counts = np.bincount(run, weights=weights, minlength=starts.shape[0])
    present = ordered[starts]
    keep = counts > 0
    return counts[keep], present[keep]


def _term_frequency(tf: str, counts: NDArray[np.float64], doc_len: NDArray[np.int64],
                    post_doc: NDArray[np.int64]) -> NDArray[np.float64]:
    """Each posting's term frequency (see ``MotionIndex(tf=)``); ``doc_len`` per document."""
    if tf == "sublinear":
        return np.log1p(counts)
    if tf == "bm25":
        relative = doc_len[post_doc] / doc_len.mean()
        return counts * (BM25_K1 + 1.0) / (counts + BM25_K1 * (1.0 - BM25_B + BM25_B * relative))
    return counts / doc_len[post_doc]


def _concat_clips(
    clip_words: Sequence[ArrayLike], n_words: int, soft: bool = False
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Validate and concatenate clip word sequences; return (words, offsets (n_clips+1,)).

    ``soft``: each clip is (n_frames, m) (the same ``m`` for all) and so is ``words``.
    """
    if len(clip_words) < 1:
        raise ValueError("clip_words must hold at least one clip")
    arrays = []
    for i, seq in enumerate(clip_words):
        a = np.asarray(seq)
        ndim = 2 if soft else 1
        if a.ndim != ndim or (a.dtype.kind not in "iu" and a.size) or (
                soft and a.shape[1] != np.asarray(clip_words[0]).shape[1]):
            what = "an (n_frames, m) int array, m alike for all clips" if soft else "a 1-D int array"
            raise ValueError(f"clip_words[{i}] must be {what}; got {a.dtype} {a.shape}")
        if a.size and (a.min() < 0 or a.max() >= n_words):
            raise ValueError(f"clip_words[{i}] holds word ids outside [0, {n_words}): {a.min()}..{a.max()}")
        arrays.append(a.astype(np.int64))
    offsets = np.concatenate(([0], np.cumsum([a.shape[0] for a in arrays]))).astype(np.int64)
    return np.concatenate(arrays), offsets


def _concat_weights(clip_weights: Sequence[ArrayLike], shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Validate and concatenate soft-assignment weights to ``shape`` (that of the words)."""
    w = np.concatenate([np.asarray(a, dtype=np.float64) for a in clip_weights]) if len(clip_weights) else None
    if w is None or w.shape != shape:
        raise ValueError(
            f"clip_weights must match clip_words clip by clip; stacked they have shape "
            f"{None if w is None else w.shape}, the words {shape}"
        )
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise ValueError("clip_weights must be finite and >= 0")
    return w


def ranges(starts: NDArray[np.integer], lengths: NDArray[np.integer]) -> NDArray[np.int64]:
    """Concatenation of ``arange(s, s + n)`` for each (s, n), without a Python loop."""
    total = int(lengths.sum())
    # Each run of positions is arange(total) shifted by (start - where the run begins).
    run_begin = np.cumsum(lengths) - lengths
    return np.arange(total, dtype=np.int64) + np.repeat(starts - run_begin, lengths)
