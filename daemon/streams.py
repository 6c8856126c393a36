"""One performer's live path: :class:`StreamPipeline`, in two halves.

:meth:`StreamPipeline.advance` takes a frame the stream table accepted: rig map to the
canonical joints, Y-up, resampling by time to the analysis grid; a frame that completes grid
poses gives a :class:`Step`. :func:`feature_rows` makes the feature rows of many streams'
steps in one batch. :meth:`StreamPipeline.complete` takes a step and its rows: words, the
sliding window's incremental scores and, at each hop, the top-K clips (a ``Rank``) and the
matcher's start/end events, as :class:`Outputs`. :class:`LiveParams` holds what
``set_params`` may change. The rules across frames and streams are the table's; nothing
here opens a socket.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.config import Config, WindowConfig
from motionwords.daemon.engine.assign import WordAssigner
from motionwords.daemon.engine.features import N_JOINTS
from motionwords.daemon.engine.matching import Matcher, MatchEvent, MatchParams, candidates_from_top
from motionwords.daemon.engine.order_live import LiveOrder, rerank_top
from motionwords.daemon.engine.root_smoothing import RootSmoother
from motionwords.daemon.engine.scoring_tables import TopK
from motionwords.daemon.engine.stream_features import GridStep, StreamFeaturizer, finish_many
from motionwords.daemon.engine.window import WindowScorer
from motionwords.daemon.live_ranking import rank_entries
from motionwords.daemon.live_skeletons import Pose, skeletons
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol import rigs
from motionwords.protocol.errors import InvalidFrame
from motionwords.protocol.messages import Event, Frame, Rank, Skeleton

__all__ = ["LiveParams", "StreamPipeline", "Step", "Outputs", "feature_rows", "step_words"]

#: Candidates handed to the matcher: more than top-K, so an active motion that slips to
#: rank K+1 is still seen with its real score instead of 0.
N_MATCH_CANDIDATES = 10


@dataclass(frozen=True, slots=True)
class LiveParams:
    """The per-stream settings ``set_params`` may change at run time: ``[window]`` and ``[match]``."""

    window: WindowConfig = field(default_factory=WindowConfig)
    match: MatchParams = field(default_factory=MatchParams)
    #: ``rerank.live``: re-order each hop's candidates when the index has an order.npz.
    live_order: bool = False
    #: ``rerank.live_events``: what the matcher's events follow when ``live_order`` ("cosine" or "reranked").
    live_events: str = "cosine"

    @classmethod
    def from_config(cls, config: Config) -> LiveParams:
        return cls(window=config.window, match=config.match, live_order=config.rerank.live,
                   live_events=config.rerank.live_events)

    @property
    def window_s(self) -> float:
        return self.window.window_s

    @property
    def hop_s(self) -> float:
        return self.window.hop_s

    @property
    def top_k(self) -> int:
        return self.window.top_k

    @property
    def min_fill(self) -> float:
        return self.window.min_fill

    def frames(self, rate_hz: float) -> tuple[int, int, int, int]:
        """(window, hop, min fill for rankings, min fill for events) in analysis frames."""
        window = max(1, round(self.window_s * rate_hz))
        hop = max(1, round(self.hop_s * rate_hz))
        min_fill = min(window, max(1, math.ceil(self.min_fill * window)))
        event_fill = min(window, max(1, math.ceil(self.window.event_min_fill * window)))
        return window, hop, min_fill, event_fill


@dataclass(slots=True)
class Outputs:
    """What frames produced: rankings and events to publish."""

    ranks: list[Rank] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def extend(self, other: Outputs) -> None:
        self.ranks.extend(other.ranks)
        self.events.extend(other.events)


@dataclass(slots=True, eq=False)
class Step:
    """A frame between :meth:`StreamPipeline.advance` and :meth:`StreamPipeline.complete`.

    ``grid`` holds the grid poses the frame completed; ``received_s`` is the frame's
    arrival time (``time.monotonic()``), from which a ranking's ``latency_ms`` counts.
    """

    pipeline: StreamPipeline
    frame: Frame
    received_s: float
    grid: GridStep

    def rows(self) -> NDArray[np.float32]:
        """This step's feature rows alone, float32 (n, 41) (what :func:`feature_rows` gives it)."""
        return self.pipeline.smoothed(self, self.grid.featurizer.finish(self.grid))


