"""Ranking clips from document scores: each clip's best document, best clips first.

A query scores every document (``MotionIndex.score_counts``); a clip's score is its best
document's, the tie going to the lower document id (so a whole clip beats its equal
segments), and clips rank by score, equal scores by clip id. :class:`ClipRanker` holds the
documents grouped by clip and does this with a few array passes
(:meth:`ClipRanker.rank_scores`): the per-clip maxima, then the top ``k`` by partition (exact
under ties: the same clips as a full sort), and the best document and span of the ranked
clips (on a small library, or with many clips ranked, the best document of every clip in
four passes, the lowest id at each clip's maximum). :class:`Ranking` is the answer as arrays;
:class:`Hit` one row of it as a record. Scoring lives in ``index.py``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.index_postings import ranges

__all__ = ["Hit", "Ranking", "ClipRanker", "ALL_DOCS_UP_TO"]

#: Documents up to which :meth:`ClipRanker.rank_scores` finds the best document of every clip
#: even for a few ranked clips (four passes over the documents cost less than gathering the
#: ranked clips' documents below some tens of thousands).
ALL_DOCS_UP_TO = 16_384


class Hit(NamedTuple):
    """One clip's best-scoring document for a query (an immutable record).

    A named tuple rather than a frozen dataclass: a ranking of every clip builds one per
    clip, and a tuple is built several times faster.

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


@dataclass(frozen=True, slots=True, eq=False)
class Ranking:
    """Ranked clips as arrays, best first (equal scores by clip id); ``len`` = number ranked.

    Attributes
    ----------
    clips : int64 (n,)
    scores : float64 (n,)
        Each clip's best document score, > 0.
    docs : int64 (n,)
        That document (the lowest id among equal best scores).
    start_s, end_s : float32 (n,)
        Its span within the clip, seconds.
    """

    clips: NDArray[np.int64]
    scores: NDArray[np.float64]
    docs: NDArray[np.int64]
    start_s: NDArray[np.float32]
    end_s: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.clips.shape[0])

    def hits(self) -> list[Hit]:
        """The ranking as :class:`Hit` records (one Python object per ranked clip)."""
        # tuple.__new__ on each row: what Hit(*row) does, without its per-call argument handling.
        make = functools.partial(tuple.__new__, Hit)
        return list(map(make, zip(self.clips.tolist(), self.scores.tolist(), self.start_s.tolist(),
                                  self.end_s.tolist(), self.docs.tolist())))


