"""The TF-IDF inverted index over motion-word documents, its stop list and its queries.

Documents are whole clips and overlapping fixed-length segments of clips;
:class:`MotionIndex` counts each document's motion words, weights them by TF-IDF,
keeps the L2-normalised weights as postings grouped by word (CSR arrays) and scores a
query histogram against every document by cosine similarity, touching only the
postings of the query's words (Zhang 2008). Cutting clips into documents lives in
``documents.py`` (:func:`~motionwords.daemon.engine.documents.make_documents`), turning
frames into words in ``vocabulary.py``, the live sliding-window scorer in
``scoring.py``/``window.py`` and saving an index in ``store.py``.

References
----------
Zhang, Z. (2008). *Content-based Motion Retrieval Using Vector Space Model*.
Master's thesis, Massachusetts Institute of Technology.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.documents import DocumentTable, _check_positive

__all__ = ["Hit", "MotionIndex", "IDF_VARIANTS", "TF_VARIANTS", "BM25_K1", "BM25_B"]

log = logging.getLogger(__name__)

#: Accepted values of ``MotionIndex(idf=...)``.
IDF_VARIANTS: tuple[str, ...] = ("log",)

#: Accepted values of ``MotionIndex(tf=...)``: how a document's word counts become its term
#: frequencies (the query always counts linearly, so the live window needs no change).
TF_VARIANTS: tuple[str, ...] = ("linear", "sublinear", "bm25")

#: BM25 saturation and length normalisation of ``tf="bm25"`` (Robertson's usual values).
BM25_K1 = 1.2
BM25_B = 0.75


@dataclass(frozen=True, slots=True)
class Hit:
    """One clip's best-scoring document for a query.

    Attributes
    ----------
    clip : int
        Clip id (position in the index's clip list).
    score : float
        Cosine similarity in [0, 1].
    start_s, end_s : float
        The best document's span within the clip, seconds (end exclusive).
    doc : int
        The best document's id.
    """

    clip: int
    score: float
    start_s: float
    end_s: float
    doc: int


class MotionIndex:
    """TF-IDF inverted index of motion-word documents, scored by cosine similarity.

    With ``N = n_docs`` documents, ``n_dw`` the count of word ``w`` in document
    ``d`` and ``|d|`` the document's length in frames (one word per frame)::

        tf_dw    = n_dw / |d|          (tf="linear"; see the tf parameter for the others)
        df_w     = number of documents that contain w
        idf_w    = ln(N / df_w)            (0 when df_w = 0; natural log, no smoothing)
        stop     = {w : df_w / N > stop_share}
        v_dw     = tf_dw * idf_w           for w not in stop, else 0
        weight_dw = v_dw / ||v_d||_2       (stored as a posting only when v_dw > 0)

    A query with word counts ``c_w`` (a histogram of the words of a window) scores::

        q_w     = c_w * idf_w              for w not in stop, else 0
        score_d = sum_w q_w * weight_dw / ||q||_2      in [0, 1]

    which is the cosine between the query's and the document's tf-idf vectors. The
    query's term frequency would divide every ``q_w`` by the query's length; that
    common factor cancels in the cosine, so raw counts are used. Unlike
    scikit-learn's ``TfidfTransformer`` (``idf = ln((1 + N) / (1 + df)) + 1`` by
    default, ``ln(N / df) + 1`` with ``smooth_idf=False``) nothing is added to the
    idf, so a word found in every document has idf 0 and never scores; words above
    ``stop_share`` are dropped outright as stop words (Zhang 2008). Words with idf 0
    and stop words get no postings; a document whose every word is dropped has none
    and scores 0 against every query.

    Parameters
    ----------
    stop_share : float, default 0.5
        A word in more than this share of the documents is a stop word; in
        ``(0, 1]``, where 1.0 drops nothing.
    idf : {"log"}, default "log"
        The idf variant; only the unsmoothed log above for now.
    tf : {"linear", "sublinear", "bm25"}, default "linear"
        Documents' term frequency: ``n_dw / |d|`` as above; ``ln(1 + n_dw)`` (sublinear: a
        word held for long counts less than in proportion); or BM25's saturation
        ``n_dw (k1 + 1) / (n_dw + k1 (1 - b + b |d| / mean |d|))`` with
        :data:`BM25_K1`, :data:`BM25_B`. Only the document side changes.

    Attributes
    ----------
    idf_ : float64 (n_words,)
        ``idf_w`` (stored for stop words too, though never scored).
    stop_ : bool (n_words,)
        True for stop words.
    indptr_ : int64 (n_words + 1,)
        Word ``w``'s postings are ``docs_[indptr_[w]:indptr_[w + 1]]``.
    docs_ : int32 (nnz,)
        Document id of each posting, ascending within a word.
    weights_ : float32 (nnz,)
        ``weight_dw`` of each posting.
    doc_clip_ : int32 (n_docs,)
        Clip of each document.
    doc_start_s_, doc_end_s_ : float32 (n_docs,)
        Each document's span within its clip, seconds (end exclusive).
    n_clips_, n_docs_ : int
    rate_hz_ : float
        Analysis frame rate the documents were cut at.
    """

    # Learned state, set together by _set_state (declared here for the type checker).
    idf_: NDArray[np.float64]
    stop_: NDArray[np.bool_]
    indptr_: NDArray[np.int64]
    docs_: NDArray[np.int32]
    weights_: NDArray[np.float32]
    doc_clip_: NDArray[np.int32]
    doc_start_s_: NDArray[np.float32]
    doc_end_s_: NDArray[np.float32]
    n_clips_: int
    n_docs_: int
    rate_hz_: float

    def __init__(self, stop_share: float = 0.5, idf: str = "log", tf: str = "linear") -> None:
        self.stop_share = stop_share
        self.idf = idf
        self.tf = tf

    # ------------------------------------------------------------------ fitting

    def fit(
        self,
        clip_words: Sequence[ArrayLike],
        n_words: int,
        documents: DocumentTable,
        rate_hz: float,
        clip_weights: Sequence[ArrayLike] | None = None,
    ) -> MotionIndex:
        """Count every document's words and build the weighted postings.

        Parameters
        ----------
        clip_words : list of int arrays, length n_clips
            Each clip's word sequence (one word per frame at ``rate_hz``), ids in
            ``[0, n_words)``; with ``clip_weights``, (n_frames, m) arrays: each frame's
            ``m`` words (``Vocabulary.transform_soft``).
        n_words : int
            Vocabulary size.
        documents : DocumentTable
            From :func:`make_documents` on the clips' lengths; every range must lie
            inside its clip.
        rate_hz : float
            Analysis frame rate, > 0 (converts frame ranges to seconds).
        clip_weights : list of float arrays or None
            Soft assignment: each frame's words' weights, shaped like ``clip_words``,
            finite and >= 0; ``n_dw`` is then the summed weight of ``w`` in ``d`` (and a
            word is in ``d`` when that sum is > 0). ``None``: one word per frame.

        Returns
        -------
        self : MotionIndex

        Raises
        ------
        ValueError
            On a bad parameter, word id, or document range.
        """
        self._check_params()
        if isinstance(n_words, bool) or not isinstance(n_words, (int, np.integer)) or n_words < 1:
            raise ValueError(f"n_words must be an int >= 1; got {n_words!r}")
        _check_positive("rate_hz", rate_hz)
        words, offsets = _concat_clips(clip_words, n_words, soft=clip_weights is not None)
        weights = None if clip_weights is None else _concat_weights(clip_weights, words.shape)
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

        # Every (word, document) pair, counted with one sort: key = word * N + doc
        # sorts by word then document, which is already the CSR order of postings.
        doc_len = doc_end - doc_start
        frame_doc = np.repeat(np.arange(n_docs), doc_len)
        frame_pos = _ranges(offsets[doc_clip] + doc_start, doc_len)
        if weights is None:
            keys, counts = np.unique(words[frame_pos] * n_docs + frame_doc, return_counts=True)
        else:
            keys, inverse = np.unique(words[frame_pos] * n_docs + frame_doc[:, None], return_inverse=True)
            counts = np.bincount(inverse.ravel(), weights=weights[frame_pos].ravel())
            keys, counts = keys[counts > 0], counts[counts > 0]
        post_word, post_doc = np.divmod(keys, n_docs)

        df = np.bincount(post_word, minlength=n_words)
        idf = np.where(df > 0, np.log(n_docs / np.maximum(df, 1)), 0.0)
        stop = df / n_docs > self.stop_share
        keep = ~stop[post_word] & (idf[post_word] > 0)
        post_word, post_doc, counts = post_word[keep], post_doc[keep], counts[keep]
        v = _term_frequency(self.tf, counts, doc_len, post_doc) * idf[post_word]
        norm = np.sqrt(np.bincount(post_doc, weights=v * v, minlength=n_docs))

        self._set_state(
            idf=idf,
            stop=stop,
            indptr=np.concatenate(([0], np.cumsum(np.bincount(post_word, minlength=n_words)))),
            docs=post_doc,
            weights=v / norm[post_doc],
            doc_clip=doc_clip,
            doc_start_s=doc_start / rate_hz,
            doc_end_s=doc_end / rate_hz,
            n_clips=n_clips,
            rate_hz=rate_hz,
        )
        log.debug(
            "index: %d clips, %d documents, %d words (%d stop), %d postings",
            n_clips, n_docs, n_words, int(stop.sum()), self.docs_.shape[0],
        )
        return self

    @classmethod
    def from_arrays(
        cls,
        *,
        idf: ArrayLike,
        stop: ArrayLike,
        indptr: ArrayLike,
        docs: ArrayLike,
        weights: ArrayLike,
        doc_clip: ArrayLike,
        doc_start_s: ArrayLike,
        doc_end_s: ArrayLike,
        n_clips: int,
        rate_hz: float,
        stop_share: float = 0.5,
        idf_variant: str = "log",
    ) -> MotionIndex:
        """Rebuild a fitted index from its learned arrays (used when loading).

        Arguments are the fitted attributes without the trailing underscore (see
        the class docstring for shapes and dtypes); ``idf_variant`` is the ``idf``
        constructor parameter. Raises ``ValueError`` when they are inconsistent:
        lengths, ``indptr`` monotone from 0 to nnz, posting ids in ``[0, n_docs)``
        and ascending within each word, ``doc_clip`` in ``[0, n_clips)``, finite
        values.
        """
        index = cls(stop_share=stop_share, idf=idf_variant)
        index._check_params()
        idf = np.asarray(idf, dtype=np.float64)
        stop = np.asarray(stop)
        indptr = np.asarray(indptr)
        docs = np.asarray(docs)
        weights = np.asarray(weights, dtype=np.float32)
        doc_clip = np.asarray(doc_clip)
        doc_start_s = np.asarray(doc_start_s, dtype=np.float32)
        doc_end_s = np.asarray(doc_end_s, dtype=np.float32)
        n_words = idf.shape[0] if idf.ndim == 1 else -1
        n_docs = doc_clip.shape[0] if doc_clip.ndim == 1 else -1
        nnz = docs.shape[0] if docs.ndim == 1 else -1
        checks = (
            (n_words >= 1, "idf must be 1-D and non-empty"),
            (stop.dtype == np.bool_ and stop.shape == (n_words,), f"stop must be bool ({n_words},)"),
            (indptr.dtype.kind in "iu" and indptr.shape == (n_words + 1,),
             f"indptr must be ints of shape ({n_words + 1},)"),
            (docs.dtype.kind in "iu" and nnz >= 0, "docs must be a 1-D int array"),
            (weights.shape == (nnz,), f"weights must have shape ({nnz},) like docs"),
            (doc_clip.dtype.kind in "iu" and n_docs >= 1, "doc_clip must be a non-empty 1-D int array"),
            (doc_start_s.shape == doc_end_s.shape == (n_docs,),
             f"doc_start_s and doc_end_s must have shape ({n_docs},) like doc_clip"),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        if not (isinstance(n_clips, (int, np.integer)) and n_clips >= 1):
            raise ValueError(f"n_clips must be an int >= 1; got {n_clips!r}")
        _check_positive("rate_hz", rate_hz)
        if indptr[0] != 0 or indptr[-1] != nnz or (np.diff(indptr) < 0).any():
            raise ValueError(f"indptr must rise monotonically from 0 to nnz={nnz}")
        if nnz and (docs.min() < 0 or docs.max() >= n_docs):
            raise ValueError(f"posting document ids must lie in [0, n_docs={n_docs})")
        # Within a word the ids must strictly ascend; across a word boundary they may drop.
        rises = np.diff(docs.astype(np.int64)) > 0
        rises[indptr[1:-1][(indptr[1:-1] > 0) & (indptr[1:-1] < nnz)] - 1] = True
        if not rises.all():
            raise ValueError("posting document ids must strictly ascend within each word")
        if doc_clip.min() < 0 or doc_clip.max() >= n_clips:
            raise ValueError(f"doc_clip ids must lie in [0, n_clips={n_clips})")
        for name, a in (("idf", idf), ("weights", weights), ("doc_start_s", doc_start_s),
                        ("doc_end_s", doc_end_s)):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds non-finite values")
        index._set_state(idf=idf, stop=stop, indptr=indptr, docs=docs, weights=weights,
                         doc_clip=doc_clip, doc_start_s=doc_start_s, doc_end_s=doc_end_s,
                         n_clips=int(n_clips), rate_hz=rate_hz)
        return index

    # ------------------------------------------------------------------ scoring

    def score_counts(self, counts: ArrayLike) -> NDArray[np.float64]:
        """Cosine score of every document against a word histogram.

        Parameters
        ----------
        counts : (n_words,) non-negative numbers
            Occurrences of each word in the query.

        Returns
        -------
        scores : float64 (n_docs,)
            In [0, 1]; 0 for documents sharing no scored word with the query, and
            all 0 when the query holds only stop words or idf-0 words.
        """
        self._check_fitted()
        c = np.asarray(counts)
        if c.shape != (self.n_words,) or c.dtype.kind not in "fiu":
            raise ValueError(f"counts must be numbers of shape ({self.n_words},); got {c.dtype} {c.shape}")
        c = c.astype(np.float64, copy=False)
        if not np.isfinite(c).all() or (c < 0).any():
            raise ValueError("counts must be finite and non-negative")
        return self._score_counts(c)

    def _score_counts(self, counts: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`score_counts` without validation: float (n_words,), finite, >= 0."""
        q = counts * self._query_idf
        words = np.flatnonzero(q)
        if words.shape[0] == 0:
            return np.zeros(self.n_docs_)
        q = q[words]
        starts = self.indptr_[words]
        lengths = self.indptr_[words + 1] - starts
        # One gather over the query words' posting slices, one weighted bincount:
        # the cost grows with the postings touched, not with n_docs * n_words.
        pos = _ranges(starts, lengths)
        contrib = self.weights_[pos] * np.repeat(q / np.sqrt(q @ q), lengths)
        scores = np.bincount(self.docs_[pos], weights=contrib, minlength=self.n_docs_)
        # float32 weights can carry a cosine of 1 to 1 + 1e-7; keep the documented range.
        return np.minimum(scores, 1.0, out=scores)

    def query(
        self,
        words: ArrayLike,
        top_k: int | None = 10,
        exclude_clip: int | Sequence[int] | None = None,
    ) -> list[Hit]:
        """Rank clips by their best document's cosine score against a word sequence.

        Parameters
        ----------
        words : int array (n_frames,)
            The query's motion words, ids in ``[0, n_words)``.
        top_k : int or None, default 10
            At most this many hits; ``None`` returns every scoring clip.
        exclude_clip : int, sequence of int or None
            Clips left out of the ranking (e.g. the query's own clip).

        Returns
        -------
        list of Hit
            One per clip with a score > 0 (its best document; ties to the lower
            document id, so a whole clip beats its equal segments), best first,
            equal scores by clip id.
        """
        self._check_fitted()
        w = np.asarray(words)
        if w.ndim != 1 or w.dtype.kind not in "iu":
            raise ValueError(f"words must be a 1-D int array; got {w.dtype} {w.shape}")
        if w.shape[0] and (w.min() < 0 or w.max() >= self.n_words):
            raise ValueError(f"word ids must lie in [0, {self.n_words}); got {w.min()}..{w.max()}")
        counts = np.bincount(w.astype(np.int64), minlength=self.n_words).astype(np.float64)
        return self.hits_from_scores(self._score_counts(counts), top_k, exclude_clip)

    def hits_from_scores(
        self,
        scores: ArrayLike,
        top_k: int | None = 10,
        exclude_clip: int | Sequence[int] | None = None,
    ) -> list[Hit]:
        """Rank clips from document scores (float (n_docs,)); see :meth:`query`."""
        self._check_fitted()
        s = np.asarray(scores, dtype=np.float64)
        if s.shape != (self.n_docs_,) or not np.isfinite(s).all():
            raise ValueError(f"scores must be finite with shape ({self.n_docs_},); got {s.shape}")
        if top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer))
                                  or top_k < 1):
            raise ValueError(f"top_k must be an int >= 1 or None; got {top_k!r}")
        excluded = None
        if exclude_clip is not None:
            excluded = np.atleast_1d(np.asarray(exclude_clip))
            if excluded.size and (excluded.dtype.kind not in "iu" or excluded.min() < 0
                                  or excluded.max() >= self.n_clips_):
                raise ValueError(
                    f"exclude_clip must be clip ids in [0, {self.n_clips_}); got {exclude_clip!r}"
                )
        # Documents are kept grouped by clip (ascending doc id within a group): one
        # reduceat gives each clip's best score, and the first position reaching it in
        # each group is the lowest document id with that score.
        grouped = s[self._clip_order]
        best = np.maximum.reduceat(grouped, self._clip_bounds)
        at_best = np.flatnonzero(grouped == best[self._clip_group])
        first = at_best[np.diff(self._clip_group[at_best], prepend=-1) != 0]
        best_doc = np.zeros(self.n_clips_, dtype=np.int64)
        best_doc[self._clip_ids] = self._clip_order[first]
        clip_best = np.zeros(self.n_clips_)
        clip_best[self._clip_ids] = best
        if excluded is not None:
            clip_best[excluded.astype(np.int64)] = 0.0
        candidates = np.flatnonzero(clip_best > 0)
        # Best first, equal scores by clip id (lexsort's last key is the primary one).
        ranked = candidates[np.lexsort((candidates, -clip_best[candidates]))][:top_k]
        starts, ends = self.doc_start_s_[best_doc[ranked]], self.doc_end_s_[best_doc[ranked]]
        return [
            Hit(clip=c, score=v, start_s=a, end_s=b, doc=d)
            for c, v, a, b, d in zip(ranked.tolist(), clip_best[ranked].tolist(), starts.tolist(),
                                     ends.tolist(), best_doc[ranked].tolist())
        ]

    # --------------------------------------------------------------- properties

    @property
    def n_words(self) -> int:
        """Vocabulary size the index was fitted with."""
        self._check_fitted()
        return int(self.idf_.shape[0])

    @property
    def is_fitted(self) -> bool:
        return hasattr(self, "idf_")

    def __repr__(self) -> str:
        return f"MotionIndex(stop_share={self.stop_share!r}, idf={self.idf!r})"

    # ---------------------------------------------------------------- internals

    def _check_params(self) -> None:
        share = self.stop_share
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0 < share <= 1:
            raise ValueError(f"MotionIndex stop_share must be a number in (0, 1]; got {share!r}")
        if self.idf not in IDF_VARIANTS:
            raise ValueError(f"MotionIndex idf must be one of {IDF_VARIANTS}; got {self.idf!r}")
        if getattr(self, "tf", "linear") not in TF_VARIANTS:
            raise ValueError(f"MotionIndex tf must be one of {TF_VARIANTS}; got {self.tf!r}")

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise ValueError("this MotionIndex is not fitted; call fit() or MotionIndex.from_arrays()")

    def _set_state(self, *, idf, stop, indptr, docs, weights, doc_clip, doc_start_s, doc_end_s,
                   n_clips, rate_hz) -> None:
        # Own copies, read-only: the live scorer shares these arrays and must not be
        # able to change them, nor the caller behind our back.
        for name, value, dtype in (
            ("idf_", idf, np.float64), ("stop_", stop, np.bool_), ("indptr_", indptr, np.int64),
            ("docs_", docs, np.int32), ("weights_", weights, np.float32),
            ("doc_clip_", doc_clip, np.int32), ("doc_start_s_", doc_start_s, np.float32),
            ("doc_end_s_", doc_end_s, np.float32),
        ):
            a = np.array(value, dtype=dtype, copy=True)
            a.flags.writeable = False
            setattr(self, name, a)
        self.n_clips_ = int(n_clips)
        self.n_docs_ = int(self.doc_clip_.shape[0])
        self.rate_hz_ = float(rate_hz)
        # Hot-path caches: the query weight of each word (0 for stop words) and the
        # documents grouped by clip for best-document-per-clip ranking.
        self._query_idf = np.where(self.stop_, 0.0, self.idf_)
        self._clip_order = np.argsort(self.doc_clip_, kind="stable")
        sorted_clip = self.doc_clip_[self._clip_order]
        self._clip_bounds = np.flatnonzero(np.diff(sorted_clip, prepend=-1))
        self._clip_ids = sorted_clip[self._clip_bounds]
        # Group number (0 .. n_groups-1) of each grouped document.
        self._clip_group = np.cumsum(np.diff(sorted_clip, prepend=-1) != 0) - 1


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


def _ranges(starts: NDArray[np.integer], lengths: NDArray[np.integer]) -> NDArray[np.int64]:
    """Concatenation of ``arange(s, s + n)`` for each (s, n), without a Python loop."""
    total = int(lengths.sum())
    # Each run of positions is arange(total) shifted by (start - where the run begins).
    run_begin = np.cumsum(lengths) - lengths
    return np.arange(total, dtype=np.int64) + np.repeat(starts - run_begin, lengths)
