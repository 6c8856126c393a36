"""Live streams: a loaded engine, one pipeline per performer, and the table that routes frames.

One frame's path through here: stream lookup (created on its first valid frame) -> sequence and
rate checks -> rig mapping to canonical joints -> :class:`StreamFeaturizer` (resampling by time to
the analysis rate) -> nearest motion word -> sliding window with incremental scores -> at each
hop, the top-K clips (a :class:`Rank`) and the hysteresis matcher's start/end events. Nothing here
opens a socket: the service loop feeds :meth:`StreamTable.handle_many` groups of decoded frames
(their feature rows computed as one batch, with the very bits one frame at a time gives) and
publishes what it returns, and the offline tagger feeds the very same table frame by frame
(:meth:`StreamTable.handle`), so both give one timeline.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.config import Config, WindowConfig
from motionwords.daemon.engine.features import FEATURE_NAMES, N_JOINTS, StreamFeaturizer, _finish_many
from motionwords.daemon.engine.matching import Matcher, MatchEvent, MatchParams
from motionwords.daemon.engine.scoring import ScoringTables
from motionwords.daemon.engine.store import load_index
from motionwords.daemon.engine.window import WindowScorer
from motionwords.protocol import rigs
from motionwords.protocol.errors import IndexFormatError, InvalidFrame, LimitExceeded, RigError
from motionwords.protocol.messages import Event, Frame, Rank, RankEntry

__all__ = ["Engine", "LiveParams", "StreamPipeline", "StreamTable", "Outputs"]

log = logging.getLogger(__name__)

#: Candidates handed to the matcher: more than top-K, so an active motion that slips to
#: rank K+1 is still seen with its real score instead of 0.
N_MATCH_CANDIDATES = 10
# StreamTable.handle_many's queued pipeline work: [kind, frame number, pipeline, ...].
_FLUSH, _RESET, _PUSH = "flush", "reset", "push"


@dataclass(frozen=True, eq=False)
class Engine:
    """A loaded index ready for live use; shared read-only by every stream.

    Attributes
    ----------
    vocabulary, index
        As fitted by the build.
    tables : ScoringTables
        The index's arrays for incremental scoring.
    clip_names, clip_labels : tuple
        Per clip id and label (label None when the library had none).
    rate_hz : float
        Analysis rate the index was built at.
    path, version : str
        Where it was loaded from and a short content id (sha256 of its arrays).
    clips : tuple of dict
        The manifest's per-clip metadata (id, file, sha256, label, duration_s...).
    build_config : dict
        The build settings the index was made with.
    """

    vocabulary: object
    index: object
    tables: ScoringTables
    clip_names: tuple[str, ...]
    clip_labels: tuple[str | None, ...]
    rate_hz: float
    path: str
    version: str
    clip_durations_s: tuple[float | None, ...] = ()
    clips: tuple[dict, ...] = ()
    build_config: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path) -> "Engine":
        """Load and validate an index directory (raises IndexFormatError)."""
        loaded = load_index(path)
        if tuple(loaded.feature_names) != tuple(FEATURE_NAMES):
            raise IndexFormatError(
                f"the index was built with {len(loaded.feature_names)} features "
                f"({', '.join(loaded.feature_names[:3])}, ...); this version computes {len(FEATURE_NAMES)} "
                f"({', '.join(FEATURE_NAMES[:3])}, ...): rebuild the index with `motionwords build`",
                path=str(path))
        clips = tuple(loaded.clips)
        return cls(
            vocabulary=loaded.vocabulary,
            index=loaded.index,
            tables=ScoringTables.from_index(loaded.index),
            clip_names=tuple(str(c.get("id", i)) for i, c in enumerate(clips)),
            clip_labels=tuple((c.get("label") or None) for c in clips),
            rate_hz=float(loaded.index.rate_hz_),
            path=str(path),
            version=str(loaded.manifest.get("arrays_sha256", ""))[:12] or "unknown",
            clip_durations_s=tuple(_duration(c) for c in clips),
            clips=clips,
            build_config=dict(loaded.config),
        )

    @property
    def n_clips(self) -> int:
        return len(self.clip_names)


def _duration(clip: dict) -> float | None:
    value = clip.get("duration_s")
    return float(value) if isinstance(value, (int, float)) and value > 0 else None


@dataclass(frozen=True, slots=True)
class LiveParams:
    """The per-stream settings ``set_params`` may change at run time: ``[window]`` and ``[match]``."""

    window: WindowConfig = field(default_factory=WindowConfig)
    match: MatchParams = field(default_factory=MatchParams)

    @classmethod
    def from_config(cls, config: Config) -> "LiveParams":
        return cls(window=config.window, match=config.match)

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


@dataclass
class Outputs:
    """What one frame produced: rankings and events to publish."""

    ranks: list[Rank] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def extend(self, other: "Outputs") -> None:
        self.ranks.extend(other.ranks)
        self.events.extend(other.events)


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

    Raises
    ------
    RigError
        The joints cannot be mapped to the canonical skeleton.
    """

    def __init__(self, stream: str, engine: Engine, params: LiveParams, joints: tuple[str, ...],
                 up: str | None, joint_map: dict[str, str] | None = None) -> None:
        self.stream = stream
        self.engine = engine
        self.params = params
        self.joints = joints
        self.mapping = rigs.map_joints(joints, overrides=joint_map or None, path=f"stream '{stream}'")
        self.up = up
        window, hop, min_fill, self._event_fill = params.frames(engine.rate_hz)
        self.featurizer = StreamFeaturizer(engine.rate_hz)
        # Live words are assigned the way the index counted its documents (build.fit_engine):
        # one word per frame for one plain vocabulary and hard assignment, otherwise the
        # build.soft_words nearest words of every vocabulary, weighted.
        vocabulary = engine.vocabulary
        self._soft_words = int(engine.build_config.get("soft_words", 1))
        self._soft_width = float(engine.build_config.get("soft_width", 1.5))
        self._weighted = self._soft_words > 1 or not vocabulary.is_plain
        self.scorer = WindowScorer(engine.tables, window, hop, min_fill_frames=min_fill,
                                   n_words_per_frame=self._soft_words * vocabulary.n_blocks)
        self.matcher = Matcher(params.match)
        self._vocab_transform = vocabulary.vocabularies[0]._transform
        self._vocab_transform_soft = vocabulary._transform_soft
        # The rig map and the turn to Y-up as one gather (rigs._canonical_take), known once
        # the up axis is: given by the sender, or detected from the first frame.
        self._take: NDArray[np.intp] | None = None
        self._signs: NDArray[np.float64] | None = None
        if up is not None:
            self._take, self._signs = rigs._canonical_take(self.mapping.indices, up)
        self.last_seq: int | None = None
        self.last_t: float | None = None

    def reset(self) -> None:
        """Forget the motion so far (window, features, match); keep the rig."""
        self.featurizer.reset()
        self._reset_scoring()

    def _reset_scoring(self) -> None:
        # The part of reset() after the featurizer's, which StreamTable.handle_many defers.
        self.scorer.reset()
        self.matcher.reset()

    def push(self, frame: Frame, received_s: float) -> Outputs:
        """Feed one frame; returns the rankings and events it completes.

        ``received_s`` is ``time.monotonic()`` when the frame arrived, for the latency field.
        """
        out = Outputs()
        self._push(frame, received_s, out)
        return out

    def _push(self, frame: Frame, received_s: float, out: Outputs) -> None:
        """:meth:`push`, appending to ``out``; ``frame`` is a valid Frame of this stream's joints."""
        step = self._advance(frame)
        if step is not None:
            self._complete(frame, received_s, self.featurizer._finish(*step), out)

    def _advance(self, frame: Frame) -> tuple[NDArray[np.float64], bool] | None:
        """First half of :meth:`_push`: rig map, Y-up and resampling; the featurizer's step or None.

        A Frame has already checked its positions (float32, shape, finite), so this and
        :meth:`_complete` call the engine's private twins, which skip those checks.
        """
        if self._take is None:
            if self.up is None:
                self.up = rigs.detect_up_axis(frame.positions[self.mapping.indices][None])
            self._take, self._signs = rigs._canonical_take(self.mapping.indices, self.up)
        # float64 once, here: the featurizer computes in float64 and keeps this array.
        canonical = frame.positions.reshape(-1).take(self._take).astype(np.float64).reshape(N_JOINTS, 3)
        if self._signs is not None:
            canonical *= self._signs
        return self.featurizer._advance(canonical, frame.t)

    def _complete(self, frame: Frame, received_s: float, features: NDArray[np.float32], out: Outputs) -> None:
        """Second half of :meth:`_push`: the frame's feature rows -> words -> window, and at a hop
        the ranking and the matcher's events."""
        if self._weighted:
            self.scorer._push(*self._vocab_transform_soft(features, self._soft_words, self._soft_width))
        else:
            self.scorer._push(self._vocab_transform(features).reshape(-1, 1), None)
        if not self.scorer.due():
            return
        self.scorer.clear_due()
        n_candidates = max(self.params.top_k, N_MATCH_CANDIDATES)
        top = self.scorer.top(min(n_candidates, self.engine.n_clips))
        tables = self.engine.tables
        entries = []
        candidates = []
        for clip, score, doc in zip(top.clips.tolist(), top.scores.tolist(), top.docs.tolist()):
            name, label = self.engine.clip_names[clip], self.engine.clip_labels[clip]
            score = min(max(score, 0.0), 1.0)
            candidates.append((label or name, clip, label, score))
            if len(entries) < self.params.top_k:
                start_s = float(tables.doc_start_s[doc]) if doc >= 0 else 0.0
                end_s = float(tables.doc_end_s[doc]) if doc >= 0 else 0.0
                entries.append(RankEntry(clip=clip, name=name, label=label, score=score,
                                         start_s=start_s, end_s=end_s,
                                         clip_duration_s=self.engine.clip_durations_s[clip]))
        # Until the window holds event_min_fill of its words the matcher sees no candidate:
        # rankings go out early, but a start on a second of motion is too often wrong.
        if self.scorer.window.n_filled < self._event_fill:
            candidates = []
        out.events.extend(self._events(self.matcher.update(frame.t, candidates)))
        latency_ms = (time.monotonic() - received_s) * 1000.0
        out.ranks.append(Rank(stream=self.stream, seq=frame.seq, t=frame.t, latency_ms=latency_ms,
                              results=tuple(entries), window_s=self.params.window_s))

    def flush(self, t_s: float) -> list[Event]:
        """End an active match (the stream stops or is evicted)."""
        return self._events(self.matcher.flush(t_s))

    def _events(self, events: list[MatchEvent]) -> list[Event]:
        return [Event(stream=self.stream, kind=e.kind, event_id=e.event_id, clip=e.clip,
                      name=self.engine.clip_names[e.clip], label=e.label, score=e.score,
                      t=e.t_s, duration_s=e.duration_s) for e in events]


