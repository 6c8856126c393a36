"""Live scoring: the incremental cosine of a stream's word histogram with every document.

:class:`IncrementalScorer` keeps one (optionally soft-weighted) word histogram's cosine with
every document up to date one word at a time (Zhang 2008's tf-idf vector-space model, see its
docstring for the exact formula) and ranks clips as a ``TopK`` over the index's
``ScoringTables``. Which words enter and leave, and when, is the window's business.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.scoring_tables import (
    SMALL_UPDATE,
    ScoringTables,
    TopK,
    as_weights,
    as_word_ids,
    clip_best,
    top_k,
)

__all__ = ["IncrementalScorer", "RESYNC_EVERY", "SMALL_UPDATE", "as_word_ids", "as_weights"]

log = logging.getLogger(__name__)

#: Entries (hard words, or soft words with their weights) per resync: rebuilding ``dot``
#: costs O(nnz + n_docs) (0.26 ms for 72k postings, tests/bench/bench_window.py's index),
#: so every 10k entries it adds about 0.03 us per entry, while drift stays near 1e-13 (see IncrementalScorer).
RESYNC_EVERY = 10_000

#: Soft-word changes whose dot scatters wait for one np.add.at (IncrementalScorer._flush) at
#: most: a hop's worth of a full window (3 frames of 9 words in and 9 out) and more.
PENDING_MAX = 64

#: Weight a soft removal may exceed the histogram by before it is refused: the summed
#: float weights drift by ~1e-16 per update, far below this, far above nothing.
_WEIGHT_SLACK = 1e-6


class IncrementalScorer:
    """Cosine of a changing (weighted) word histogram against every document, updated per word.

    With ``c`` the histogram and ``W_dw`` the document's L2-normalised tf-idf
    component for word ``w`` (as ``index.py`` builds it)::

        dot_d   = sum_w c_w idf_w W_dw
        sq_norm = sum_{w not stop} (c_w idf_w)^2
        score_d = dot_d / sqrt(sq_norm)        (0 when no held word has weight)

    is the cosine between the query's tf-idf vector and document ``d`` (the query's
    tf factor ``1/len`` cancels). ``c_w`` is the summed weight of the held entries of
    word ``w``: 1 per entry for hard words (one word per frame, ``Vocabulary.transform``),
    the soft-assignment weights otherwise (``Vocabulary.transform_soft``, as
    ``MotionIndex.fit(clip_weights=...)`` counts documents). An entry of weight ``a``
    changes ``c_w`` by ``a``, so only the word's postings change ``dot`` (by
    ``a idf_w W_dw``), and ``sq_norm`` moves in O(1) by
    ``idf_w^2 ((c+a)^2 - c^2) = idf_w^2 a (2c + a)``.

    State: ``counts`` float64 (n_words,), ``dot`` float64 (n_docs,) and ``sq_norm``
    float64 as above, plus ``n_weighted``, the exact number of held entries of weight
    > 0 whose word is not a stop word and has ``idf_w > 0`` (the only ones that reach
    ``dot`` or ``sq_norm``): when it is 0 the scores are exactly 0, whatever float
    residue the incremental sums carry (that residue over a residual ``sqrt(sq_norm)``
    would otherwise be garbage of any size).

    Why resync: each update adds or subtracts float64 values, but the rounding depends
    on what ``dot`` already holds, so the error does not cancel and random-walks
    upwards (a 120 Hz stream makes 20 million updates a day). Soft weights make
    ``counts`` drift too (``0.1 + 0.2 - 0.1 - 0.2 != 0``). Every ``resync_every``
    entries ``counts``, ``dot``, ``sq_norm`` and ``n_weighted`` are rebuilt
    (O(nnz + n_docs)) from ``contents``, the exact multiset the histogram should hold
    (a window's ring), which bounds the drift to that many updates. Without
    ``contents`` the rebuild starts from ``counts``, exact for hard words (whole
    numbers in float64) but carrying the drift of soft ones.

    Parameters
    ----------
    tables : ScoringTables
    resync_every : int or None
        Entries between rebuilds; None switches resync off.
    contents : callable or None
        ``contents() -> (words, weights)``: the held entries, int ids (n,) or (n, m)
        and float weights of the same shape (None: weight 1 each).

    Examples
    --------
    >>> t = ScoringTables(idf=[1.0, 2.0], stop=[False, False], indptr=[0, 1, 2],
    ...                   docs=[0, 1], weights=[1.0, 1.0], doc_clip=[0, 1], n_clips=2)
    >>> s = IncrementalScorer(t)
    >>> s.add(1)
    >>> s.scores().tolist()
    [0.0, 1.0]
    >>> s.update([0], [1], entering_weights=[0.5], leaving_weights=[0.5])
    >>> s.counts.tolist()
    [0.5, 0.5]
    """

    def __init__(self, tables: ScoringTables, resync_every: int | None = RESYNC_EVERY,
                 contents: Callable[[], tuple[ArrayLike, ArrayLike | None]] | None = None) -> None:
        if resync_every is not None and (int(resync_every) != resync_every or resync_every < 1):
            raise ValueError(f"resync_every must be a positive integer or None; got {resync_every!r}")
        self.tables = tables
        self.resync_every = None if resync_every is None else int(resync_every)
        self.contents = contents
        self._counts = np.zeros(tables.n_words, dtype=np.float64)
        self._dot = np.zeros(tables.n_docs, dtype=np.float64)
        self._sq_norm = 0.0
        self._n_weighted = 0
        self._since_resync = 0
        # Per-word lookups as Python lists/tuples: the hot path indexes them per word.
        self._weighted_mask = tables.sq_coef > 0
        self._weighted = self._weighted_mask.tolist()
        self._sq_coef = tables.sq_coef.tolist()
        self._word_docs = tables.word_docs
        self._word_values = tables.word_values
        self._n_postings = np.diff(tables.indptr).tolist()
        self._clear_pending()  # the soft updates' deferred dot scatters (_flush)

    # -- state ------------------------------------------------------------------
    @property
    def counts(self) -> NDArray[np.float64]:
        """float64 (n_words,), read-only view of the (weighted) histogram."""
        view = self._counts.view()
        view.flags.writeable = False
        return view

    @property
    def dot(self) -> NDArray[np.float64]:
        """float64 (n_docs,), read-only view of ``sum_w c_w idf_w W_dw``."""
        self._flush()
        view = self._dot.view()
        view.flags.writeable = False
        return view

    @property
    def sq_norm(self) -> float:
        """``sum_{w not stop} (c_w idf_w)^2``."""
        return self._sq_norm

    @property
    def n_weighted(self) -> int:
        """Held entries of weight > 0 whose word is neither a stop word nor of idf 0."""
        return self._n_weighted

    def reset(self) -> None:
        """Empty the histogram."""
        self._counts[:] = 0.0
        self._clear_pending()
        self._dot[:] = 0.0
        self._sq_norm = 0.0
        self._n_weighted = 0
        self._since_resync = 0

    def resync(self) -> None:
        """Rebuild the state from ``contents`` (or from ``counts`` without it), O(nnz + n_docs)."""
        t = self.tables
        if self.contents is not None:
            words, weights = self.contents()
            ids = np.asarray(words, dtype=np.intp).ravel()
            if weights is None:
                self._counts[:] = np.bincount(ids, minlength=t.n_words)
                self._n_weighted = int(np.count_nonzero(self._weighted_mask[ids]))
            else:
                w = np.asarray(weights, dtype=np.float64).ravel()
                self._counts[:] = np.bincount(ids, weights=w, minlength=t.n_words)
                self._n_weighted = int(np.count_nonzero(self._weighted_mask[ids] & (w > 0.0)))
        c = self._counts
        self._flush()
        fresh = np.bincount(t.docs, weights=c[t.posting_word] * t.values, minlength=t.n_docs)
        if log.isEnabledFor(logging.DEBUG) and fresh.size:
            log.debug("resync after %d entries: dot drifted by %.3g", self._since_resync,
                      float(np.max(np.abs(fresh - self._dot))))
        self._dot[:] = fresh
        self._sq_norm = float(np.dot(t.sq_coef, c * c))
        self._since_resync = 0

    # -- updates ----------------------------------------------------------------
    def add(self, word: int) -> None:
        """Count one more occurrence of ``word`` (weight 1)."""
        self._check_word(word)
        self._apply(int(word), 1, 1)
        self._tick(1)

    def remove(self, word: int) -> None:
        """Count one occurrence of ``word`` (weight 1) less.

        Raises
        ------
        ValueError
            If ``word`` is not in the histogram.
        """
        self._check_word(word)
        if self._counts[word] < 1.0 - _WEIGHT_SLACK:
            raise ValueError(f"cannot remove word {word}: the histogram holds none")
        self._apply(int(word), -1, -1)
        self._tick(1)

    def update(self, entering: ArrayLike, leaving: ArrayLike, entering_weights: ArrayLike | None = None,
               leaving_weights: ArrayLike | None = None) -> None:
        """Add ``entering`` and remove ``leaving`` entries (int word ids, any length).

        A word present in both only changes by its net weight, so a word that enters
        and leaves with the same weight in one call costs nothing. Validation happens
        before any change.

        Parameters
        ----------
        entering, leaving : int (n,) or (n, m)
            Word ids, e.g. ``m`` soft words per frame.
        entering_weights, leaving_weights : float (n,) or (n, m), or None
            Each entry's weight, same shape as its ids, finite and >= 0; None: 1 each.

        Raises
        ------
        ValueError
            For ids outside the vocabulary, bad weights, or removals of more weight
            than the histogram holds.
        """
        n_words = self.tables.n_words
        ent = as_word_ids(entering, n_words, "entering", max_ndim=2)
        lea = as_word_ids(leaving, n_words, "leaving", max_ndim=2)
        ew = None if entering_weights is None else as_weights(entering_weights, ent.shape, "entering_weights")
        lw = None if leaving_weights is None else as_weights(leaving_weights, lea.shape, "leaving_weights")
        ent, lea = ent.ravel(), lea.ravel()
        ew = None if ew is None else ew.ravel()
        lw = None if lw is None else lw.ravel()
        if lea.size:
            net = (np.bincount(ent, weights=ew, minlength=n_words)
                   - np.bincount(lea, weights=lw, minlength=n_words))
            # Hard counts are whole numbers, exact in float64; soft ones may carry drift.
            slack = 0.0 if ew is None and lw is None else _WEIGHT_SLACK
            short = np.flatnonzero(self._counts + net < -slack)
            if short.size:
                w = int(short[0])
                raise ValueError(f"cannot remove word {w} by {-float(net[w]):g} net: "
                                 f"the histogram holds {float(self._counts[w]):g}")
        self._update(ent, lea, ew, lw)

    def shift(self, entering: list[int] | NDArray[np.intp], leaving: list[int] | NDArray[np.intp],
              entering_weights: list[float] | NDArray[np.float64] | None = None,
              leaving_weights: list[float] | NDArray[np.float64] | None = None) -> None:
        """:meth:`update` for trusted entries: a window's own pushes and evictions, unchecked.

        Ids are valid and 1-D, weights shaped like them (or None: 1 each), and every
        removal is held. Python lists (a frame's few words) take the scalar path; 1-D
        arrays go through :meth:`update`'s own bulk arithmetic.
        """
        if isinstance(entering, list) and isinstance(leaving, list):
            if entering_weights is None and leaving_weights is None:
                self._update_small(entering, leaving)
            else:
                assert isinstance(entering_weights, list) and isinstance(leaving_weights, list)  # the contract
                self._update_small_soft(entering, leaving, entering_weights, leaving_weights)
        else:
            self._update(np.asarray(entering), np.asarray(leaving),
                         None if entering_weights is None else np.asarray(entering_weights),
                         None if leaving_weights is None else np.asarray(leaving_weights))

    def _update(self, ent: NDArray[np.intp], lea: NDArray[np.intp],
                ew: NDArray[np.float64] | None = None, lw: NDArray[np.float64] | None = None) -> None:
        # Valid 1-D ids and removals assumed (the window only evicts what it holds).
        if ew is not None or lw is not None:
            if ent.size + lea.size <= 2 * SMALL_UPDATE:
                self._update_small_soft(ent.tolist(), lea.tolist(), None if ew is None else ew.tolist(),
                                        None if lw is None else lw.tolist())
            else:
                self._update_bulk_soft(ent, lea, ew, lw)
            return
        if ent.size + lea.size <= 2 * SMALL_UPDATE:
            self._update_small(ent.tolist(), lea.tolist())
            return
        n_words = self.tables.n_words
        full = np.bincount(ent, minlength=n_words) - np.bincount(lea, minlength=n_words)
        changed = np.flatnonzero(full)
        self._apply_many(changed, full[changed])
        self._tick(ent.size + lea.size)

    def _update_small(self, ent: list[int], lea: list[int]) -> None:
        if len(ent) == 1 and len(lea) <= 1:
            # The steady state of a full window: one word in, one out.
            if not lea:
                self._apply(ent[0], 1, 1)
            elif ent[0] != lea[0]:
                self._apply(ent[0], 1, 1)
                self._apply(lea[0], -1, -1)
        else:
            delta: dict[int, int] = {}
            for w in ent:
                delta[w] = delta.get(w, 0) + 1
            for w in lea:
                delta[w] = delta.get(w, 0) - 1
            for w, d in delta.items():
                if d:
                    self._apply(w, d, d)
        self._tick(len(ent) + len(lea))

    def _update_small_soft(self, ent: list[int], lea: list[int], ew: list[float] | None,
                           lw: list[float] | None) -> None:
        # Scalar twin of _update_bulk_soft: net weight d and net weighted entries n per word
        # (first seen first), then _apply of each (w, d, n) in order with the dot scatter
        # deferred to _flush (the next read of dot, or PENDING_MAX words).
        net: dict[int, float] = {}
        n_net: dict[int, int] = {}
        for w, a in zip(ent, ew if ew is not None else [1.0] * len(ent)):
            if a > 0.0:
                net[w] = net.get(w, 0.0) + a
                n_net[w] = n_net.get(w, 0) + 1
        for w, a in zip(lea, lw if lw is not None else [1.0] * len(lea)):
            if a > 0.0:
                net[w] = net.get(w, 0.0) - a
                n_net[w] = n_net.get(w, 0) - 1
        counts, sq_coef, weighted, n_postings = self._counts, self._sq_coef, self._weighted, self._n_postings
        pending_words, pending_d = self._pending_words, self._pending_d
        sq_norm, n_weighted = self._sq_norm, self._n_weighted
        for w, d in net.items():
            n = n_net[w]
            if not (d or n):
                continue
            c = counts.item(w)
            counts[w] = c + d
            if n_postings[w]:
                pending_words.append(w)
                pending_d.append(d)
            sq_norm += sq_coef[w] * d * (2 * c + d)
            if weighted[w]:
                n_weighted += n
        self._sq_norm, self._n_weighted = sq_norm, n_weighted
        if len(pending_d) >= PENDING_MAX:
            self._flush()
        self._tick(len(ent) + len(lea))

    def _flush(self) -> None:
        """Apply :meth:`_update_small_soft`'s deferred scatters as one np.add.at: it adds in index order, so each
        document gets the sums, in the order, of ``dot[docs_w] += d * W_w`` per word as they came (a word's
        docs are unique); d repeated over the concatenated postings gives the same IEEE products."""
        words = self._pending_words
        if not words:
            return
        if len(words) == 1:  # fancy-index += (unique docs): the same as np.add.at
            self._dot[self._word_docs[words[0]]] += self._pending_d[0] * self._word_values[words[0]]
        else:
            values = np.concatenate([self._word_values[w] for w in words])
            values *= np.array(self._pending_d, dtype=np.float64).repeat([self._n_postings[w] for w in words])
            np.add.at(self._dot, np.concatenate([self._word_docs[w] for w in words]), values)
        self._clear_pending()

    def _clear_pending(self) -> None:
        # Soft updates' dot scatters not yet applied, oldest first: the word (it has postings) and its d.
        self._pending_words: list[int] = []
        self._pending_d: list[float] = []

    def _update_bulk_soft(self, ent: NDArray[np.intp], lea: NDArray[np.intp], ew: NDArray[np.float64] | None,
                          lw: NDArray[np.float64] | None) -> None:
        n_words = self.tables.n_words
        ew = np.ones(ent.size) if ew is None else ew
        lw = np.ones(lea.size) if lw is None else lw
        full = np.bincount(ent, weights=ew, minlength=n_words) - np.bincount(lea, weights=lw, minlength=n_words)
        n_full = (np.bincount(ent[ew > 0.0], minlength=n_words)
                  - np.bincount(lea[lw > 0.0], minlength=n_words))
        changed = np.flatnonzero((full != 0.0) | (n_full != 0))
        for w, d, n in zip(changed.tolist(), full[changed].tolist(), n_full[changed].tolist()):
            self._apply(w, d, n)
        self._tick(ent.size + lea.size)

    def _check_word(self, word: int) -> None:
        if not isinstance(word, (int, np.integer)) or not 0 <= word < self.tables.n_words:
            raise ValueError(f"word must be an integer id in [0, {self.tables.n_words}); got {word!r}")

    def _apply(self, w: int, d: float, n: int) -> None:
        # Word w's weight changes by d over n entries of weight > 0 (d == n for hard words).
        # Docs are unique within one word, so fancy-index += is an exact scatter.
        if self._pending_d:
            self._flush()  # the soft scatters before this one, in order
        c = float(self._counts[w])
        self._counts[w] = c + d
        docs = self._word_docs[w]
        if docs.size:
            if d == 1:
                self._dot[docs] += self._word_values[w]
            elif d == -1:
                self._dot[docs] -= self._word_values[w]
            else:
                self._dot[docs] += d * self._word_values[w]
        self._sq_norm += self._sq_coef[w] * d * (2 * c + d)
        if self._weighted[w]:
            self._n_weighted += n

    def _apply_many(self, changed: NDArray[np.intp], d: NDArray[np.int64]) -> None:
        # One fancy-index add per changed word. Gathering all changed words' postings
        # into one np.bincount or np.add.at was 2x slower for a few words and no clear
        # win up to the whole vocabulary (180 words of ~380 postings, within the noise
        # of tests/bench/bench_window.py), so there is no second, bulk path to test.
        for w, dw in zip(changed.tolist(), d.tolist()):
            self._apply(w, dw, dw)

    def _tick(self, n_updates: int) -> None:
        if self.resync_every is None:
            return
        self._since_resync += n_updates
        if self._since_resync >= self.resync_every:
            self.resync()

    # -- reading ----------------------------------------------------------------
    def scores(self) -> NDArray[np.float64]:
        """Cosine of the histogram with every document, float64 (n_docs,) in [0, 1]; 0 when empty.

        Clipped to [0, 1] like ``MotionIndex.score_counts``: float32 weights can put a
        perfect match at 1 + 1e-7, and drift can leave a true 0 at -1e-17.
        """
        self._flush()
        if self._n_weighted == 0 or self._sq_norm <= 0.0:
            return np.zeros(self.tables.n_docs, dtype=np.float64)
        out = self._dot / np.sqrt(self._sq_norm)
        return np.clip(out, 0.0, 1.0, out=out)

    def clip_scores(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Best document score per clip.

        Returns
        -------
        best : float64 (n_clips,)
            Highest document score of each clip (0 for clips without documents).
        best_doc : int64 (n_clips,)
            The document reaching it, lowest id on ties (-1 for clips without documents).
        """
        self._flush()
        if self._n_weighted == 0 or self._sq_norm <= 0.0:
            return clip_best(self.tables, np.zeros(self.tables.n_docs))
        # Dividing by a positive constant preserves the order, so reduce the raw dot
        # and scale only the n_clips maxima (max(dot)/r == max(dot/r) exactly).
        best, best_doc = clip_best(self.tables, self._dot)
        best /= np.sqrt(self._sq_norm)
        return np.clip(best, 0.0, 1.0, out=best), best_doc

    def ranking_input(self, out: NDArray[np.float64]) -> float | None:
        """What :meth:`clip_scores` ranks: ``dot`` copied into ``out`` (float64 (n_docs,)) and ``sq_norm``.

        None (``out`` untouched) when every score is 0. ``live_top.top_many`` ranks many
        windows from these as :meth:`top` ranks each.
        """
        self._flush()
        if self._n_weighted == 0 or self._sq_norm <= 0.0:
            return None
        out[:] = self._dot
        return self._sq_norm

    def top(self, k: int) -> TopK:
        """The ``k`` best clips scoring > 0, best first, ties by clip id (as ``MotionIndex.query``).

        Fewer than ``k`` when fewer clips score above 0 (none for an empty window).
        """
        if int(k) != k or k < 1:
            raise ValueError(f"k must be a positive integer; got {k!r}")
        best, best_doc = self.clip_scores()
        return top_k(best, best_doc, int(k))
