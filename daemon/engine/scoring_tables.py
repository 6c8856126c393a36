"""The index arrays live scoring reads, and the ranking of document scores into clips.

:class:`ScoringTables` holds the arrays of a fitted index that scoring needs (idf, stop
list, CSR postings, each document's clip), validated once (a bad table raises
``IndexFormatError``) and shared read-only by every stream, with the per-word and
per-clip layouts derived from them once. :func:`clip_best` turns document scores into
each clip's best score and document over that per-clip layout, and :func:`top_k` the
clips' best into a :class:`TopK` (best first, ties by clip id). :func:`as_word_ids` and
:func:`as_weights` check words and weights against the tables' vocabulary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.protocol.errors import IndexFormatError

__all__ = ["ScoringTables", "TopK", "clip_best", "top_k", "as_word_ids", "as_weights", "SMALL_UPDATE"]

#: Pushes of at most this many words take the scalar path (Python ints, no
#: temporary arrays): numpy's per-call overhead dominates a frame's single word.
SMALL_UPDATE = 4



def as_word_ids(words: ArrayLike, n_words: int, what: str, max_ndim: int = 1) -> NDArray[np.intp]:
    """``words`` as an intp array of ids in ``[0, n_words)`` (ValueError naming ``what`` otherwise)."""
    arr = np.asarray(words)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim > max_ndim or (arr.size and arr.dtype.kind not in "iu"):
        shape = "1-D" if max_ndim == 1 else "1-D or 2-D"
        raise ValueError(f"{what} must be a {shape} integer array of word ids; got {arr.dtype} shape {arr.shape}")
    arr = arr.astype(np.intp, copy=False)
    if arr.size:
        # min/max of a Python list beats two numpy reductions for a frame's few words.
        low, high = (min(ws := arr.ravel().tolist()), max(ws)) if arr.size <= SMALL_UPDATE else (arr.min(), arr.max())
        if low < 0 or high >= n_words:
            raise ValueError(f"{what} holds word ids {low}..{high}; the vocabulary has {n_words} words")
    return arr


def as_weights(weights: ArrayLike, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    """``weights`` as float64 of ``shape``, finite and >= 0 (ValueError naming ``what`` otherwise)."""
    arr = np.asarray(weights, dtype=np.float64)
    if arr.ndim == 0 and shape != ():
        arr = arr.reshape(1)
    if arr.shape != shape:
        raise ValueError(f"{what} must have the shape of its word ids {shape}; got {arr.shape}")
    # One comparison pair rejects NaN, infinities and negatives alike.
    if arr.size and not ((arr >= 0.0) & (arr < np.inf)).all():
        raise ValueError(f"{what} must be finite and >= 0; got {arr.min()}..{arr.max()}")
    return arr



@dataclass(frozen=True, eq=False)
class ScoringTables:
    """The index arrays live scoring needs, validated once and shared by every stream.

    Parameters
    ----------
    idf : float64 (n_words,)
        Inverse document frequency of each word, >= 0.
    stop : bool (n_words,)
        Stop words: left out of ``sq_norm`` and without postings.
    indptr : int64 (n_words + 1,)
        CSR by word: postings of word ``w`` are ``docs[indptr[w]:indptr[w + 1]]``.
    docs : int32 (nnz,)
        Document of each posting, unique within a word.
    weights : float32 (nnz,)
        The document's L2-normalised tf-idf component for the posting's word.
    doc_clip : int32 (n_docs,)
        Clip each document was cut from, in ``[0, n_clips)``.
    n_clips : int
        Number of clips (clips without documents score 0).
    doc_start_s, doc_end_s : float32 (n_docs,) or None
        Span of each document in its clip, seconds; carried for callers, unused here.

    Raises
    ------
    IndexFormatError
        If shapes, ranges or the CSR structure disagree.
    """

    idf: NDArray[np.float64]
    stop: NDArray[np.bool_]
    indptr: NDArray[np.int64]
    docs: NDArray[np.int32]
    weights: NDArray[np.float32]
    doc_clip: NDArray[np.int32]
    n_clips: int
    doc_start_s: NDArray[np.float32] | None = None
    doc_end_s: NDArray[np.float32] | None = None
    # Derived once, shared by every scorer built on these tables.
    n_words: int = field(init=False)
    n_docs: int = field(init=False)
    values: NDArray[np.float64] = field(init=False, repr=False)  # idf_w * W_dw per posting
    sq_coef: NDArray[np.float64] = field(init=False, repr=False)  # idf_w^2, 0 for stop words
    posting_word: NDArray[np.intp] = field(init=False, repr=False)
    word_docs: tuple[NDArray[np.intp], ...] = field(init=False, repr=False)
    word_values: tuple[NDArray[np.float64], ...] = field(init=False, repr=False)
    clip_order: NDArray[np.intp] | None = field(init=False, repr=False)
    clip_starts: NDArray[np.intp] = field(init=False, repr=False)
    clip_filled: NDArray[np.intp] = field(init=False, repr=False)
    clip_run: NDArray[np.intp] = field(init=False, repr=False)  # run index of each sorted doc
    clip_stops: NDArray[np.intp] = field(init=False, repr=False)  # end of each run (clip_starts' pair)

    def __post_init__(self) -> None:
        put = object.__setattr__
        arrays = {
            "idf": np.asarray(self.idf, dtype=np.float64),
            "stop": np.asarray(self.stop, dtype=np.bool_),
            "indptr": np.asarray(self.indptr, dtype=np.int64),
            "docs": np.asarray(self.docs, dtype=np.int32),
            "weights": np.asarray(self.weights, dtype=np.float32),
            "doc_clip": np.asarray(self.doc_clip, dtype=np.int32),
        }
        for name in ("doc_start_s", "doc_end_s"):
            if getattr(self, name) is not None:
                arrays[name] = np.asarray(getattr(self, name), dtype=np.float32)
        for name, arr in arrays.items():
            if arr.ndim != 1:
                raise IndexFormatError(f"scoring table '{name}' must be 1-D; got shape {arr.shape}")
            arr = arr.copy()
            arr.flags.writeable = False
            put(self, name, arr)
        put(self, "n_clips", int(self.n_clips))
        self._validate()
        n_words = self.idf.size
        put(self, "n_words", n_words)
        put(self, "n_docs", self.doc_clip.size)
        posting_word = np.repeat(np.arange(n_words), np.diff(self.indptr))
        put(self, "posting_word", posting_word)
        put(self, "values", self.idf[posting_word] * self.weights)
        put(self, "sq_coef", np.where(self.stop, 0.0, self.idf**2))
        bounds = self.indptr.tolist()
        docs_intp = self.docs.astype(np.intp)
        put(self, "word_docs", tuple(docs_intp[a:b] for a, b in zip(bounds[:-1], bounds[1:])))
        put(self, "word_values", tuple(self.values[a:b] for a, b in zip(bounds[:-1], bounds[1:])))
        # Documents grouped by clip so np.maximum.reduceat gives each clip's best;
        # the gather is skipped when the index already stores docs clip by clip.
        sorted_already = bool(np.all(np.diff(self.doc_clip) >= 0))
        order = None if sorted_already else np.argsort(self.doc_clip, kind="stable")
        clips_sorted = self.doc_clip if order is None else self.doc_clip[order]
        filled = np.unique(clips_sorted).astype(np.intp)
        put(self, "clip_order", order)
        put(self, "clip_starts", np.searchsorted(clips_sorted, filled).astype(np.intp))
        put(self, "clip_filled", filled)
        starts = self.clip_starts
        put(self, "clip_stops", np.append(starts[1:], clips_sorted.size).astype(np.intp))
        put(self, "clip_run", np.repeat(np.arange(starts.size), self.clip_stops - starts))

    def _validate(self) -> None:
        n_words, nnz, n_docs = self.idf.size, self.docs.size, self.doc_clip.size
        if self.stop.size != n_words or self.indptr.size != n_words + 1:
            raise IndexFormatError(
                f"scoring tables disagree on n_words: idf has {n_words}, stop {self.stop.size}, "
                f"indptr {self.indptr.size} (must be n_words + 1)"
            )
        if not np.all(np.isfinite(self.idf)) or np.any(self.idf < 0):
            raise IndexFormatError("scoring table 'idf' must be finite and >= 0")
        if self.indptr[0] != 0 or self.indptr[-1] != nnz or np.any(np.diff(self.indptr) < 0):
            raise IndexFormatError(
                f"scoring table 'indptr' must rise from 0 to nnz={nnz}; "
                f"got {self.indptr[0]}..{self.indptr[-1]}"
            )
        if self.weights.size != nnz or not np.all(np.isfinite(self.weights)):
            raise IndexFormatError(f"scoring table 'weights' must be {nnz} finite values; got {self.weights.size}")
        if nnz and (self.docs.min() < 0 or self.docs.max() >= n_docs):
            raise IndexFormatError(f"scoring table 'docs' must lie in [0, {n_docs}); "
                                   f"got {self.docs.min()}..{self.docs.max()}")
        if self.n_clips < 0 or (n_docs and (self.doc_clip.min() < 0 or self.doc_clip.max() >= self.n_clips)):
            raise IndexFormatError(f"scoring table 'doc_clip' must lie in [0, n_clips={self.n_clips}); "
                                   f"got {self.doc_clip.min()}..{self.doc_clip.max()}")
        if np.any(np.diff(self.indptr)[self.stop] > 0):
            raise IndexFormatError("stop words must have no postings (they are left out of the query norm)")
        word = np.repeat(np.arange(n_words), np.diff(self.indptr))
        key = np.sort(word.astype(np.int64) * max(n_docs, 1) + self.docs)
        if np.any(key[1:] == key[:-1]):
            raise IndexFormatError("a document appears twice in one word's postings")
        for name in ("doc_start_s", "doc_end_s"):
            arr = getattr(self, name)
            if arr is not None and arr.size != n_docs:
                raise IndexFormatError(f"scoring table '{name}' has {arr.size} entries; n_docs is {n_docs}")

    @classmethod
    def from_index(cls, index: Any) -> ScoringTables:
        """Read the learned arrays (``idf_``, ``stop_``, ``indptr_``, ...) of a fitted ``MotionIndex``."""
        return cls(
            idf=index.idf_,
            stop=index.stop_,
            indptr=index.indptr_,
            docs=index.docs_,
            weights=index.weights_,
            doc_clip=index.doc_clip_,
            n_clips=index.n_clips_,
            doc_start_s=index.doc_start_s_,
            doc_end_s=index.doc_end_s_,
        )


class TopK(NamedTuple):
    """The best clips scoring above 0, best first; ties broken by the lower clip id.

    ``clips`` int64 (k,), ``scores`` float64 (k,) cosine in [0, 1], ``docs`` int64 (k,)
    the document that gave each clip its score (-1 for a clip without documents).
    """

    clips: NDArray[np.int64]
    scores: NDArray[np.float64]
    docs: NDArray[np.int64]


def clip_best(t: ScoringTables, scores: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Each clip's best document score, float64 (n_clips,), and that document, int64 (lowest id on ties, -1 if none).

    ``scores`` float64 (n_docs,), one per document of ``t``.
    """
    s_sorted = scores if t.clip_order is None else scores[t.clip_order]
    best = np.zeros(t.n_clips, dtype=np.float64)
    best_doc = np.full(t.n_clips, -1, dtype=np.int64)
    if s_sorted.size == 0:
        return best, best_doc
    seg_max = np.maximum.reduceat(s_sorted, t.clip_starts)
    best[t.clip_filled] = seg_max
    # First position in each clip's run equal to the run's maximum: hits are sorted,
    # so the first hit of each run is where the run id changes.
    hits = np.flatnonzero(s_sorted == seg_max[t.clip_run])
    hit_run = t.clip_run[hits]
    first = hits[np.concatenate(([True], hit_run[1:] != hit_run[:-1]))]
    best_doc[t.clip_filled] = first if t.clip_order is None else t.clip_order[first]
    return best, best_doc


def top_k(best: NDArray[np.float64], best_doc: NDArray[np.int64], k: int) -> TopK:
    """The ``k`` clips of ``best`` (per clip, from :func:`clip_best`) scoring > 0, best first, ties by clip id."""
    n = best.size
    if k < n:
        # argpartition picks k arbitrary members of a tie at the boundary; keep every
        # clip tied with the k-th score so the id tie-break below sees all of them.
        kth = best[np.argpartition(-best, k - 1)[k - 1]]
        cand = np.flatnonzero((best >= kth) & (best > 0.0))
    else:
        cand = np.flatnonzero(best > 0.0)
    order = cand[np.lexsort((cand, -best[cand]))][:k]
    return TopK(order.astype(np.int64), best[order], best_doc[order])