@dataclass
class _StreamSlot:
    pipeline: StreamPipeline
    last_seen_s: float
    n_frames: int = 0
    dt_ema_s: float | None = None
    n_rate_outliers: int = 0
    tokens: float = 0.0
    last_refused_seq: int = -1


class StreamTable:
    """Every live stream, keyed by id; the single entry point for decoded frames.

    Frames it refuses raise ``ProtocolError`` subclasses (the caller counts them by reason);
    ``counts`` holds what it noticed but accepted (sequence gaps, restarts, rig and rate changes,
    streams opened and evicted), reported by the daemon's ``status``.
    """

    def __init__(self, engine: Engine, config: Config) -> None:
        self.engine = engine
        self.config = config
        self.params = LiveParams.from_config(config)
        self.streams: dict[str, _StreamSlot] = {}
        self.skeletons: dict[str, tuple[str, ...]] = {}
        self.counts: Counter[str] = Counter()

    # -- frames ------------------------------------------------------------------
    def handle(self, frame: Frame, received_s: float) -> Outputs:
        """Route one decoded frame; raises ProtocolError subclasses for frames it refuses.

        ``received_s`` is the frame's arrival time (``time.monotonic()``): the rate limit
        and idle rules read it, and a ranking's ``latency_ms`` counts from it.
        """
        out, errors = self.handle_many(((frame, received_s),))
        if errors:
            raise errors[0]
        return out

    def handle_many(self, frames: Iterable[tuple[Frame, float]]) -> tuple[Outputs, list[Exception]]:
        """:meth:`handle` of several ``(frame, received_s)`` in arrival order, as one batch.

        Same state, outputs (in the same order) and refusals as calling :meth:`handle` on
        each in turn, but the feature rows of all the frames come from one numpy batch
        (``features._finish_many``), whose fixed cost would otherwise be paid per frame.
        Two passes: every frame's checks, rig map and resampling in arrival order, queueing
        its pipeline work (match flushes, resets, the frame itself); then the rows of every
        queued frame at once, and the queue in order (words, windows, ranks, events).

        Returns
        -------
        out : Outputs
        errors : list of Exception
            What :meth:`handle` would have raised for each frame it refused (ProtocolError)
            or failed on (anything else, a bug), one per such frame; they produce no output.
        """
        ops: list[list] = []
        errors: list[Exception] = []
        failed: set[int] = set()
        for n, (frame, received_s) in enumerate(frames):
            try:
                self._route(n, frame, received_s, ops)
            except Exception as exc:  # noqa: BLE001 - handed back per frame, as handle() raises it
                errors.append(exc)
                failed.add(n)
        pushes = [op for op in ops if op[0] is _PUSH]
        try:
            rows: list | None = _finish_many([(op[2].featurizer, *op[5]) for op in pushes]) if pushes else []
        except Exception:  # noqa: BLE001 - a bug in the batch: redo it per frame below, so it hits one
            rows = None
        if rows is not None:
            for op, features in zip(pushes, rows):
                op[5] = features
        out = Outputs()
        skip = current = -1
        marks = (0, 0)
        for op in ops:
            kind, n, p = op[0], op[1], op[2]
            if n == skip:
                continue
            if n != current:
                current, marks = n, (len(out.ranks), len(out.events))
            try:
                if kind is _FLUSH:
                    events = p.flush(op[3])
                    # A frame refused after its stream's match was ended (an unmappable rig
                    # change): the match stays ended, its events go with the frame.
                    if n not in failed:
                        out.events.extend(events)
                elif kind is _RESET:
                    p._reset_scoring()
                else:
                    features = op[5] if rows is not None else p.featurizer._finish(*op[5])
                    p._complete(op[3], op[4], features, out)
            except Exception as exc:  # noqa: BLE001 - as handle() would raise it: the frame's output goes
                del out.ranks[marks[0]:], out.events[marks[1]:]
                if n not in failed:  # one error per frame
                    errors.append(exc)
                skip = n
        return out, errors

    def ranks_due(self, frame: Frame) -> bool:
        """Whether handling ``frame`` now would most likely publish a ranking.

        A hint for grouping frames (the service hands a group to :meth:`handle_many` at
        once when its last frame will rank, so that ranking waits for no later frame); it
        reads the stream's state as it is, frames still waiting in a group aside, and
        changes nothing. Results never depend on how frames are grouped.
        """
        slot = self.streams.get(frame.stream)
        if slot is None:
            return False
        p = slot.pipeline
        n_rows = p.featurizer._n_rows_at(frame.t)
        return n_rows > 0 and p.scorer._due_after(n_rows)

    def _route(self, n: int, frame: Frame, received_s: float, ops: list[list]) -> None:
        """First pass of :meth:`handle_many` for frame number ``n``: checks and state, queueing into ``ops``."""
        joints = self._joints_of(frame)
        slot = self.streams.get(frame.stream)
        if slot is None:
            if len(self.streams) >= self.config.limits.max_streams:
                raise LimitExceeded(
                    f"stream '{frame.stream}' would be stream {len(self.streams) + 1}; "
                    f"the limit is {self.config.limits.max_streams} (limits.max_streams)",
                    reason="too_many_streams")
            slot = self._open(frame, joints, received_s)
        elif joints != slot.pipeline.joints:
            self.counts["rig_changes"] += 1
            ops.append([_FLUSH, n, slot.pipeline, frame.t])
            slot = self._open(frame, joints, received_s)
        self._check(n, slot, frame, received_s, ops)
        step = slot.pipeline._advance(frame)
        if step is not None:
            ops.append([_PUSH, n, slot.pipeline, frame, received_s, step])

    def _joints_of(self, frame: Frame) -> tuple[str, ...]:
        if frame.joints is not None:
            joints = tuple(frame.joints)
        else:
            joints = self.skeletons.get(frame.skeleton or "")
            if joints is None:
                raise InvalidFrame(f"frame for stream '{frame.stream}' names skeleton '{frame.skeleton}', "
                                   "which was never declared (control command declare_skeleton)",
                                   reason="unknown_skeleton")
        if len(joints) != frame.positions.shape[0]:
            raise InvalidFrame(f"frame for stream '{frame.stream}' has {frame.positions.shape[0]} positions "
                               f"for {len(joints)} joints", reason="bad_shape")
        return joints

    def _open(self, frame: Frame, joints: tuple[str, ...], now_s: float) -> _StreamSlot:
        try:
            pipeline = StreamPipeline(frame.stream, self.engine, self.params, joints, frame.up,
                                      self.config.build.joint_map)
        except RigError as exc:
            raise InvalidFrame(str(exc), reason="rig_unmapped") from exc
        slot = _StreamSlot(pipeline=pipeline, last_seen_s=now_s, tokens=self._burst())
        self.streams[frame.stream] = slot
        self.counts["streams_opened"] += 1
        log.info("stream '%s' opened: %d joints, rig %s", frame.stream, len(joints), pipeline.mapping.scheme)
        return slot

    def _burst(self) -> float:
        return max(10.0, self.config.streams.max_frame_rate_hz * 0.5)

    def _check(self, n: int, slot: _StreamSlot, frame: Frame, received_s: float, ops: list[list]) -> None:
        """The per-stream rules (rate limit, sequence, time, rate changes) for frame ``n``."""
        p = slot.pipeline
        # Token bucket per stream: a flooding sender loses its own excess frames only.
        rate = self.config.streams.max_frame_rate_hz
        slot.tokens = min(self._burst(), slot.tokens + (received_s - slot.last_seen_s) * rate)
        slot.last_seen_s = received_s
        if slot.tokens < 1.0:
            slot.last_refused_seq = max(slot.last_refused_seq, frame.seq)
            raise LimitExceeded(f"stream '{frame.stream}' sends faster than {rate:g} frames/s "
                                "(streams.max_frame_rate_hz)", reason="rate_limited")
        slot.tokens -= 1.0
        if p.last_seq is not None:
            if frame.seq == p.last_seq:
                raise InvalidFrame(f"stream '{frame.stream}' repeated seq {frame.seq}", reason="duplicate_seq")
            if frame.seq < p.last_seq:
                # A sender that restarted counts from 0 again, or its clock jumped back.
                if frame.seq == 0 or (p.last_t is not None and frame.t < p.last_t - 0.5):
                    self.counts["stream_restarts"] += 1
                    self._queue_reset(n, p, p.last_t or frame.t, ops)
                    p.last_seq = p.last_t = None
                    slot.dt_ema_s = None
                    slot.last_refused_seq = -1
                else:
                    raise InvalidFrame(f"stream '{frame.stream}' seq {frame.seq} arrived after {p.last_seq}",
                                       reason="out_of_order")
            elif frame.seq > p.last_seq + 1:
                # Frames we refused ourselves (rate limit) are counted there, not as lost.
                self.counts["frames_lost"] += frame.seq - max(p.last_seq, slot.last_refused_seq) - 1
        if p.last_t is not None:
            dt = frame.t - p.last_t
            if dt <= 0:
                raise InvalidFrame(f"stream '{frame.stream}' time {frame.t} is not after {p.last_t}",
                                   reason="time_not_increasing")
            self._watch_rate(n, slot, frame, dt, ops)
        p.last_seq, p.last_t = frame.seq, frame.t
        slot.n_frames += 1

    @staticmethod
    def _queue_reset(n: int, p: StreamPipeline, t_s: float, ops: list[list]) -> None:
        """End the match at ``t_s`` and forget the motion: ``p.flush(t_s); p.reset()``, queued.

        The featurizer resets now (the frames after this one are resampled in the first
        pass); the match flush and the window and matcher resets wait for the frames
        queued before them.
        """
        ops.append([_FLUSH, n, p, t_s])
        p.featurizer.reset()
        ops.append([_RESET, n, p])

    def _watch_rate(self, n: int, slot: _StreamSlot, frame: Frame, dt: float, ops: list[list]) -> None:
        """Reset a stream whose frame rate changes for good (a new source on the same id)."""
        if slot.dt_ema_s is None:
            slot.dt_ema_s = dt
            return
        ratio = dt / slot.dt_ema_s
        if 0.6 < ratio < 1.6:
            slot.n_rate_outliers = 0
            slot.dt_ema_s += 0.05 * (dt - slot.dt_ema_s)
            return
        slot.n_rate_outliers += 1
        if slot.n_rate_outliers >= 8:
            self.counts["rate_changes"] += 1
            self._queue_reset(n, slot.pipeline, frame.t, ops)
            slot.dt_ema_s = dt
            slot.n_rate_outliers = 0

    # -- housekeeping ---------------------------------------------------------
    def evict_idle(self, now_s: float) -> list[Event]:
        """Drop streams silent for ``streams.idle_timeout_s``; returns their end events."""
        timeout = self.config.streams.idle_timeout_s
        events: list[Event] = []
        for stream_id in [s for s, slot in self.streams.items() if now_s - slot.last_seen_s > timeout]:
            slot = self.streams.pop(stream_id)
            events.extend(slot.pipeline.flush(slot.pipeline.last_t or 0.0))
            self.counts["streams_evicted"] += 1
            log.info("stream '%s' evicted after %.1f s idle", stream_id, timeout)
        return events

    def close_all(self) -> list[Event]:
        """End every stream (shutdown); returns their end events."""
        events: list[Event] = []
        for slot in self.streams.values():
            events.extend(slot.pipeline.flush(slot.pipeline.last_t or 0.0))
        self.streams.clear()
        return events

    def reset_stream(self, stream_id: str) -> list[Event] | None:
        """Forget a stream (control ``reset_stream``); returns its end events, None if unknown."""
        slot = self.streams.pop(stream_id, None)
        if slot is None:
            return None
        return slot.pipeline.flush(slot.pipeline.last_t or 0.0)

    def swap_engine(self, engine: Engine) -> None:
        """Use a new index for every stream; their motion so far is forgotten (new words)."""
        self.engine = engine
        self._rebuild()

    def set_params(self, params: LiveParams) -> None:
        self.params = params
        self._rebuild()

    def _rebuild(self) -> None:
        for stream_id, slot in list(self.streams.items()):
            old = slot.pipeline
            try:
                slot.pipeline = StreamPipeline(stream_id, self.engine, self.params, old.joints, old.up,
                                               self.config.build.joint_map)
            except RigError:
                del self.streams[stream_id]

    def describe(self) -> list[dict]:
        """One dict per stream for ``list_streams``."""
        return [{"stream": s, "frames": slot.n_frames, "joints": len(slot.pipeline.joints),
                 "rig": slot.pipeline.mapping.scheme, "up": slot.pipeline.up,
                 "last_seq": slot.pipeline.last_seq, "last_t": slot.pipeline.last_t}
                for s, slot in self.streams.items()]