def feature_rows(steps: list[Step]) -> list[NDArray[np.float32]]:
    """The feature rows of every step, float32 (n_i, 41) each, as one numpy batch.

    Steps of several streams in any interleaving, each stream's in the order made; each
    step gets the very bits :meth:`Step.rows` gives it.
    """
    return [step.pipeline.smoothed(step, rows) for step, rows in zip(steps, finish_many([s.grid for s in steps]))]


#: One step's words: int32 (n, m) and float32 (n, m) weights, or None for hard words.
Words = tuple[NDArray[np.int32], "NDArray[np.float32] | None"]


def step_words(steps: list[Step], rows: list[NDArray[np.float32]]) -> list[Words]:
    """The words of every step's ``rows``, in one kernel call per engine (a group has one).

    Each step gets the very words ``engine.assigner.assign(rows)`` gives it alone: a row's
    words never depend on the other rows of a call (``WordAssigner.assign_many``).
    """
    out: list[Words | None] = [None] * len(steps)
    by_assigner: dict[int, tuple[WordAssigner, list[int]]] = {}
    for i, step in enumerate(steps):
        assigner = step.pipeline.engine.assigner
        by_assigner.setdefault(id(assigner), (assigner, []))[1].append(i)
    for assigner, indices in by_assigner.values():
        for i, words in zip(indices, assigner.assign_many([rows[i] for i in indices])):
            out[i] = words
    return out  # type: ignore[return-value]  # every index was filled


