"""The second pass of ``StreamTable.handle_many``: a group's queued work, batched across streams.

The table's first pass checks and resamples every frame of a group in arrival order and
queues what each frame leaves to do as typed records: a match to end (:class:`FlushWork`),
a window and matcher to reset (:class:`ResetWork`), a grid step to complete
(:class:`CompleteWork`). :func:`run_work` then does them, each step of the group paying
numpy's fixed cost once per group rather than once per stream:

1. the feature rows, then the words, of every step, each in one batch (:func:`batch_rows`);
2. in frame order, each step's words into its window and each reset's window half; a
   window due to rank leaves a copy of its state (``StreamPipeline.ranking_input``);
3. the top clips of every such window in one 2-D pass (``live_top.top_many``; one by one
   below ``TOP_MANY_MIN`` of them);
4. in frame order again, the matcher's part: match ends, matcher resets, and each due
   ranking with its events, from the top made in 3.

The windows (2) and the matchers (4) each see their operations in the order of the frames,
and a window's top is made from its state at its ranking, so every output is the one
frame-at-a-time handling gives. Streams that re-rank each hop by order (``rerank.live``)
read their window's order state at the ranking, so a group with one takes the plain path:
each step completed and ranked in turn.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from operator import attrgetter

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.live_top import top_many, top_of
from motionwords.daemon.engine.scoring_tables import ScoringTables, TopK
from motionwords.daemon.streams import Outputs, Step, StreamPipeline, Words, feature_rows, step_words

__all__ = ["FlushWork", "ResetWork", "CompleteWork", "Work", "batch_rows", "run_work", "TOP_MANY_MIN"]

#: Due windows of one index from which their top clips are made in one 2-D pass: below it
#: each window's alone (1-D, ~30 us each here) is cheaper than the pass's fixed cost
#: (~95 us for one window, ~210 us for 16: tests/bench/bench_ingest.py's index, 2 cores).
TOP_MANY_MIN = 4


@dataclass(slots=True)
class FlushWork:
    """End ``pipeline``'s match at ``t_s``, for frame number ``n`` of the group."""

    n: int
    pipeline: StreamPipeline
    t_s: float


@dataclass(slots=True)
class ResetWork:
    """Empty ``pipeline``'s window and idle its matcher, for frame number ``n``."""

    n: int
    pipeline: StreamPipeline


@dataclass(slots=True)
class CompleteWork:
    """Complete ``step``, for frame number ``n``: its rows and words once the batch made them."""

    n: int
    step: Step
    rows: NDArray[np.float32] | None = None
    words: Words | None = None
    # Set by the second pass when the step's window is due to rank: its row among the
    # group's due windows of its index (_Due), and the words the window held then.
    due: _Due | None = None
    due_row: int = 0
    n_filled: int = 0


Work = FlushWork | ResetWork | CompleteWork


@dataclass(slots=True, eq=False)
class _Due:
    """A group's windows due to rank against one index: their states stacked, then their top clips."""

    tables: ScoringTables
    dots: NDArray[np.float64]  # one row per due window (the first ``len(sq_norms)`` rows)
    sq_norms: list[float | None]
    k: list[int]
    tops: list[TopK | None]


def batch_rows(completes: list[CompleteWork]) -> None:
    """The feature rows, then the words, of every queued step, each as one batch.

    A bug in a batch leaves the steps without them: each makes its own when completed.
    """
    if not completes:
        return
    steps = [w.step for w in completes]
    try:
        rows = feature_rows(steps)
    except Exception:  # noqa: BLE001 - redone per step
        return
    for w, r in zip(completes, rows):
        w.rows = r
    try:
        words = step_words(steps, rows)
    except Exception:  # noqa: BLE001 - redone per step
        return
    for w, assigned in zip(completes, words):
        w.words = assigned


def run_work(work: list[Work], failed: set[int]) -> tuple[Outputs, list[Exception]]:
    """Do a group's queued work (frame numbers ascending); the outputs and one error per frame that failed.

    ``failed``: the frames the first pass refused; their queued match ends still happen but
    give no output (the frame is refused). An exception while doing a frame's work (a bug)
    drops that frame's output, as one frame at a time would, and is handed back.
    """
    completes = [w for w in work if isinstance(w, CompleteWork)]
    batch_rows(completes)
    if any(w.step.pipeline.order is not None for w in completes):
        return _run_in_turn(work, failed)
    errors: list[Exception] = []
    broken: dict[int, int] = {}  # frame -> position in its items where the window pass raised
    _windows(work, len(completes), errors, failed, broken)
    out = Outputs()
    for n, items in itertools.groupby(work, key=attrgetter("n")):
        stop = broken.get(n)
        try:
            done = _matchers(items, keep_flushed=n not in failed, stop=stop)
        except Exception as exc:  # noqa: BLE001 - as one frame at a time: the frame's output goes
            if n not in failed and stop is None:
                errors.append(exc)
            continue
        if done is not None and stop is None:
            out.extend(done)
    return out, errors


