"""Live windowing of one stream: the sliding window of its last motion words and the hop rule.

:class:`SlidingWindow` is the ring buffer that says which words enter and leave, and
:class:`WindowScorer` composes it with an :class:`~motionwords.daemon.engine.scoring.IncrementalScorer`
(fed the entering and leaving words) and the hop rule deciding when a ranking is due.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

# The scorer's own fast-path threshold and checks: WindowScorer.push_trusted feeds the
# scorer's unchecked shift() directly, so it shares them.
from motionwords.daemon.engine.scoring import (
    RESYNC_EVERY,
    SMALL_UPDATE,
    IncrementalScorer,
    as_weights,
    as_word_ids,
)
from motionwords.daemon.engine.scoring_tables import ScoringTables, TopK
from motionwords.protocol.errors import ParameterError
from motionwords.protocol.fields import check_range

__all__ = ["SlidingWindow", "WindowScorer"]


def _whole(name: str, value: Any, low: int, high: int | None = None) -> int:
    return int(check_range(name, value, lo=low, hi=high, integer=True, error=ParameterError))


class SlidingWindow:
    """Ring buffer of a stream's last ``n_frames`` frames of (weighted) words.

    Each frame holds ``n_words_per_frame`` word ids and their weights: one word of
    weight 1 for hard assignment (``Vocabulary.transform``), the ``m`` nearest words
    and their soft weights otherwise (``Vocabulary.transform_soft``).

    Parameters
    ----------
    n_frames : int
        Window length in frames, >= 1.
    n_words_per_frame : int, default 1
        Words per frame ``m``, >= 1 (``build.soft_words``).

    Examples
    --------
    >>> w = SlidingWindow(3)
    >>> [a.tolist() for a in w.push([1, 2])[:2]]
    [[1, 2], []]
    >>> [a.tolist() for a in w.push([3, 4])[:2]]
    [[3, 4], [1]]
    >>> w.words().tolist()
    [2, 3, 4]
    >>> soft = SlidingWindow(1, n_words_per_frame=2)
    >>> _ = soft.push([[5, 6]], [[0.75, 0.25]])
    >>> [a.tolist() for a in soft.push([[7, 5]], [[0.5, 0.5]])]
    [[[7, 5]], [[5, 6]], [[0.5, 0.5]], [[0.75, 0.25]]]
    """

    def __init__(self, n_frames: int, n_words_per_frame: int = 1) -> None:
        self.n_frames = _whole("n_frames", n_frames, 1)
        self.n_words_per_frame = _whole("n_words_per_frame", n_words_per_frame, 1)
        self._buf = np.zeros((self.n_frames, self.n_words_per_frame), dtype=np.intp)
        self._weights = np.ones((self.n_frames, self.n_words_per_frame), dtype=np.float64)
        # True while every slot's weight is 1: pushes then report no weights (None),
        # which keeps hard words on the scorer's integer fast path.
        self._unit = True
        self._start = 0  # slot of the oldest frame
        self._n_filled = 0

    @property
    def n_filled(self) -> int:
        """Frames currently held (``n_frames`` once the window is full)."""
        return self._n_filled

    def reset(self) -> None:
        """Forget every word."""
        self._start = 0
        self._n_filled = 0
        if not self._unit:
            self._weights[:] = 1.0
            self._unit = True

    def words(self) -> NDArray[np.intp]:
        """intp (n_filled,) for one word per frame, else (n_filled, m): held words, oldest first (a copy)."""
        return self._out(self._held(self._buf))

    def weights(self) -> NDArray[np.float64]:
        """float64, shaped like :meth:`words`: the held words' weights (a copy)."""
        return self._out(self._held(self._weights))

    def contents(self) -> tuple[NDArray[np.intp], NDArray[np.float64] | None]:
        """The held ``(words, weights)``, weights None when all are 1 (``IncrementalScorer``'s ``contents``)."""
        return self.words(), None if self._unit else self.weights()

    def push(self, words: ArrayLike, weights: ArrayLike | None = None) -> tuple[
            NDArray[np.intp], NDArray[np.intp], NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """Append frames of ``words`` (oldest first) and evict what no longer fits.

        Parameters
        ----------
        words : int (n,) or (n, 1) for one word per frame, else (n, m)
        weights : float, shaped like ``words``, finite and >= 0; or None (1 each)

        Returns
        -------
        entering, leaving : intp arrays, shaped like :meth:`words`
            Frames that entered (the last ``n_frames`` of ``words`` when the push is
            longer than the window: the rest entered and left unseen) and frames that
            left, ready for :meth:`IncrementalScorer.update`.
        entering_weights, leaving_weights : float64 arrays shaped like them, or None
            Their weights; None when every one of them is 1.
        """
        new = np.asarray(words)
        if new.size and new.dtype.kind not in "iu":
            raise ValueError(f"words must be an integer array; got {new.dtype} shape {new.shape}")
        w = None if weights is None else as_weights(weights, new.reshape(-1).shape if new.ndim == 0
                                                     else new.shape, "weights")
        rows = self._as_rows(new.astype(np.intp, copy=False), "words")
        out = self._push(rows, None if w is None else w.reshape(rows.shape))
        return (self._out(out[0]), self._out(out[1]),
                None if out[2] is None else self._out(out[2]), None if out[3] is None else self._out(out[3]))

    # -- internals ----------------------------------------------------------------
    def _as_rows(self, arr: NDArray[Any], what: str) -> NDArray[Any]:
        """(n, m) view of a push, or ValueError naming the shapes allowed."""
        m = self.n_words_per_frame
        if arr.ndim == 0 and m == 1:
            return arr.reshape(1, 1)
        if (m == 1 and arr.ndim == 1) or (arr.ndim == 1 and arr.size == 0):
            return arr.reshape(-1, m)
        if arr.ndim == 2 and arr.shape[1] == m:
            return arr
        allowed = "(n,) or (n, 1)" if m == 1 else f"(n, {m})"
        raise ValueError(f"{what} must have shape {allowed} for a window of {m} word(s) per frame; "
                         f"got shape {arr.shape}")

    def _out(self, rows: NDArray[Any]) -> NDArray[Any]:
        return rows.reshape(-1) if self.n_words_per_frame == 1 else rows

    def _held(self, buf: NDArray[Any]) -> NDArray[Any]:
        end = self._start + self._n_filled
        if end <= self.n_frames:
            return buf[self._start:end].copy()
        return np.concatenate((buf[self._start:], buf[: end - self.n_frames]))

    def _push_small(self, new: list[int]) -> tuple[list[int], list[int]]:
        # Scalar twin of _push for one unit-weight word per frame and len(new) <
        # n_frames (no new word can evict another); the caller checks _unit.
        n, buf, leaving = self.n_frames, self._buf, []
        for w in new:
            if self._n_filled < n:
                buf[(self._start + self._n_filled) % n, 0] = w
                self._n_filled += 1
            else:
                leaving.append(int(buf[self._start, 0]))
                buf[self._start, 0] = w
                self._start = (self._start + 1) % n
        return new, leaving

    def _push_small_soft(self, rows: list[list[int]], wts: list[list[float]]) -> tuple[
            list[int], list[int], list[float], list[float]]:
        # Scalar twin of _push for weighted frames, len(rows) < n_frames; flat lists out.
        n, buf, wbuf = self.n_frames, self._buf, self._weights
        ent: list[int] = []
        ent_w: list[float] = []
        lea: list[int] = []
        lea_w: list[float] = []
        self._unit = False
        for row, wrow in zip(rows, wts):
            if self._n_filled < n:
                slot = (self._start + self._n_filled) % n
                self._n_filled += 1
            else:
                slot = self._start
                lea += buf[slot].tolist()
                lea_w += wbuf[slot].tolist()
                self._start = (self._start + 1) % n
            buf[slot] = row
            wbuf[slot] = wrow
            ent += row
            ent_w += wrow
        return ent, lea, ent_w, lea_w

    def _push(self, new: NDArray[np.intp], w: NDArray[np.float64] | None) -> tuple[
            NDArray[np.intp], NDArray[np.intp], NDArray[np.float64] | None, NDArray[np.float64] | None]:
        # new, w: (k, m); returns (k', m) arrays, weights None where all are 1.
        n, k = self.n_frames, new.shape[0]
        unit_before = self._unit
        if w is not None:
            self._unit = False
        if k >= n:
            leaving = self._held(self._buf)
            leaving_w = None if unit_before else self._held(self._weights)
            entering = new[k - n:].copy()
            entering_w = None if w is None else w[k - n:].copy()
            self._buf[:] = entering
            if w is not None:
                self._weights[:] = entering_w
            elif not unit_before:
                self._weights[:] = 1.0
            self._start, self._n_filled = 0, n
            return entering, leaving, entering_w, leaving_w
        n_leave = max(0, self._n_filled + k - n)
        # The slots written past the free space are exactly the n_leave oldest ones.
        old = (self._start + np.arange(n_leave)) % n
        leaving = self._buf[old]
        leaving_w = None if unit_before else self._weights[old]
        slots = (self._start + self._n_filled + np.arange(k)) % n
        self._buf[slots] = new
        if w is not None:
            self._weights[slots] = w
        elif not unit_before:
            self._weights[slots] = 1.0
        self._start = (self._start + n_leave) % n
        self._n_filled = min(n, self._n_filled + k)
        return new.copy(), leaving, None if w is None else w.copy(), leaving_w


class WindowScorer:
    """One stream's window and scorer, plus the hop rule saying when to publish ranks.

    Frames are counted from the last :meth:`reset`; a ranking is due at every frame
    count that is a multiple of ``hop_frames`` and at which the window holds at least
    ``min_fill_frames`` words. The default ``min_fill_frames = ceil(window_frames/2)``
    (half a window) keeps the first ranks of a new stream from resting on a handful of
    words, whose cosine is dominated by whichever document shares them, while still
    answering after half the window latency rather than a full one.

    Parameters
    ----------
    tables : ScoringTables
    window_frames : int
        Window length, frames (>= 1).
    hop_frames : int
        Frames between published rankings (>= 1).
    min_fill_frames : int or None
        Words needed before ranks are published, in [1, window_frames].
    resync_every : int or None
        Passed to :class:`IncrementalScorer`.
    n_words_per_frame : int, default 1
        Words per frame: 1 for hard assignment, ``build.soft_words`` for soft.
    """

    def __init__(self, tables: ScoringTables, window_frames: int, hop_frames: int,
                 min_fill_frames: int | None = None, resync_every: int | None = RESYNC_EVERY,
                 n_words_per_frame: int = 1) -> None:
        self.window = SlidingWindow(_whole("window_frames", window_frames, 1), n_words_per_frame)
        self.hop_frames = _whole("hop_frames", hop_frames, 1)
        n = self.window.n_frames
        if min_fill_frames is None:
            self.min_fill_frames = (n + 1) // 2
        else:
            self.min_fill_frames = _whole("min_fill_frames", min_fill_frames, 1, n)
        # Resync rebuilds from the ring's exact contents, not from the drifting float counts.
        self.scorer = IncrementalScorer(tables, resync_every=resync_every, contents=self.window.contents)
        self._n_pushed = 0
        self._n_due = 0

    @property
    def n_pushed(self) -> int:
        """Frames pushed since the last reset."""
        return self._n_pushed

    @property
    def n_hops_due(self) -> int:
        """Publishable hop boundaries crossed since the last :meth:`clear_due`."""
        return self._n_due

    def due(self) -> bool:
        """True when a ranking should be published (at least one hop boundary is due)."""
        return self._n_due > 0

    def clear_due(self) -> None:
        """Mark the pending hops as published (one ranking answers all of them)."""
        self._n_due = 0

    def push(self, words: ArrayLike, weights: ArrayLike | None = None) -> None:
        """Feed a stream's new frames of words (oldest first) into the window and the scorer.

        Parameters
        ----------
        words : int (n,) or (n, 1) for one word per frame, else (n, n_words_per_frame)
            Word ids in ``[0, n_words)``.
        weights : float shaped like ``words``, finite and >= 0; or None (1 each)
            Soft-assignment weights (``Vocabulary.transform_soft``).
        """
        arr = as_word_ids(words, self.scorer.tables.n_words, "words", max_ndim=2)
        rows = self.window._as_rows(arr, "words")
        w = None if weights is None else as_weights(weights, arr.shape, "weights").reshape(rows.shape)
        self.push_trusted(rows, w)

    def push_trusted(self, rows: NDArray[np.integer], weights: NDArray[np.floating] | None) -> None:
        """:meth:`push` without validation, for words straight from the vocabulary.

        ``rows`` int ``(n, n_words_per_frame)`` valid ids, ``weights`` real, finite, >= 0
        and shaped like them, or None (the live path feeds ``WordAssigner.assign``'s int32
        words and float32 weights straight in).
        """
        win = self.window
        n_new = rows.shape[0]
        # The small paths go through Python lists, which hold the same numbers whatever the
        # dtype; the bulk path wants the window's own dtypes.
        if weights is None:
            if win.n_words_per_frame == 1 and win._unit and n_new <= SMALL_UPDATE and n_new < win.n_frames:
                self.scorer.shift(*win._push_small(rows.ravel().tolist()))
            else:
                ent, lea, ew, lw = win._push(rows.astype(np.intp, copy=False), None)
                self.scorer.shift(ent.ravel(), lea.ravel(), None, None if lw is None else lw.ravel())
        elif n_new <= SMALL_UPDATE and n_new < win.n_frames:
            self.scorer.shift(*win._push_small_soft(rows.tolist(), weights.tolist()))
        else:
            ent, lea, ew, lw = win._push(rows.astype(np.intp, copy=False), weights.astype(np.float64, copy=False))
            assert ew is not None  # weights went in, so the entering weights come back
            self.scorer.shift(ent.ravel(), lea.ravel(), ew.ravel(), None if lw is None else lw.ravel())
        self._n_due += self._n_boundaries(n_new)
        self._n_pushed += n_new

    def _n_boundaries(self, n_new: int) -> int:
        """Publishable hop boundaries that pushing ``n_new`` more frames would cross."""
        old, new = self._n_pushed, self._n_pushed + n_new
        # The window holds min(window, j) frames after frame j, so the publishable
        # boundaries are the multiples of hop in (max(old, min_fill - 1), new].
        low = max(old, self.min_fill_frames - 1)
        return new // self.hop_frames - low // self.hop_frames if new > low else 0

    def due_after(self, n_new: int) -> bool:
        """Whether a ranking would be due after pushing ``n_new`` more frames (nothing changes)."""
        return self._n_due > 0 or self._n_boundaries(n_new) > 0

    def use_tables(self, tables: ScoringTables) -> None:
        """Score the held window against new tables (an index with the same vocabulary).

        The window, the frame count and the hops due stay; the scorer is rebuilt from the
        window's exact contents against ``tables`` (one resync, O(nnz + n_docs)).

        Raises
        ------
        ValueError
            If ``tables`` has another number of words (another vocabulary).
        """
        if tables.n_words != self.scorer.tables.n_words:
            raise ValueError(f"the new tables have {tables.n_words} words; the window holds words of "
                             f"{self.scorer.tables.n_words}")
        self.scorer = IncrementalScorer(tables, resync_every=self.scorer.resync_every, contents=self.window.contents)
        self.scorer.resync()

    def reset(self) -> None:
        """Empty the window and the scorer and restart the frame count."""
        self.window.reset()
        self.scorer.reset()
        self._n_pushed = 0
        self._n_due = 0

    def scores(self) -> NDArray[np.float64]:
        """See :meth:`IncrementalScorer.scores`."""
        return self.scorer.scores()

    def clip_scores(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """See :meth:`IncrementalScorer.clip_scores`."""
        return self.scorer.clip_scores()

    def top(self, k: int) -> TopK:
        """See :meth:`IncrementalScorer.top`."""
        return self.scorer.top(k)

    def ranking_input(self, out: NDArray[np.float64]) -> float | None:
        """See :meth:`IncrementalScorer.ranking_input`."""
        return self.scorer.ranking_input(out)
