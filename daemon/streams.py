"""Live streams: a loaded engine and one pipeline per performer.

:class:`Engine` is a loaded index shared read-only by every stream, :class:`LiveParams` the
per-stream settings ``set_params`` may change, and :class:`StreamPipeline` one stream's own
path for a frame that has passed the table's checks: rig mapping to canonical joints ->
:class:`StreamFeaturizer` (resampling by time to the analysis rate) -> nearest motion word ->
sliding window with incremental scores -> at each hop, the top-K clips (a :class:`Rank`) and
the hysteresis matcher's start/end events, collected in :class:`Outputs`. The table that
routes decoded frames to the pipelines and applies the rules across streams (stream lookup,
limits, sequence and rate checks, batching) lives in ``stream_table.py``
(:class:`~motionwords.daemon.stream_table.StreamTable`). Nothing here opens a socket.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.config import Config, WindowConfig
from motionwords.daemon.engine.features import FEATURE_NAMES, N_JOINTS
from motionwords.daemon.engine.matching import Matcher, MatchEvent, MatchParams
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.engine.store import load_index
from motionwords.daemon.engine.stream_features import StreamFeaturizer
from motionwords.daemon.engine.window import WindowScorer
from motionwords.protocol import rigs
from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.messages import Event, Frame, Rank, RankEntry

__all__ = ["Engine", "LiveParams", "StreamPipeline", "Outputs"]

#: Candidates handed to the matcher: more than top-K, so an active motion that slips to
#: rank K+1 is still seen with its real score instead of 0.
N_MATCH_CANDIDATES = 10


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