class StreamPipeline:
    """One performer's live state: rig mapping, featurizer, window scorer and matcher.

    Parameters
    ----------
    stream : str
    engine : Engine
    params : LiveParams
    joints : tuple of str
        The stream's joint names (rig detection runs once, here).
    up : str or None
        The sender's up axis; None detects it from the first frame.
    joint_map : dict
        Canonical joint -> source joint overrides (``build.joint_map``).
    event_ids : iterator of int or None
        Where the matcher takes its event ids (the stream table shares one among its
        streams, so ids increase for the life of the process); None counts 1, 2, ... here.
    mapping : RigMapping or None
        ``rigs.map_joints(joints, joint_map)`` when the caller has it already (the table
        keeps one per rig); None maps here.

    Raises
    ------
    RigError
        The joints cannot be mapped to the canonical skeleton.
    """

    def __init__(self, stream: str, engine: Engine, params: LiveParams, joints: tuple[str, ...],
                 up: str | None, joint_map: dict[str, str] | None = None,
                 event_ids: Iterator[int] | None = None, mapping: rigs.RigMapping | None = None) -> None:
        self.stream = stream
        self.engine = engine
        self.params = params
        self.joints = joints
        self.mapping = mapping if mapping is not None else rigs.map_joints(
            joints, overrides=joint_map or None, path=f"stream '{stream}'")
        self.up = up
        window, hop, min_fill, self._event_fill = params.frames(engine.rate_hz)
        self.featurizer = StreamFeaturizer(engine.rate_hz)
        # build.root_smooth_s: the root-motion columns averaged as the build did (root_smoothing.py).
        self.smoother = RootSmoother(engine.root_smooth_frames) if engine.root_smooth_frames > 1 else None
        # Live words are assigned the way the index counted its documents (one assigner per engine).
        self.scorer = WindowScorer(engine.tables, window, hop, min_fill_frames=min_fill,
                                   n_words_per_frame=engine.assigner.n_words_per_frame)
        self.matcher = Matcher(params.match, event_ids=event_ids)
        # Order-aware re-ranking of each hop's candidates when the index has an order.npz (order.py).
        self._window_frames = window
        self.order = (LiveOrder(engine.order, window, events=params.live_events)
                      if engine.order is not None and params.live_order else None)
        # The rig map and the turn to Y-up as one gather (rigs.canonical_take), known once
        # the up axis is: given by the sender, or detected from the first frame.
        self._take: NDArray[np.intp] | None = None
        self._signs: NDArray[np.float64] | None = None
        if up is not None:
            self._take, self._signs = self._gather(up)
        # (seq, grid time, pose (15, 3) float64) of the newest analysis-grid pose not taken yet.
        self._pose: tuple[int, float, NDArray[np.float64]] | None = None

    def _gather(self, up: str) -> tuple[NDArray[np.intp], NDArray[np.float64] | None]:
        """``rigs.canonical_take`` as a (15, 3) index into a frame's positions, and the signs."""
        flat, signs = rigs.canonical_take(self.mapping.indices, up)
        return flat.reshape(N_JOINTS, 3), signs

    def _canonical(self, positions: NDArray[np.float32]) -> NDArray[np.float64]:
        # One gather into (15, 3), then float64 once (times the signs: exact, +-1): the
        # featurizer computes in float64 and keeps this array.
        assert self._take is not None  # known before the first frame is advanced
        picked = positions.take(self._take)
        return picked.astype(np.float64) if self._signs is None else picked * self._signs

    def check_pose(self, frame: Frame) -> None:
        """Refuse a frame whose pose gives no up axis to detect (InvalidFrame ``degenerate_pose``).

        Only while the up axis is still to be detected (the sender gave none): the first
        frame must have the head apart from the ankles, e.g. not every joint at 0. Changes
        nothing but the detected axis.
        """
        if self._take is None and self.up is None:
            try:
                self.up = rigs.detect_up_axis(frame.positions[self.mapping.indices][None])
            except ValueError as exc:
                raise InvalidFrame(f"frame for stream '{self.stream}' seq {frame.seq}: no up axis can be "
                                   f"detected from its pose ({exc}); send `up` or a real pose",
                                   reason="degenerate_pose") from exc

    def use_engine(self, engine: Engine, keep_match: bool, t_s: float) -> list[Event]:
        """Go on with ``engine``, which assigns the same words (``Engine.same_words``).

        The window's words stay and are scored against the new index at once (so the next
        hop ranks as usual); the match goes on when ``keep_match``, else it ends here at
        ``t_s`` (its end events are returned, named from the old index).
        """
        events = [] if keep_match else self.flush(t_s)
        self.engine = engine
        self.scorer.use_tables(engine.tables)
        self.order = (LiveOrder(engine.order, self._window_frames, events=self.params.live_events)
                      if engine.order is not None and self.params.live_order else None)
        return events

    def reset(self) -> None:
        """Forget the motion so far (window, features, match); keep the rig."""
        self.reset_grid()
        self.reset_scoring()

    def smoothed(self, step: Step, rows: NDArray[np.float32]) -> NDArray[np.float32]:
        """``rows`` of ``step`` (this stream's next) with the root motion averaged, when the index does."""
        return rows if self.smoother is None else self.smoother.apply(rows, step.grid.first)

    def reset_grid(self) -> None:
        """The resampling half of :meth:`reset`: the next frame starts a new analysis grid."""
        self.featurizer.reset()

    def reset_scoring(self) -> None:
        """The scoring half of :meth:`reset`: empty window, idle matcher.

        Separate so that a batch can restart the grid while the steps queued before it
        are still to be completed.
        """
        self.reset_window()
        self.reset_match()

    def reset_window(self) -> None:
        """The window half of :meth:`reset_scoring` (window, scores, order), for a batch's first pass."""
        self.scorer.reset()
        if self.order is not None:
            self.order.reset()

    def reset_match(self) -> None:
        """The matcher half of :meth:`reset_scoring`."""
        self.matcher.reset()

    def ranks_due(self, t_s: float) -> bool:
        """Whether a frame at ``t_s`` would most likely complete a ranking (a peek; nothing changes)."""
        n_rows = self.featurizer.rows_at(t_s)
        return n_rows > 0 and self.scorer.due_after(n_rows)

    def advance(self, frame: Frame, received_s: float) -> Step | None:
        """First half: rig map, Y-up and resampling of a frame of this stream's joints.

        Returns the :class:`Step` to :meth:`complete` when the frame completes grid poses,
        else None (most frames at 120 Hz onto a 30 Hz grid). ``frame`` was accepted by the
        table (a decoded Frame: positions float32, shape and finite checked).
        """
        if self._take is None:
            if self.up is None:
                self.up = rigs.detect_up_axis(frame.positions[self.mapping.indices][None])
            self._take, self._signs = self._gather(self.up)
        # The canonical pose only when the grid reads it (advance_lazy: most frames need none).
        grid = self.featurizer.advance_lazy(frame.positions, frame.t, self._canonical)
        if grid is None:
            return None
        # The newest grid pose, for the skeleton topic (take_skeleton): kept, not copied.
        self._pose = (frame.seq, grid.t_s, grid.positions[-1])
        return Step(self, frame, received_s, grid)

    def complete(self, step: Step, rows: NDArray[np.float32], assigned: Words | None = None) -> Outputs | None:
        """Second half: a step's feature rows -> words -> window; at a hop, the ranking and events.

        ``rows`` are the step's (:func:`feature_rows` or :meth:`Step.rows`), ``assigned``
        their words when known (:func:`step_words`; None assigns here); steps are completed
        in the order :meth:`advance` made them. None when no hop is due.
        """
        return self.rank(step) if self.push(rows, assigned) else None

    def push(self, rows: NDArray[np.float32], assigned: Words | None = None) -> bool:
        """The first part of :meth:`complete`: a step's words into the window; whether a ranking is due
        (it counts as published: :meth:`rank` makes it now, or later from :meth:`ranking_input` taken now)."""
        words, weights = self.engine.assigner.assign(rows) if assigned is None else assigned
        self.scorer.push_trusted(words, weights)
        if self.order is not None:
            self.order.push(rows)
        if not self.scorer.due():
            return False
        self.scorer.clear_due()
        return True

    @property
    def n_candidates(self) -> int:
        """Clips a ranking takes from the window (``top_k`` and the matcher's candidates)."""
        return min(max(self.params.top_k, N_MATCH_CANDIDATES), self.engine.n_clips)

    def ranking_input(self, out: NDArray[np.float64]) -> tuple[float | None, int]:
        """What a ranking reads now (``WindowScorer.ranking_input(out)``, words held), for ``live_top.top_many``."""
        return self.scorer.ranking_input(out), self.scorer.window.n_filled

    def rank(self, step: Step, cosine: TopK | None = None, n_filled: int | None = None) -> Outputs:
        """The second part of :meth:`complete`: a due step's ranking and events; ``cosine`` the window's top
        ``n_candidates`` clips and ``n_filled`` its words when a batch made them (None: the window now)."""
        engine, top_k = self.engine, self.params.top_k
        if cosine is None:
            cosine = self.scorer.top(self.n_candidates)
            n_filled = self.scorer.window.n_filled
        assert n_filled is not None  # given with cosine
        top = cosine
        if self.order is not None:
            top = rerank_top(self.order, top, engine.tables.doc_start_s, engine.tables.doc_end_s, engine.rate_hz)
        clips, scores, entries = rank_entries(engine, top, top_k)
        # Until the window holds event_min_fill of its words the matcher sees no candidate:
        # rankings go out early, but a start on a second of motion is too often wrong.
        frame = step.frame
        # rerank.live_events: the events follow the re-ordered clips or the cosine's (scores stay in place).
        follow = clips if self.order is None else self.order.events_top(cosine, top).clips.tolist()
        candidates = (candidates_from_top(follow, scores, engine.clip_names, engine.clip_labels)
                      if n_filled >= self._event_fill else [])
        events = self._events(self.matcher.update(frame.t, candidates))
        latency_ms = (time.monotonic() - step.received_s) * 1000.0
        # The seconds the window actually holds (a third of window_s while it fills).
        rank = Rank.fast(self.stream, frame.seq, frame.t, latency_ms, entries, n_filled / engine.rate_hz)
        return Outputs([rank], events)

    def take_skeleton(self) -> Skeleton | None:
        """The newest analysis-grid pose made since the last call, as a :class:`Skeleton`, or None.

        Canonical joints, Y-up, divided by the pose's body size (mean humerus length, as the
        features measure it); ``t`` is the grid time, ``seq`` the frame that completed it.
        The service publishes it on ``skeleton/<stream>`` when ``service.skeleton_topic`` is on
        (a group's at once: :meth:`take_pose`, ``live_skeletons.skeletons``).
        """
        pose = self.take_pose()
        made, errors = skeletons([pose]) if pose is not None else ([], [])
        if errors:
            raise errors[0]
        return made[0] if made else None

    def take_pose(self) -> Pose | None:
        """The newest grid pose since the last call, (stream, seq, t, float64 (15, 3)), or None."""
        if self._pose is None:
            return None
        seq, t, pos = self._pose
        self._pose = None
        return self.stream, seq, t, pos

    def flush(self, t_s: float) -> list[Event]:
        """End an active match (the stream stops or is evicted)."""
        return self._events(self.matcher.flush(t_s))

    def _events(self, events: list[MatchEvent]) -> list[Event]:
        return [Event(stream=self.stream, kind=e.kind, event_id=e.event_id, clip=e.clip,
                      name=self.engine.clip_names[e.clip], label=e.label, score=e.score,
                      t=e.t_s, duration_s=e.duration_s) for e in events]
