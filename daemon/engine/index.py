"""The TF-IDF inverted index over motion-word documents, its stop list and its queries.

Documents are whole clips and overlapping fixed-length segments of clips;
:class:`MotionIndex` counts each document's motion words, weights them by TF-IDF,
keeps the L2-normalised weights as postings grouped by word (CSR arrays) and scores a
query histogram against every document by cosine similarity, touching only the
postings of the query's words (Zhang 2008; ``index_scoring.py``), then ranks clips by their
best document (``index_ranking.py``: :class:`Ranking` arrays, :class:`Hit` records). A top-K
query by :meth:`MotionIndex.rank_counts` gives the same answer without scoring every
document of a large library (``index_topk.py``: exact pruning by score bounds). Cutting clips into
documents lives in ``documents.py``
(:func:`~motionwords.daemon.engine.documents.make_documents`), counting the documents' words
into postings and checking loaded arrays in ``index_postings.py``, turning frames into words
in ``assign.py``, the live sliding-window scorer in ``scoring.py``/``window.py`` and saving
an index in ``store.py``.

References
----------
Zhang, Z. (2008). *Content-based Motion Retrieval Using Vector Space Model*.
Master's thesis, Massachusetts Institute of Technology.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.documents import DocumentTable
from motionwords.daemon.engine.index_postings import (
    BM25_B,
    BM25_K1,
    TF_VARIANTS,
    IndexArrays,
    count_postings,
)
from motionwords.daemon.engine.index_ranking import ClipRanker, Hit, Ranking
from motionwords.daemon.engine.index_scoring import checked_counts, checked_rank_args, dense_scores, query_vector
from motionwords.daemon.engine.index_topk import PrunedRanker, worth_pruning

__all__ = ["Hit", "Ranking", "MotionIndex", "IndexArrays", "IDF_VARIANTS", "TF_VARIANTS", "BM25_K1", "BM25_B"]

log = logging.getLogger(__name__)

#: Accepted values of ``MotionIndex(idf=...)``.
IDF_VARIANTS: tuple[str, ...] = ("log",)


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
    _pruned_ranker: PrunedRanker | None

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
        self._set_state(count_postings(clip_words, n_words, documents, rate_hz, clip_weights,
                                       self.stop_share, self.tf))
        log.debug(
            "index: %d clips, %d documents, %d words (%d stop), %d postings",
            self.n_clips_, self.n_docs_, self.n_words, int(self.stop_.sum()), self.docs_.shape[0],
        )
        return self

    @classmethod
    def from_arrays(cls, arrays: IndexArrays, *, stop_share: float = 0.5, idf_variant: str = "log") -> MotionIndex:
        """Rebuild a fitted index from its learned arrays (used when loading).

        ``arrays`` holds the fitted attributes without the trailing underscore (see the
        class docstring for shapes and dtypes); ``idf_variant`` is the ``idf`` constructor
        parameter. Raises ``ValueError`` when they are inconsistent
        (:meth:`IndexArrays.checked`).
        """
        index = cls(stop_share=stop_share, idf=idf_variant)
        index._check_params()
        index._set_state(arrays.checked())
        return index

    @property
    def arrays(self) -> IndexArrays:
        """The learned arrays (read-only views of the attributes), as :meth:`from_arrays` takes them."""
        self._check_fitted()
        return IndexArrays(idf=self.idf_, stop=self.stop_, indptr=self.indptr_, docs=self.docs_,
                           weights=self.weights_, doc_clip=self.doc_clip_, doc_start_s=self.doc_start_s_,
                           doc_end_s=self.doc_end_s_, n_clips=self.n_clips_, rate_hz=self.rate_hz_)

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
        return self._score_counts(checked_counts(counts, self.n_words))

    def _score_counts(self, counts: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`score_counts` without validation: float (n_words,), finite, >= 0."""
        words, q = query_vector(counts, self._query_idf)
        return dense_scores(self.indptr_, self.docs_, self.weights_, words, q, self.n_docs_)

    def rank_counts(self, counts: ArrayLike, top_k: int | None = 10,
                    exclude_clip: int | Sequence[int] | None = None) -> Ranking:
        """``rank(score_counts(counts), top_k, exclude_clip)``: the same answer, bit for bit and tie for tie.

        With a ``top_k``, a large library is answered by pruning (``index_topk.py``): only the
        documents whose score bound reaches the ``top_k``-th clip are scored. ``None`` ranks densely.
        """
        self._check_fitted()
        c = checked_counts(counts, self.n_words)
        top_k, excluded = checked_rank_args(top_k, exclude_clip, self.n_clips_)
        words, q = query_vector(c, self._query_idf)
        if top_k is not None and worth_pruning(int((self.indptr_[words + 1] - self.indptr_[words]).sum())):
            got = self._pruned().rank(words, q, top_k, excluded)
            if got is not None:
                return got
        return self._rank(dense_scores(self.indptr_, self.docs_, self.weights_, words, q, self.n_docs_),
                          top_k, excluded)

    def hits_from_counts(self, counts: ArrayLike, top_k: int | None = 10,
                         exclude_clip: int | Sequence[int] | None = None) -> list[Hit]:
        """:meth:`rank_counts` as :class:`Hit` records (what :meth:`query` returns)."""
        return self.rank_counts(counts, top_k, exclude_clip).hits()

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
        return self.hits_from_counts(counts, top_k, exclude_clip)

    def hits_from_scores(
        self,
        scores: ArrayLike,
        top_k: int | None = 10,
        exclude_clip: int | Sequence[int] | None = None,
    ) -> list[Hit]:
        """Rank clips from document scores (float (n_docs,)); see :meth:`query`."""
        return self.rank(scores, top_k, exclude_clip).hits()

    def rank(
        self,
        scores: ArrayLike,
        top_k: int | None = 10,
        exclude_clip: int | Sequence[int] | None = None,
    ) -> Ranking:
        """:meth:`hits_from_scores` as arrays (no Python object per ranked clip).

        Parameters
        ----------
        scores : float (n_docs,)
            Document scores, finite (:meth:`score_counts`).
        top_k, exclude_clip
            As :meth:`query`.

        Returns
        -------
        Ranking
            ``clips``, ``scores``, ``docs``, ``start_s``, ``end_s`` of the ranked clips, in the
            order and with the values of :meth:`query`'s hits.
        """
        self._check_fitted()
        s = np.asarray(scores, dtype=np.float64)
        if s.shape != (self.n_docs_,) or not np.isfinite(s).all():
            raise ValueError(f"scores must be finite with shape ({self.n_docs_},); got {s.shape}")
        top_k, excluded = checked_rank_args(top_k, exclude_clip, self.n_clips_)
        return self._rank(s, top_k, excluded)

    def _rank(self, scores: NDArray[np.float64], top_k: int | None, excluded: NDArray[np.int64] | None) -> Ranking:
        return self._ranker.rank_scores(scores, top_k, excluded)

    def _pruned(self) -> PrunedRanker:
        """The pruned top-K ranker, built on first use (a document-major copy of the postings)."""
        pruned = self._pruned_ranker
        if pruned is None:
            pruned = PrunedRanker(self.indptr_, self.docs_, self.weights_, self.doc_clip_, self.doc_start_s_,
                                  self.doc_end_s_, self.n_clips_)
            self._pruned_ranker = pruned
        return pruned

    # --------------------------------------------------------------- properties

    @property
    def n_words(self) -> int:
        """Vocabulary size the index was fitted with."""
        self._check_fitted()
        return int(self.idf_.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory of the fitted index: its arrays and the query caches, bytes."""
        self._check_fitted()
        own = sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))
        pruned = 0 if self._pruned_ranker is None else self._pruned_ranker.nbytes
        return own + self._ranker.nbytes + pruned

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

    def _set_state(self, arrays: IndexArrays) -> None:
        # Own copies, read-only: the live scorer shares these arrays and must not be
        # able to change them, nor the caller behind our back.
        for name, value, dtype in (
            ("idf_", arrays.idf, np.float64), ("stop_", arrays.stop, np.bool_), ("indptr_", arrays.indptr, np.int64),
            ("docs_", arrays.docs, np.int32), ("weights_", arrays.weights, np.float32),
            ("doc_clip_", arrays.doc_clip, np.int32), ("doc_start_s_", arrays.doc_start_s, np.float32),
            ("doc_end_s_", arrays.doc_end_s, np.float32),
        ):
            a = np.array(value, dtype=dtype, copy=True)
            a.flags.writeable = False
            setattr(self, name, a)
        n_clips, rate_hz = arrays.n_clips, arrays.rate_hz
        self.n_clips_ = int(n_clips)
        self.n_docs_ = int(self.doc_clip_.shape[0])
        self.rate_hz_ = float(rate_hz)
        # Hot-path caches: the query weight of each word (0 for stop words) and the
        # documents grouped by clip for best-document-per-clip ranking.
        self._query_idf = np.where(self.stop_, 0.0, self.idf_)
        self._ranker = ClipRanker(self.doc_clip_, self.doc_start_s_, self.doc_end_s_, self.n_clips_)
        self._pruned_ranker = None
