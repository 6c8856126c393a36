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
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.config import Config, WindowConfig, build_config_from_index
from motionwords.daemon.engine.features import FEATURE_NAMES, N_JOINTS
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.matching import Matcher, MatchEvent, MatchParams
from motionwords.daemon.engine.poses import body_size
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.engine.store import MANIFEST_FILE, load_index
from motionwords.daemon.engine.stream_features import StreamFeaturizer
from motionwords.daemon.engine.vocabularies import VocabularySet
from motionwords.daemon.engine.window import WindowScorer
from motionwords.protocol import rigs
from motionwords.protocol.errors import ConfigError, IndexFormatError, InvalidFrame
from motionwords.protocol.messages import Event, Frame, Rank, RankEntry, Skeleton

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

    vocabulary: VocabularySet
    index: MotionIndex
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
    def load(cls, path: str | Path) -> Engine:
        """Load and validate an index directory (raises IndexFormatError naming the file).

        The one place every user of an index goes through (``serve``, reload, ``query``,
        ``tag``): :func:`~motionwords.daemon.engine.store.load_index` checks the files,
        arrays and clip records (``engine/index_checks.py``); here the feature table and
        the recorded build settings (``config.build_config_from_index``: the ``[build]``
        rules, e.g. ``soft_words`` an int in 1..16, ``rate_hz`` in 1..1000 and equal to
        the index's) are checked, and the scoring tables built.
        """
        loaded = load_index(path)
        manifest_path = str(Path(path) / MANIFEST_FILE)
        if tuple(loaded.feature_names) != tuple(FEATURE_NAMES):
            raise IndexFormatError(
                f"the index was built with {len(loaded.feature_names)} features "
                f"({', '.join(loaded.feature_names[:3])}, ...); this version computes {len(FEATURE_NAMES)} "
                f"({', '.join(FEATURE_NAMES[:3])}, ...): rebuild the index with `motionwords build`",
                path=str(path))
        try:
            build = build_config_from_index(loaded.config)
        except ConfigError as exc:
            raise IndexFormatError(f"the index's build settings are refused: {exc}", path=manifest_path) from exc
        section = loaded.config.get("build")
        recorded = section if isinstance(section, dict) else loaded.config
        if "rate_hz" in recorded and build.rate_hz != float(loaded.index.rate_hz_):
            raise IndexFormatError(f"build.rate_hz is {build.rate_hz} but index.rate_hz is "
                                   f"{loaded.index.rate_hz_}; they must agree", path=manifest_path)
        try:
            tables = ScoringTables.from_index(loaded.index)
        except IndexFormatError as exc:
            if exc.path is not None:
                raise
            raise IndexFormatError(str(exc), path=manifest_path) from exc
        clips = tuple(loaded.clips)
        return cls(
            vocabulary=loaded.vocabulary,
            index=loaded.index,
            tables=tables,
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

    def same_words(self, other: Engine) -> bool:
        """Whether ``other`` turns every frame into the very words this engine does.

        True for the same index (same ``version``, a content hash) or, across indexes,
        for the same analysis rate, soft-assignment settings and vocabularies (centroids,
        scaling and blocks): a stream's window of words then means the same in both.
        """
        if self.version == other.version and self.version != "unknown":
            return True
        keys = ("soft_words", "soft_width")
        if self.rate_hz != other.rate_hz or any(self.build_config.get(k) != other.build_config.get(k) for k in keys):
            return False
        a, b = _vocabulary_arrays(self.vocabulary), _vocabulary_arrays(other.vocabulary)
        return a is not None and b is not None and len(a) == len(b) and all(
            x.shape == y.shape and bool(np.array_equal(x, y)) for x, y in zip(a, b))


def _vocabulary_arrays(vocabulary: object) -> list[NDArray] | None:
    """The arrays that decide a (set of) vocabulary's words, or None when they cannot be read."""
    try:
        out: list[NDArray] = []
        for v in vocabulary.vocabularies:  # type: ignore[attr-defined]
            out += [np.asarray(v.centroids_), np.asarray(v.shift_), np.asarray(v.scale_)]
        for block in vocabulary.blocks:  # type: ignore[attr-defined]
            out += [np.asarray(block.columns), np.asarray(block.weight)]
        return out
    except AttributeError:
        return None


def _duration(clip: dict) -> float | None:
    value = clip.get("duration_s")
    return float(value) if isinstance(value, (int, float)) and value > 0 else None


@dataclass(frozen=True, slots=True)
class LiveParams:
    """The per-stream settings ``set_params`` may change at run time: ``[window]`` and ``[match]``."""

    window: WindowConfig = field(default_factory=WindowConfig)
    match: MatchParams = field(default_factory=MatchParams)

    @classmethod
    def from_config(cls, config: Config) -> LiveParams:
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

    def extend(self, other: Outputs) -> None:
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
        # Live words are assigned the way the index counted its documents (build.fit_engine):
        # one word per frame for one plain vocabulary and hard assignment, otherwise the
        # build.soft_words nearest words of every vocabulary, weighted.
        vocabulary = engine.vocabulary
        self._soft_words = int(engine.build_config.get("soft_words", 1))
        self._soft_width = float(engine.build_config.get("soft_width", 1.5))
        self._weighted = self._soft_words > 1 or not vocabulary.is_plain
        self.scorer = WindowScorer(engine.tables, window, hop, min_fill_frames=min_fill,
                                   n_words_per_frame=self._soft_words * vocabulary.n_blocks)
        self.matcher = Matcher(params.match, event_ids=event_ids)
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
        # (seq, grid time, pose (15, 3) float64) of the newest analysis-grid pose not taken yet.
        self._pose: tuple[int, float, NDArray[np.float64]] | None = None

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

    def use_engine(self, engine: Engine, keep_match: bool) -> list[Event]:
        """Go on with ``engine``, which assigns the same words (``Engine.same_words``).

        The window's words stay and are scored against the new index at once (so the next
        hop ranks as usual); the match goes on when ``keep_match``, else it ends here (its
        end events are returned, named from the old index).
        """
        events = [] if keep_match else self.flush(self.last_t or 0.0)
        self.engine = engine
        self.scorer.use_tables(engine.tables)
        return events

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
        self.check_pose(frame)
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
        step = self.featurizer._advance(canonical, frame.t)
        if step is not None:
            # The newest grid pose, for the skeleton topic (take_skeleton): kept, not copied.
            f = self.featurizer
            self._pose = (frame.seq, f._t0 + (f._next_k - 1) / f.rate_hz, step[0][-1])
        return step

    def take_skeleton(self) -> Skeleton | None:
        """The newest analysis-grid pose made since the last call, as a :class:`Skeleton`, or None.

        Canonical joints, Y-up, divided by the pose's body size (mean humerus length, as the
        features measure it); ``t`` is the grid time, ``seq`` the frame that completed it.
        The service publishes it on ``skeleton/<stream>`` when ``service.skeleton_topic`` is on.
        """
        if self._pose is None:
            return None
        seq, t, pos = self._pose
        self._pose = None
        size = float(body_size(pos[None])[0])
        if not size > 0.0:  # a collapsed pose: nothing to scale by
            return None
        return Skeleton(stream=self.stream, seq=seq, t=t, positions=(pos / size).astype(np.float32), body_size=size)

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
        entries: list[RankEntry] = []
        candidates = []
        starts, ends = tables.doc_start_s, tables.doc_end_s
        for clip, score, doc in zip(top.clips.tolist(), top.scores.tolist(), top.docs.tolist()):
            name, label = self.engine.clip_names[clip], self.engine.clip_labels[clip]
            score = min(max(score, 0.0), 1.0)
            candidates.append((label or name, clip, label, score))
            if len(entries) < self.params.top_k:
                start_s = float(starts[doc]) if doc >= 0 and starts is not None else 0.0
                end_s = float(ends[doc]) if doc >= 0 and ends is not None else 0.0
                duration_s = self.engine.clip_durations_s[clip]
                if duration_s is not None:
                    # SPEC 4.2: start_s <= end_s <= clip_duration_s; the float32 span tables,
                    # widened, can overshoot the float64 duration by their rounding.
                    start_s, end_s = min(start_s, duration_s), min(end_s, duration_s)
                entries.append(RankEntry(clip=clip, name=name, label=label, score=score,
                                         start_s=start_s, end_s=end_s, clip_duration_s=duration_s))
        # Until the window holds event_min_fill of its words the matcher sees no candidate:
        # rankings go out early, but a start on a second of motion is too often wrong.
        if self.scorer.window.n_filled < self._event_fill:
            candidates = []
        out.events.extend(self._events(self.matcher.update(frame.t, candidates)))
        latency_ms = (time.monotonic() - received_s) * 1000.0
        # The seconds the window actually holds (a third of window_s while it fills).
        window_s = self.scorer.window.n_filled / self.engine.rate_hz
        out.ranks.append(Rank(stream=self.stream, seq=frame.seq, t=frame.t, latency_ms=latency_ms,
                              results=tuple(entries), window_s=window_s))

    def flush(self, t_s: float) -> list[Event]:
        """End an active match (the stream stops or is evicted)."""
        return self._events(self.matcher.flush(t_s))

    def _events(self, events: list[MatchEvent]) -> list[Event]:
        return [Event(stream=self.stream, kind=e.kind, event_id=e.event_id, clip=e.clip,
                      name=self.engine.clip_names[e.clip], label=e.label, score=e.score,
                      t=e.t_s, duration_s=e.duration_s) for e in events]

