"""Exact top-K clips of a query without scoring every document: pruning by per-document score bounds.

:class:`PrunedRanker` answers ``MotionIndex.rank(score_counts(counts), k, excluded)`` (the same
clips, scores, best documents and spans, bit for bit, ties included) while touching only a
small part of the postings once the library is large. It is MaxScore-style term-at-a-time
pruning (Turtle & Flood 1995) with a Cauchy-Schwarz bound per document:

1. The query's words are taken in order of decreasing weight ``q_w``. For the first ``m``
   ("essential") words the partial score ``P_d = sum fl(weight_dw q_w)`` and the partial
   squared norm ``S_d = sum weight_dw^2`` of every document they touch are accumulated.
2. For the remaining words ``R`` no document can gain more than
   ``min(sum_R ub_w, ||q_R|| sqrt(N_d - S_d))``, where ``ub_w = fl(max_d weight_dw q_w)`` and
   ``N_d`` is the document's own squared norm (1 for a fitted index; computed, not assumed).
   ``B_d = P_d`` plus that, widened by a relative ``1e-9`` (far above every rounding
   error of these sums: all terms are >= 0), bounds the exact score from above.
3. ``theta``: the k-th best clip score among a few seed documents (highest ``P_d``),
   scored exactly. At least k clips score ``>= theta``, so no document with
   ``B_d < theta`` can be the best document of a ranked clip. ``m`` grows until documents
   touched by none of the essential words are ruled out as well.
4. The candidates ``B_d >= theta`` are scored exactly from a document-major copy of the
   postings (each document's words ascending, the query's weight 0 for the others: the
   same sums in the same order as ``index_scoring.dense_scores``), then ranked as
   ``index_ranking.ClipRanker`` ranks: clip by best document (lowest id on ties), clips by
   score, then id.

Every clip scoring ``>= theta`` is scored exactly, and these are the only clips a top-K
can hold, so the answer equals the dense one. When pruning cannot pay (few postings,
fewer than k scoring clips, too many candidates) :meth:`PrunedRanker.rank` returns None
and the caller scores densely.

References
----------
Turtle, H., Flood, J. (1995). Query evaluation: strategies and optimizations.
*Information Processing & Management* 31(6).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.index_postings import ranges
from motionwords.daemon.engine.index_ranking import Ranking

__all__ = ["PrunedRanker", "MIN_PRUNED_POSTINGS", "SLACK", "worth_pruning"]

#: Postings of the query's words below which the dense path is used (it is cheaper there).
MIN_PRUNED_POSTINGS = 65_536

#: Relative widening of every bound: rounding errors of sums of <= 1e6 non-negative
#: float64 terms stay below 1e-10 relative, so a bound widened by this is a true bound.
SLACK = 1e-9

#: Share of the query's squared norm taken by the first accumulated words (more follow when
#: theta needs them): fewer words touch fewer documents but bound the rest more loosely.
FIRST_SHARE = 0.3

#: Scores below this never prune (a k-th best clip that low: the dense path answers).
_MIN_THETA = 1e-6


def worth_pruning(n_postings: int) -> bool:
    """True when a query touching ``n_postings`` postings should try the pruned path (dense is cheaper below)."""
    return n_postings >= MIN_PRUNED_POSTINGS


class PrunedRanker:
    """An index's postings arranged for pruned exact top-K queries (built once, read-only).

    Parameters
    ----------
    indptr : int64 (n_words + 1,)
    docs : int32 (nnz,)
        Document ids, ascending within each word.
    weights : float32 (nnz,)
    doc_clip : int32 (n_docs,)
    doc_start_s, doc_end_s : float32 (n_docs,)
        Kept by reference.
    n_clips : int
    """

    def __init__(self, indptr: NDArray[np.int64], docs: NDArray[np.int32], weights: NDArray[np.float32],
                 doc_clip: NDArray[np.int32], doc_start_s: NDArray[np.float32],
                 doc_end_s: NDArray[np.float32], n_clips: int) -> None:
        n_words, n_docs = indptr.shape[0] - 1, doc_clip.shape[0]
        self.n_clips = int(n_clips)
        lengths = np.diff(indptr)
        self._indptr, self._docs, self._weights = indptr, docs, weights
        self._doc_clip, self._start_s, self._end_s = doc_clip, doc_start_s, doc_end_s
        self.n_docs = int(n_docs)
        self._word_max = np.zeros(n_words)
        has = lengths > 0
        if has.any():
            self._word_max[has] = np.maximum.reduceat(weights, indptr[:-1][has]).astype(np.float64)
        # Document-major copy of the postings: a stable sort by document keeps each
        # document's words ascending (the postings are word-major, documents ascending).
        order = np.argsort(docs, kind="stable")
        word_dtype = np.int16 if n_words <= np.iinfo(np.int16).max else np.int32
        self._fwd_word = np.repeat(np.arange(n_words, dtype=word_dtype), lengths)[order]
        self._fwd_weight = weights[order]
        self._fwd_ptr = np.concatenate(([0], np.cumsum(np.bincount(docs, minlength=n_docs)))).astype(np.int64)
        w64 = weights.astype(np.float64)
        # Each document's own squared norm N_d, widened by SLACK (1 for a fitted index).
        doc_sq = np.bincount(docs, weights=w64 * w64, minlength=n_docs)
        self._max_sq = float(doc_sq.max()) if n_docs else 0.0
        self._doc_sq_wide = doc_sq * (1.0 + SLACK)
        self.n_postings = int(docs.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays built here (the index's own are not counted)."""
        return sum(a.nbytes for a in (self._word_max, self._fwd_word, self._fwd_weight, self._fwd_ptr,
                                      self._doc_sq_wide))

    def rank(self, words: NDArray[np.int64], q: NDArray[np.float64], top_k: int,
             exclude: NDArray[np.int64] | None) -> Ranking | None:
        """The top ``top_k`` clips of the query (``index_scoring.query_vector``'s ``words``, ``q``).

        ``exclude``: ids of clips left out, or None. Returns None when the dense path should
        answer instead (the answer would be the same, only slower here).
        """
        starts = self._indptr[words]
        lengths = self._indptr[words + 1] - starts
        if not worth_pruning(int(lengths.sum())):
            return None
        excluded = None
        if exclude is not None:
            excluded = np.zeros(self.n_clips, dtype=np.bool_)
            excluded[exclude] = True
        n_postings = int(lengths.sum())
        order, rest_sq, rest_ub, outside = self._rests(words, q)
        # First the words holding FIRST_SHARE of the query's squared norm; more once theta says how many.
        m = min(words.shape[0], 1 + int(np.count_nonzero(rest_sq[1:] >= (1.0 - FIRST_SHARE) * rest_sq[0])))
        # touched: the documents of the accumulated words' postings (a document once per word).
        touched, partial, sq = self._accumulate(order[:m], starts, lengths, q)
        bound = self._bound(touched, partial, sq, float(rest_sq[m]), float(rest_ub[m]))
        n_seeds, theta = max(4 * top_k, 32), 0.0
        while True:
            # Seeds: the touched documents of highest bound, scored exactly.
            n_picked = min(n_seeds, touched.shape[0])
            if n_picked < touched.shape[0]:
                cut = touched.shape[0] - n_picked
                seeds = np.sort(touched[np.argpartition(bound, cut)[cut:]])
            else:
                seeds = np.sort(touched)
            seeds = seeds[_first_of_runs(seeds)]
            scores = self._exact(seeds, words, q)
            theta = max(theta, self._kth_clip(seeds, scores, top_k, excluded))
            if theta < _MIN_THETA:
                if n_picked == touched.shape[0]:
                    return None  # fewer than top_k clips among the touched documents
                n_seeds *= 4
                continue
            needed = int(np.argmax(outside < theta))  # outside[n] = 0 < theta, so one exists
            if needed > m:
                more, more_partial, more_sq = self._accumulate(order[m:needed], starts, lengths, q)
                touched = np.concatenate((touched, more))
                partial += more_partial
                sq += more_sq
                m = needed
                bound = self._bound(touched, partial, sq, float(rest_sq[m]), float(rest_ub[m]))
                continue
            # Every document that can reach theta is touched. When all of them are seeds (the
            # seeds are the highest bounds, so when no more of them reach it) the seeds answer;
            # else all of them are scored exactly, and they answer.
            reach = bound >= theta / (1.0 + SLACK)
            n_above = int(np.count_nonzero(reach))
            if n_above <= n_picked:
                return self._ranking(seeds, scores, theta, top_k, excluded)
            if n_above * self.n_postings > n_postings * self.n_docs:
                return None  # the candidates hold more postings than the dense path visits
            candidates = np.sort(touched[reach])
            candidates = candidates[_first_of_runs(candidates)]
            return self._ranking(candidates, self._exact(candidates, words, q), theta, top_k, excluded)

    def _rests(self, words: NDArray[np.int64], q: NDArray[np.float64]) -> tuple[
            NDArray[np.intp], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The words by decreasing weight and, for m = 0 .. n, what the words after the first m leave:
        ``rest_sq[m]`` (their squared weights), ``rest_ub[m]`` (their bounds ``ub_w``) and ``outside[m]``
        (what a document touched by none of the first m can score at most, widened)."""
        order = np.argsort(-q, kind="stable")
        q_sq = q[order] * q[order]
        rest_sq = np.append(np.cumsum(q_sq[::-1])[::-1], 0.0)
        rest_ub = np.append(np.cumsum((self._word_max[words] * q)[order][::-1])[::-1], 0.0)
        outside = np.minimum(rest_ub, np.sqrt(rest_sq * self._max_sq)) * (1.0 + SLACK)
        return order, rest_sq, rest_ub, outside

    def _accumulate(self, chosen: NDArray[np.intp], starts: NDArray[np.int64], lengths: NDArray[np.int64],
                    q: NDArray[np.float64]) -> tuple[NDArray[np.int32], NDArray[np.float64], NDArray[np.float64]]:
        """The chosen words' postings: their documents (a document once per word), and per document
        the sum of their contributions ``weight q_w`` and of their squared weights (float64 (n_docs,))."""
        if chosen.shape[0] == 1:
            a = int(starts[chosen[0]])
            b = a + int(lengths[chosen[0]])
            docs, w = self._docs[a:b], self._weights[a:b].astype(np.float64)
            qw = w * q[chosen[0]]
        else:
            docs = np.concatenate([self._docs[int(starts[i]):int(starts[i] + lengths[i])] for i in chosen.tolist()])
            w = np.concatenate([self._weights[int(starts[i]):int(starts[i] + lengths[i])]
                                for i in chosen.tolist()], dtype=np.float64)
            qw = w * np.repeat(q[chosen], lengths[chosen])
        partial = np.bincount(docs, weights=qw, minlength=self.n_docs).astype(np.float64, copy=False)
        sq = np.bincount(docs, weights=np.multiply(w, w, out=w), minlength=self.n_docs).astype(np.float64, copy=False)
        return docs, partial, sq

    def _bound(self, docs: NDArray[np.int32], partial: NDArray[np.float64], sq: NDArray[np.float64],
               rest_sq: float, rest_ub: float) -> NDArray[np.float64]:
        """Bounds of the exact scores of ``docs`` given the accumulated words, before the final (1 + SLACK).

        A document scores at most ``(1 + SLACK)`` times this (see the module doc); the
        widening of ``N_d`` is folded into ``_doc_sq_wide``.
        """
        # take(): much faster than [] with int32 ids, which are cast first.
        left = self._doc_sq_wide.take(docs)
        left -= sq.take(docs)
        np.maximum(left, 0.0, out=left)
        left *= rest_sq
        np.sqrt(left, out=left)
        if rest_ub * rest_ub < rest_sq * self._max_sq:
            np.minimum(left, rest_ub, out=left)
        left += partial.take(docs)
        return np.asarray(left, dtype=np.float64)

    def _kth_clip(self, docs: NDArray[np.integer], scores: NDArray[np.float64], top_k: int,
                  excluded: NDArray[np.bool_] | None) -> float:
        """The top_k-th best clip score among ``docs`` (exact scores; 0.0 when fewer than top_k clips score)."""
        best = np.zeros(self.n_clips)
        np.maximum.at(best, self._doc_clip.take(docs), scores)
        if excluded is not None:
            best[excluded] = 0.0
        best = best[best > 0]
        if best.shape[0] < top_k:
            return 0.0
        return float(np.partition(best, best.shape[0] - top_k)[best.shape[0] - top_k])

    def _exact(self, docs: NDArray[np.integer], words: NDArray[np.int64],
               q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact scores of ``docs`` (ascending), as ``dense_scores`` gives them."""
        starts = self._fwd_ptr[docs]
        lengths = self._fwd_ptr[docs + 1] - starts
        pos = ranges(starts, lengths)
        q_dense = np.zeros(self._word_max.shape[0])
        q_dense[words] = q
        # Each document's words ascending; words outside the query add fl(w * 0) = 0.0,
        # which leaves a sum of non-negative terms unchanged.
        contrib = self._fwd_weight[pos] * q_dense.take(self._fwd_word[pos])
        run = np.repeat(np.arange(docs.shape[0]), lengths)
        scores = np.bincount(run, weights=contrib, minlength=docs.shape[0]).astype(np.float64, copy=False)
        return np.minimum(scores, 1.0, out=scores)

    def _ranking(self, docs: NDArray[np.integer], scores: NDArray[np.float64], theta: float, top_k: int,
                 excluded: NDArray[np.bool_] | None) -> Ranking:
        """``ClipRanker.rank`` over the candidates: every clip scoring >= theta is among them, exactly."""
        clips = self._doc_clip[docs].astype(np.int64)
        keep = scores >= theta
        if excluded is not None:
            keep &= ~excluded[clips]
        ids, scores, clips = docs[keep].astype(np.int64), scores[keep], clips[keep]
        # By clip, best score first, then the lowest document id: the first row of a clip is its best.
        by_clip = np.lexsort((ids, -scores, clips))
        first = by_clip[np.diff(clips[by_clip], prepend=-1) != 0]
        clips, scores, ids = clips[first], scores[first], ids[first]
        top = np.lexsort((clips, -scores))[:top_k]
        ids = ids[top]
        return Ranking(clips=clips[top], scores=scores[top], docs=ids, start_s=self._start_s[ids],
                       end_s=self._end_s[ids])


def _first_of_runs(ids: NDArray[np.integer]) -> NDArray[np.bool_]:
    """True at the first of each run of equal values of ``ids`` (``np.diff(ids, prepend=-1) != 0`` for ids >= 0)."""
    keep = np.empty(ids.shape[0], dtype=np.bool_)
    keep[:1] = True
    np.not_equal(ids[1:], ids[:-1], out=keep[1:])
    return keep
