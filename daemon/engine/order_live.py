"""The live window's order re-ranking: one stream's reduced frames, and each hop's candidates re-ordered.

:class:`LiveOrder` reduces a stream's feature rows as :class:`~motionwords.daemon.engine.
order.OrderReranker` reduced the library, and :func:`rerank_top` re-orders a hop's
``TopK`` by subsequence DTW of the window against the stretch of each candidate around its
best document, fused with the cosine (``rerank.fuse``). :meth:`LiveOrder.events_top` says
which of the two orders the matcher's start/end events follow (``rerank.live_events``): its
hysteresis was tuned on the cosine's candidates, so ``"cosine"`` keeps the events of the
plain window while a stage sees the re-ordered ranking.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.order import LIVE_EVENTS, OrderReranker
from motionwords.daemon.engine.order_dtw import batch_dtw
from motionwords.daemon.engine.rerank import fuse
from motionwords.daemon.engine.scoring_tables import TopK

__all__ = ["LiveOrder", "rerank_top"]


class LiveOrder:
    """One stream's order-aware re-ranking of each hop's candidates (subsequence DTW).

    Feature rows are pushed as they arrive (:meth:`push`); every ``step`` rows become one
    reduced frame, and the last ``window_frames`` of them (the live window's span) are the
    query. :meth:`order` scores candidates against the stretch of each clip around its best
    document (the document's span widened by one window on each side), and returns the
    fused order.

    Parameters
    ----------
    reranker : OrderReranker
        Fitted on the engine's library, shared by every stream.
    window_frames : int
        Source frames of the live window (``window_s * rate_hz``).
    events : {"cosine", "reranked"}
        What :meth:`events_top` picks (``rerank.live_events`` of the daemon's config).
    """

    def __init__(self, reranker: OrderReranker, window_frames: int, events: str = "cosine") -> None:
        self.reranker = reranker
        self.events = events
        if self.events not in LIVE_EVENTS:
            raise ValueError(f"events must be one of {', '.join(LIVE_EVENTS)}; got {self.events!r}")
        self.n_keep = max(2, -(-int(window_frames) // reranker.step))
        self._ring = np.zeros((self.n_keep, reranker.axes_.shape[1]))
        self._n_reduced = 0
        self._acc = np.zeros(reranker.axes_.shape[1])
        self._n_acc = 0

    def events_top(self, cosine: TopK, reranked: TopK) -> TopK:
        """The hop's candidates the matcher's events follow: ``reranked`` (:func:`rerank_top` of
        ``cosine``) or, with ``events = "cosine"``, ``cosine`` itself. Both hold the same
        scores in the same places; only the clips (and their documents) differ."""
        return cosine if self.events == "cosine" else reranked

    def reset(self) -> None:
        self._n_reduced = 0
        self._acc[:] = 0.0
        self._n_acc = 0

    def push(self, rows: ArrayLike) -> None:
        """Feature rows (n, n_features) at the source rate, oldest first."""
        step = self.reranker.step
        for r in self.reranker.reduce_rows(np.atleast_2d(rows)):
            self._acc += r
            self._n_acc += 1
            if self._n_acc == step:
                self._ring[self._n_reduced % self.n_keep] = self._acc / step
                self._n_reduced += 1
                self._acc[:] = 0.0
                self._n_acc = 0

    def query(self) -> NDArray[np.float64]:
        """The reduced frames held, oldest first: float64 (<= n_keep, dims)."""
        n = min(self._n_reduced, self.n_keep)
        idx = (np.arange(self._n_reduced - n, self._n_reduced)) % self.n_keep
        return self._ring[idx]

    def order(self, clips: ArrayLike, scores: ArrayLike, spans_s: ArrayLike | None = None,
              rate_hz: float | None = None) -> NDArray[np.intp]:
        """Positions of the candidates, best first (identity while fewer than 2 reduced frames).

        Parameters
        ----------
        clips : int (k,)
            Candidate clip ids, best cosine first.
        scores : float (k,)
            Their cosines.
        spans_s : float (k, 2) or None
            Start and end seconds of each candidate's best document (None: the whole clip).
        rate_hz : float or None
            Source rate, to turn ``spans_s`` into frames (needed with ``spans_s``).
        """
        c = np.asarray(clips, dtype=np.intp)
        s = np.asarray(scores, dtype=np.float64)
        q = self.query()
        k = min(self.reranker.params.n_candidates, c.shape[0])
        if k < 2 or q.shape[0] < 2:
            return np.arange(c.shape[0])
        r = self.reranker
        lengths = r.lengths_[c[:k]]
        starts = np.zeros(k, dtype=np.intp)
        if spans_s is not None and rate_hz is not None:
            span = np.minimum(np.asarray(spans_s, dtype=np.float64)[:k] * (rate_hz / r.step), 1e9)
            starts = np.clip(np.floor(span[:, 0]).astype(np.intp) - self.n_keep, 0, lengths - 1)
            ends = np.clip(np.ceil(span[:, 1]).astype(np.intp) + self.n_keep, starts + 1, lengths)
            lengths = ends - starts
        width = int(lengths.max())
        idx = np.minimum(starts[:, None] + np.arange(width)[None, :], r.seqs_.shape[1] - 1)
        seqs = r.seqs_[c[:k, None], idx]
        cost = batch_dtw(q, seqs, lengths, None, subsequence=True) / q.shape[0]
        head = fuse(s[:k], cost, r.params.fusion, r.params.alpha)
        return np.concatenate([head, np.arange(k, c.shape[0])])


def rerank_top(live: LiveOrder, top: TopK, doc_start_s: NDArray[np.floating] | None,
               doc_end_s: NDArray[np.floating] | None, rate_hz: float) -> TopK:
    """A live hop's candidates (``WindowScorer.top``) re-ordered by :meth:`LiveOrder.order`.

    Each candidate is compared around its best document's span (``ScoringTables.doc_start_s``
    / ``doc_end_s``; the whole clip when they are None or the document is -1). Clips and
    their documents move; the scores stay where they were, the hop's cosines best first (a
    ranking's scores never increase, SPEC 4.2, and the matcher's thresholds keep their
    meaning): each clip takes the place the fusion gives it, and that place's score.
    """
    spans = None
    if doc_start_s is not None and doc_end_s is not None and top.docs.shape[0]:
        docs = top.docs
        whole = docs < 0
        safe = np.where(whole, 0, docs)
        spans = np.stack([np.where(whole, 0.0, doc_start_s[safe]),
                          np.where(whole, np.inf, doc_end_s[safe])], axis=1).astype(np.float64)
    perm = live.order(top.clips, top.scores, spans, rate_hz)
    return TopK(top.clips[perm], top.scores, top.docs[perm])
