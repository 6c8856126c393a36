"""The messages motionwords exchanges, as frozen dataclasses, and ``PROTOCOL_VERSION``.

One class per message kind: :class:`Frame` (sender -> daemon), :class:`Rank` with its
:class:`RankEntry` rows, :class:`Event`, :class:`Status` and :class:`Skeleton` (daemon ->
subscribers); :class:`Frame` lives in ``frame_message``, :class:`ControlRequest` and
:class:`ControlReply` (control channel) in ``control_messages``; all are importable from
here. Each
validates itself cheaply on construction and raises the same :class:`ProtocolError`
subclass, with the same ``reason``, that decoding such a message from the wire would, so
that ``wire.decode`` can build messages straight from unpacked maps. ``RankEntry.fast``,
``Rank.fast`` and ``Skeleton.fast`` (the daemon's own results) skip the checks for values
already in their checked form and run them for anything else: the same message or error. The field rules
("printable", ids) live in ``fields``, names in ``names``; bytes, topics, limits and OSC in ``wire``,
``limits`` and ``osc``, not here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.control_messages import CONTROL_COMMANDS, ControlReply, ControlRequest
from motionwords.protocol.fields import (
    check_float,
    check_int,
    check_positions,
    check_str,
    check_stream,
    schema_error,
    value_error,
)
from motionwords.protocol.frame_message import UNITS, UP_AXES, Frame
from motionwords.protocol.rigs import CANONICAL_JOINTS

__all__ = [
    "PROTOCOL_VERSION",
    "UNITS",
    "UP_AXES",
    "EVENT_KINDS",
    "CONTROL_COMMANDS",
    "CANONICAL_JOINTS",
    "Frame",
    "RankEntry",
    "Rank",
    "Event",
    "Status",
    "Skeleton",
    "ControlRequest",
    "ControlReply",
    "Message",
]

#: ``"major.minor"``. A peer with another major is refused; any minor is accepted.
#: Kept apart from the package version: the wire changes far less often.
PROTOCOL_VERSION = "1.1"

EVENT_KINDS = ("start", "end")

#: Joints of a :class:`Skeleton` pose: the canonical joints of ``rigs``.
N_CANONICAL_JOINTS = len(CANONICAL_JOINTS)


@dataclass(frozen=True, slots=True)
class RankEntry:
    """One clip in a ranking.

    Parameters
    ----------
    clip : int
        Clip number in the index, >= 0.
    name : str
        Clip id (file stem).
    label : str or None
        Action label, if the index has one.
    score : float
        Cosine similarity in [0, 1] (clip rounding noise before constructing).
    start_s, end_s : float
        Matched span within the clip, seconds, ``0 <= start_s <= end_s``, and
        ``end_s <= clip_duration_s`` when that is given (clamp float32 rounding first).
    clip_duration_s : float or None
        Length of the clip, seconds (> 0), so subscribers can place the span
        (OSC ``phase = end_s / clip_duration_s``). ``None`` if unknown.
    """

    clip: int
    name: str
    label: str | None
    score: float
    start_s: float
    end_s: float
    clip_duration_s: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "clip", check_int("RankEntry", "clip", self.clip))
        check_str("RankEntry", "name", self.name)
        check_str("RankEntry", "label", self.label, optional=True, empty=True)
        set_(self, "score", check_float("RankEntry", "score", self.score, 0.0, 1.0))
        set_(self, "start_s", check_float("RankEntry", "start_s", self.start_s, 0.0))
        set_(self, "end_s", check_float("RankEntry", "end_s", self.end_s, self.start_s))
        if self.clip_duration_s is not None:
            duration_s = check_float("RankEntry", "clip_duration_s", self.clip_duration_s, 0.0)
            if duration_s == 0.0:
                raise value_error("RankEntry", "clip_duration_s", "> 0 or None", duration_s)
            if self.end_s > duration_s:
                # Protocol 1.1: a span lies within its clip (clamp it where it is computed).
                raise value_error("RankEntry", "end_s", f"<= clip_duration_s = {duration_s!r}", self.end_s)
            set_(self, "clip_duration_s", duration_s)

    @classmethod
    def fast(cls, clip: int, name: str, label: str | None, score: float, start_s: float, end_s: float,
             clip_duration_s: float | None = None) -> RankEntry:
        """``RankEntry(...)``, cheaper when every value is already as the checks leave it.

        Exact ints and floats in range, a non-empty name (the daemon's own entries): set
        directly. Anything else takes the checking constructor, so the entry, or the error,
        is always the one ``RankEntry(...)`` gives.
        """
        if (type(clip) is int and 0 <= clip < _FAST_INT_LIMIT and type(name) is str and name
                and (label is None or type(label) is str) and type(score) is float and 0.0 <= score <= 1.0
                and type(start_s) is float and type(end_s) is float and 0.0 <= start_s <= end_s < _INF
                and (clip_duration_s is None or (type(clip_duration_s) is float
                                                 and end_s <= clip_duration_s < _INF and clip_duration_s > 0.0))):
            entry = object.__new__(cls)
            for key, value in zip(_ENTRY_FIELDS, (clip, name, label, score, start_s, end_s, clip_duration_s)):
                object.__setattr__(entry, key, value)
            return entry
        return cls(clip, name, label, score, start_s, end_s, clip_duration_s)


@dataclass(frozen=True, slots=True)
class Rank:
    """The top clips for one stream after one frame.

    Parameters
    ----------
    stream : str
    seq : int
        ``seq`` of the frame that produced this ranking.
    t : float
        ``t`` of that frame (sender clock, seconds).
    latency_ms : float
        Daemon time from receiving the frame to publishing this, milliseconds, >= 0.
    results : tuple of RankEntry
        Best first: scores must not increase along the tuple. May be empty.
    window_s : float
        Length of the live window that was queried, seconds, >= 0.
    """

    stream: str
    seq: int
    t: float
    latency_ms: float
    results: tuple[RankEntry, ...]
    window_s: float

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "stream", check_stream("Rank", self.stream))
        set_(self, "seq", check_int("Rank", "seq", self.seq))
        set_(self, "t", check_float("Rank", "t", self.t))
        set_(self, "latency_ms", check_float("Rank", "latency_ms", self.latency_ms, 0.0))
        set_(self, "window_s", check_float("Rank", "window_s", self.window_s, 0.0))
        if not isinstance(self.results, (tuple, list)):
            raise schema_error("Rank", "results", "a tuple of RankEntry", self.results)
        results = tuple(self.results)
        for i, entry in enumerate(results):
            if not isinstance(entry, RankEntry):
                raise schema_error("Rank", f"results[{i}]", "a RankEntry", entry)
            if i and entry.score > results[i - 1].score:
                raise value_error("Rank", "results", "sorted by decreasing score",
                                 [e.score for e in results])
        set_(self, "results", results)

    @classmethod
    def fast(cls, stream: str, seq: int, t: float, latency_ms: float, results: tuple[RankEntry, ...],
             window_s: float) -> Rank:
        """``Rank(...)``, cheaper when every value is already as the checks leave it (see ``RankEntry.fast``)."""
        if (type(seq) is int and 0 <= seq < _FAST_INT_LIMIT and type(t) is float and -_INF < t < _INF
                and type(latency_ms) is float and 0.0 <= latency_ms < _INF and type(window_s) is float
                and 0.0 <= window_s < _INF and type(results) is tuple and _sorted_entries(results)):
            rank = object.__new__(cls)
            for key, value in zip(_RANK_FIELDS, (check_stream("Rank", stream), seq, t, latency_ms, results,
                                                 window_s)):
                object.__setattr__(rank, key, value)
            return rank
        return cls(stream, seq, t, latency_ms, results, window_s)


@dataclass(frozen=True, slots=True)
class Event:
    """A match starting or ending on one stream (hysteresis of the matcher).

    Parameters
    ----------
    stream : str
    kind : {"start", "end"}
    event_id : int
        >= 0; the ``start`` and ``end`` of one match share it.
    clip : int
    name : str
    label : str or None
    score : float
        In [0, 1]: the score that crossed the threshold (start) or the last one (end).
    t : float
        Sender clock of the frame that triggered the event, seconds.
    duration_s : float or None
        ``None`` on ``start``; the match length, seconds, >= 0, on ``end``.
    """

    stream: str
    kind: str
    event_id: int
    clip: int
    name: str
    label: str | None
    score: float
    t: float
    duration_s: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "stream", check_stream("Event", self.stream))
        if self.kind not in EVENT_KINDS:
            raise value_error("Event", "kind", f"one of {EVENT_KINDS}", self.kind)
        set_(self, "event_id", check_int("Event", "event_id", self.event_id))
        set_(self, "clip", check_int("Event", "clip", self.clip))
        check_str("Event", "name", self.name)
        check_str("Event", "label", self.label, optional=True, empty=True)
        set_(self, "score", check_float("Event", "score", self.score, 0.0, 1.0))
        set_(self, "t", check_float("Event", "t", self.t))
        if self.kind == "start":
            if self.duration_s is not None:
                raise value_error("Event", "duration_s", "None on a 'start' event", self.duration_s)
        else:
            set_(self, "duration_s", check_float("Event", "duration_s", self.duration_s, 0.0))


@dataclass(frozen=True, slots=True)
class Status:
    """The daemon's health, published once a second on topic ``status``.

    Parameters
    ----------
    uptime_s : float
        Seconds since the daemon started, >= 0.
    n_streams : int
        Streams currently tracked.
    frames_in : int
        Frames received since start (dropped ones included).
    frames_out : int
        Rankings published since start.
    drops : dict of str to int
        Messages dropped since start, by reason (see ``wire.REASONS``, ``osc.REASONS``).
    index_version : str
        Format/tool version of the loaded index.
    index_path : str
        Where the index was loaded from (may be empty).
    n_clips : int
        Clips in the loaded index.
    """

    uptime_s: float
    n_streams: int
    frames_in: int
    frames_out: int
    drops: dict[str, int]
    index_version: str
    index_path: str
    n_clips: int

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "uptime_s", check_float("Status", "uptime_s", self.uptime_s, 0.0))
        for name in ("n_streams", "frames_in", "frames_out", "n_clips"):
            set_(self, name, check_int("Status", name, getattr(self, name)))
        if not isinstance(self.drops, dict):
            raise schema_error("Status", "drops", "a dict of str to int", self.drops)
        drops = {}
        for reason, count in self.drops.items():
            drops[check_str("Status", "drops key", reason)] = check_int("Status", f"drops[{reason!r}]", count)
        set_(self, "drops", drops)  # a copy: the daemon keeps mutating its own counters
        check_str("Status", "index_version", self.index_version, empty=True)
        check_str("Status", "index_path", self.index_path, empty=True)


@dataclass(frozen=True, slots=True, eq=False)
class Skeleton:
    """A stream's canonical pose at the analysis rate, republished on topic ``skeleton/<stream>``.

    What the daemon's features see of a performer: the 15 joints of
    :data:`CANONICAL_JOINTS` after the rig mapping, turned to Y-up, in body units.

    Parameters
    ----------
    stream : str
        Stream id, as in the frames.
    seq : int
        ``seq`` of the sender frame whose arrival produced this pose, >= 0.
    t : float
        Time of this pose on the sender clock, seconds: a point of the stream's
        analysis grid (poses are resampled to the index rate, so ``t`` is at or before
        that frame's own ``t``).
    positions : array_like, float32 (15, 3), read-only
        Joint positions in :data:`CANONICAL_JOINTS` order, Y-up, in body units: the
        sender's positions divided by the body size ``s`` of that pose (the mean
        humerus length, as the features define it). The origin is the sender's (scaled):
        subtract ``positions[0]`` (the root) for a root-relative pose.
    body_size : float or None
        ``s`` in the sender's units (> 0), to go back to them; ``None`` if not given.

    Raises
    ------
    DecodeError
        ``bad_schema``/``bad_value`` for stream, seq, t or body_size.
    InvalidFrame
        ``bad_shape`` (positions not (15, 3) numbers), ``non_finite`` (NaN or inf).
    """

    stream: str
    seq: int
    t: float
    positions: NDArray[np.float32]
    body_size: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "stream", check_stream("Skeleton", self.stream))
        set_(self, "seq", check_int("Skeleton", "seq", self.seq))
        set_(self, "t", check_float("Skeleton", "t", self.t))
        if self.body_size is not None:
            size = check_float("Skeleton", "body_size", self.body_size, 0.0)
            if size == 0.0:
                raise value_error("Skeleton", "body_size", "> 0 or None", size)
            set_(self, "body_size", size)
        set_(self, "positions", check_positions(self.positions, f"Skeleton for stream {self.stream!r}",
                                                     N_CANONICAL_JOINTS))

    @classmethod
    def fast(cls, stream: str, seq: int, t: float, positions: NDArray[np.float32],
             body_size: float | None = None) -> Skeleton:
        """``Skeleton(...)``, cheaper when every value is already as the checks leave it.

        ``positions`` a read-only, finite float32 (15, 3) ndarray (kept, not copied); exact
        int and floats in range. Anything else takes the checking constructor, so the
        skeleton, or the error, is always the one ``Skeleton(...)`` gives.
        """
        return cls._fast(stream, seq, t, positions, body_size, finite=False)

    @classmethod
    def fast_many(cls, streams: Sequence[str], seqs: Sequence[int], ts: Sequence[float],
                  positions: NDArray[np.float32], body_sizes: Sequence[float | None]) -> list[Skeleton]:
        """``Skeleton.fast`` of each pose of a read-only float32 (n, 15, 3) stack (views; finite checked once)."""
        finite = bool(type(positions) is np.ndarray and positions.dtype == _FLOAT32 and positions.ndim == 3
                      and not positions.flags.writeable and np.isfinite(positions).all())
        return [cls._fast(*args, finite=finite) for args in zip(streams, seqs, ts, positions, body_sizes)]

    @classmethod
    def _fast(cls, stream: str, seq: int, t: float, positions: NDArray[np.float32], body_size: float | None,
              finite: bool) -> Skeleton:  # finite: positions known finite (else checked here)
        if (type(seq) is int and 0 <= seq < _FAST_INT_LIMIT and type(t) is float and -_INF < t < _INF
                and (body_size is None or (type(body_size) is float and 0.0 < body_size < _INF))
                and type(positions) is np.ndarray and positions.dtype == _FLOAT32
                and positions.shape == _POSE_SHAPE and not positions.flags.writeable
                and (finite or np.isfinite(positions).all())):
            skeleton = object.__new__(cls)
            for key, value in zip(_SKELETON_FIELDS, (check_stream("Skeleton", stream), seq, t, positions,
                                                     body_size)):
                object.__setattr__(skeleton, key, value)
            return skeleton
        return cls(stream, seq, t, positions, body_size)


# What the ``fast`` constructors set directly (anything else goes through the checks).
_FAST_INT_LIMIT = 2**63
_INF = float("inf")
_FLOAT32 = np.dtype(np.float32)
_POSE_SHAPE = (N_CANONICAL_JOINTS, 3)
_ENTRY_FIELDS = ("clip", "name", "label", "score", "start_s", "end_s", "clip_duration_s")
_RANK_FIELDS = ("stream", "seq", "t", "latency_ms", "results", "window_s")
_SKELETON_FIELDS = ("stream", "seq", "t", "positions", "body_size")


def _sorted_entries(results: tuple[RankEntry, ...]) -> bool:
    """Whether ``results`` are RankEntry objects by non-increasing score (``Rank``'s rule)."""
    previous = _INF
    for entry in results:
        if type(entry) is not RankEntry or entry.score > previous:
            return False
        previous = entry.score
    return True


#: Any message ``wire.encode`` accepts and ``wire.decode`` returns.
Message = Frame | Rank | Event | Status | Skeleton | ControlRequest | ControlReply