class ClipRanker:
    """The documents of an index grouped by clip, for best-document-per-clip ranking.

    Parameters
    ----------
    doc_clip : int (n_docs,)
        Clip of each document, in ``[0, n_clips)``.
    doc_start_s, doc_end_s : float32 (n_docs,)
        Document spans (kept by reference, not copied).
    n_clips : int
    """

    def __init__(self, doc_clip: NDArray[np.integer], doc_start_s: NDArray[np.float32],
                 doc_end_s: NDArray[np.float32], n_clips: int) -> None:
        self.n_clips = int(n_clips)
        self._start_s, self._end_s = doc_start_s, doc_end_s
        # Documents grouped by clip, ascending document id within a group.
        self._order = np.argsort(doc_clip, kind="stable")
        sorted_clip = doc_clip[self._order]
        self._bounds = np.flatnonzero(np.diff(sorted_clip, prepend=-1))
        self._group_clip = sorted_clip[self._bounds].astype(np.int64)
        self._group_size = np.diff(np.append(self._bounds, sorted_clip.shape[0]))
        # Group of each clip (-1: a clip without documents, which never scores).
        self._clip_group = np.full(self.n_clips, -1, dtype=np.int64)
        self._clip_group[self._group_clip] = np.arange(self._group_clip.shape[0])
        # Shortcuts for rank_scores: documents already grouped (no gather), every clip a group.
        self._grouped = bool((self._order == np.arange(self._order.shape[0])).all())
        self._every_clip = self._group_clip.shape[0] == self.n_clips
        self._n_docs = int(self._order.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of the grouping arrays (the spans are the index's own, not counted)."""
        return sum(a.nbytes for a in (self._order, self._bounds, self._group_clip, self._group_size,
                                      self._clip_group))

    def clip_best(self, scores: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each clip's best document score, float64 (n_clips,) (0 for a clip without documents)."""
        return self._clip_best(np.maximum.reduceat(self._by_group(scores), self._bounds))

    def rank(self, scores: NDArray[np.float64], clip_best: NDArray[np.float64], top_k: int | None) -> Ranking:
        """The clips with ``clip_best > 0``, best first, at most ``top_k``; spans from ``scores``."""
        clips = _top(clip_best, top_k)
        if clips.shape[0] > self.n_clips // 8:
            grouped = self._by_group(scores)
            docs = self._per_clip_docs(grouped, np.maximum.reduceat(grouped, self._bounds))[clips]
        else:
            docs = self._best_docs(scores, clip_best, clips)
        return Ranking(clips=clips, scores=clip_best[clips], docs=docs, start_s=self._start_s[docs],
                       end_s=self._end_s[docs])

    def rank_scores(self, scores: NDArray[np.float64], top_k: int | None,
                    excluded: NDArray[np.int64] | None) -> Ranking:
        """``rank(scores, clip_best(scores) with the excluded clips at 0, top_k)``, in fewer passes."""
        grouped = self._by_group(scores)
        group_best = np.maximum.reduceat(grouped, self._bounds)
        clip_best = self._clip_best(group_best.copy() if excluded is not None else group_best)
        if excluded is not None:
            clip_best[excluded] = 0.0
        clips = _top(clip_best, top_k)
        if clips.shape[0] > self.n_clips // 8 or self._n_docs <= ALL_DOCS_UP_TO:
            docs = self._per_clip_docs(grouped, group_best)[clips]
        else:
            docs = self._best_docs(scores, clip_best, clips)
        return Ranking(clips=clips, scores=clip_best[clips], docs=docs, start_s=self._start_s[docs],
                       end_s=self._end_s[docs])

    def _by_group(self, scores: NDArray[np.float64]) -> NDArray[np.float64]:
        """The scores in group order (by clip, ascending document id within a clip)."""
        return scores if self._grouped else scores[self._order]

    def _clip_best(self, group_best: NDArray[np.float64]) -> NDArray[np.float64]:
        """Group maxima -> per clip, 0 for a clip without documents (``group_best`` itself when every clip has some)."""
        if self._every_clip:
            return group_best
        best = np.zeros(self.n_clips)
        best[self._group_clip] = group_best
        return best

    def _per_clip_docs(self, grouped: NDArray[np.float64], group_best: NDArray[np.float64]) -> NDArray[np.int64]:
        """The best document of every clip with documents (the lowest id reaching its maximum), by clip."""
        # Ids ascend within a group: the smallest id among those at the group's maximum is
        # the first of them, as a scan of the group would find it.
        at_best = grouped == np.repeat(group_best, self._group_size)
        first = np.minimum.reduceat(np.where(at_best, self._order, self._n_docs), self._bounds)
        if self._every_clip:
            return first
        docs = np.zeros(self.n_clips, dtype=np.int64)
        docs[self._group_clip] = first
        return docs

    def _best_docs(self, scores: NDArray[np.float64], clip_best: NDArray[np.float64],
                   clips: NDArray[np.int64]) -> NDArray[np.int64]:
        # The first position of each ranked clip's group reaching its best score: the lowest
        # document id with that score (ids ascend within a group).
        groups = self._clip_group[clips]
        lengths = self._group_size[groups]
        pos = ranges(self._bounds[groups], lengths)
        docs = self._order[pos]
        at_best = np.flatnonzero(scores[docs] == np.repeat(clip_best[clips], lengths))
        run = np.repeat(np.arange(clips.shape[0]), lengths)[at_best]
        first = at_best[np.diff(run, prepend=-1) != 0]
        return docs[first].astype(np.int64)


def _top(values: NDArray[np.float64], top_k: int | None) -> NDArray[np.int64]:
    """Ids with ``values > 0``, largest first, equal values by id; at most ``top_k``.

    The same ids in the same order as a full sort truncated to ``top_k``: when fewer than
    all are wanted, the ``top_k``-th largest value ``t`` is found by partition; every id
    above ``t`` is in, and of those equal to ``t`` the lowest ids fill the rest.
    """
    candidates = np.flatnonzero(values > 0)
    v = values[candidates]
    if top_k is not None and top_k < candidates.shape[0]:
        threshold = np.partition(v, v.shape[0] - top_k)[v.shape[0] - top_k]
        above = v > threshold
        ties = np.flatnonzero(v == threshold)[: top_k - int(np.count_nonzero(above))]
        keep = np.concatenate((np.flatnonzero(above), ties))
        keep.sort()
        candidates, v = candidates[keep], v[keep]
    # Best first, equal values by id: the ids ascend, and a stable sort keeps equal values in that order.
    return candidates[np.argsort(-v, kind="stable")].astype(np.int64, copy=False)