def _windows(work: list[Work], n_completes: int, errors: list[Exception], failed: set[int],
             broken: dict[int, int]) -> None:
    """Steps 2 and 3 of the module docstring: the windows in frame order, then the due ones' top clips."""
    due: dict[int, _Due] = {}
    for n, items in itertools.groupby(work, key=attrgetter("n")):
        for i, w in enumerate(items):
            try:
                if isinstance(w, ResetWork):
                    w.pipeline.reset_window()
                elif isinstance(w, CompleteWork):
                    _push(w, due, n_completes)
            except Exception as exc:  # noqa: BLE001 - the frame's output goes (run_work)
                if n not in failed:
                    errors.append(exc)
                broken[n] = i
                break
    for d in due.values():
        d.tops = [None] * len(d.sq_norms)
        if len(d.sq_norms) < TOP_MANY_MIN:
            d.tops = [_top_alone(d, r) for r in range(len(d.sq_norms))]
            continue
        try:
            for k in set(d.k):
                rows = [r for r, rk in enumerate(d.k) if rk == k]
                made = top_many(d.tables, d.dots[rows], [d.sq_norms[r] for r in rows], k)
                for r, top in zip(rows, made):
                    d.tops[r] = top
        except Exception:  # noqa: BLE001 - a bug here: each window's top is made alone from its state
            d.tops = [_top_alone(d, r) for r in range(len(d.sq_norms))]


def _top_alone(d: _Due, row: int) -> TopK | None:
    try:
        return top_of(d.tables, d.dots[row], d.sq_norms[row], d.k[row])
    except Exception:  # noqa: BLE001 - the ranking's frame fails in _matchers (counted there)
        return None


def _push(w: CompleteWork, due: dict[int, _Due], n_completes: int) -> None:
    pipeline = w.step.pipeline
    rows = w.step.rows() if w.rows is None else w.rows
    if not pipeline.push(rows, w.words if w.rows is not None else None):
        return
    tables = pipeline.engine.tables
    d = due.get(id(tables))
    if d is None:
        d = due[id(tables)] = _Due(tables, np.empty((n_completes, tables.n_docs)), [], [], [])
    row = len(d.sq_norms)
    sq_norm, w.n_filled = pipeline.ranking_input(d.dots[row])
    d.sq_norms.append(sq_norm)
    d.k.append(pipeline.n_candidates)
    w.due, w.due_row = d, row


def _matchers(items: Iterable[Work], keep_flushed: bool, stop: int | None) -> Outputs | None:
    """Step 4 for one frame's items, in order (up to ``stop``, where the window pass raised)."""
    out = None
    for i, w in enumerate(items):
        if stop is not None and i >= stop:
            break
        if isinstance(w, FlushWork):
            events = w.pipeline.flush(w.t_s)
            # A frame refused after its stream's match was ended (an unmappable rig
            # change): the match stays ended, its events go with the frame.
            if keep_flushed and events:
                out = out or Outputs()
                out.events.extend(events)
        elif isinstance(w, ResetWork):
            w.pipeline.reset_match()
        elif w.due is not None:
            top = w.due.tops[w.due_row]
            if top is None:
                raise RuntimeError("a due window's top clips were not made")  # invariant
            out = out or Outputs()
            out.extend(w.step.pipeline.rank(w.step, top, w.n_filled))
    return out


def _run_in_turn(work: list[Work], failed: set[int]) -> tuple[Outputs, list[Exception]]:
    """Every frame's work in turn, each step completed and ranked at once (``rerank.live`` streams)."""
    out = Outputs()
    errors: list[Exception] = []
    for n, items in itertools.groupby(work, key=attrgetter("n")):
        try:
            done = _in_turn(items, keep_flushed=n not in failed)
        except Exception as exc:  # noqa: BLE001 - as one frame at a time: the frame's output goes
            if n not in failed:
                errors.append(exc)
            continue
        if done is not None:
            out.extend(done)
    return out, errors


def _in_turn(items: Iterable[Work], keep_flushed: bool) -> Outputs | None:
    out = None
    for w in items:
        if isinstance(w, FlushWork):
            events = w.pipeline.flush(w.t_s)
            if keep_flushed and events:
                out = out or Outputs()
                out.events.extend(events)
        elif isinstance(w, ResetWork):
            w.pipeline.reset_scoring()
        else:
            step = w.step
            done = (step.pipeline.complete(step, step.rows()) if w.rows is None
                    else step.pipeline.complete(step, w.rows, w.words))
            if done is not None:
                out = out or Outputs()
                out.extend(done)
    return out
