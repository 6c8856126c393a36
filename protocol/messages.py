"""The messages motionwords exchanges, as frozen dataclasses, and ``PROTOCOL_VERSION``.

One class per message kind: :class:`Frame` (sender -> daemon), :class:`Rank` with its
:class:`RankEntry` rows, :class:`Event`, :class:`Status` and :class:`Skeleton` (daemon ->
subscribers), :class:`ControlRequest` and :class:`ControlReply` (control channel). Each
validates itself cheaply on construction and raises the same :class:`ProtocolError`
subclass, with the same ``reason``, that decoding such a message from the wire would, so
that ``wire.decode`` can build messages straight from unpacked maps. The field rules
("printable", ids, names) live in ``fields``; bytes, topics, limits and OSC in ``wire``,
``limits`` and ``osc``, not here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import InvalidFrame
from motionwords.protocol.fields import (
    _bad_value,
    _check_plain,
    _float,
    _id,
    _int,
    _names_problem,
    _schema,
    _str,
    _stream,
)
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

#: Length units a frame may declare; ``"unknown"`` lets the daemon guess from body size.
UNITS = ("m", "cm", "mm", "in", "unknown")
#: Up axes a frame may declare; ``None`` lets the daemon detect it.
UP_AXES = ("y", "z")
EVENT_KINDS = ("start", "end")
#: Commands the daemon implements on the control channel (args in SPEC.md).
CONTROL_COMMANDS = (
    "ping",
    "status",
    "list_streams",
    "list_clips",
    "get_params",
    "set_params",
    "reset_stream",
    "reload",
    "declare_skeleton",
    "forget_skeleton",
)

#: Joints of a :class:`Skeleton` pose: the canonical joints of ``rigs``.
N_CANONICAL_JOINTS = len(CANONICAL_JOINTS)


def _read_only_positions(pos: Any, owner: str, n_joints: int | None) -> NDArray[np.float32]:
    """``pos`` as a read-only float32 (n, 3) array, n >= 1 (= ``n_joints`` when given), all finite."""
    try:
        # float64 input beyond float32 range becomes inf here; non_finite reports it.
        with np.errstate(over="ignore", invalid="ignore"):
            pos = np.asarray(pos, dtype=np.float32)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidFrame(f"{owner}: positions are not numeric (n_joints, 3): {exc}",
                           reason="bad_shape") from exc
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise InvalidFrame(f"{owner}: positions must have shape (n_joints >= 1, 3), got {pos.shape}",
                           reason="bad_shape")
    if n_joints is not None and pos.shape[0] != n_joints:
        raise InvalidFrame(f"{owner} names {n_joints} joints but carries {pos.shape[0]} positions",
                           reason="bad_shape")
    if not np.isfinite(pos).all():
        bad = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
        raise InvalidFrame(f"{owner}: position of joint {bad} is not finite ({pos[bad].tolist()})",
                           reason="non_finite")
    if pos.flags.writeable:
        pos = pos.copy()  # the caller keeps its array; ours must not change under us
        pos.flags.writeable = False
    return pos


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One pose of one stream, sent to the daemon.

    Parameters
    ----------
    stream : str
        Stream id, non-empty and printable (``fields.is_printable``: no C0/C1 controls,
        U+2028/U+2029 or surrogates).
    seq : int
        Sender's frame counter, >= 0.
    t : float
        Sender clock, seconds (any origin; finite).
    positions : array_like, float32 (n_joints, 3), read-only
        Joint positions in ``units``; converted to float32 once and made read-only
        (copied when the caller's array is writeable).
    joints : tuple of str, length n_joints, or None
        Joint names (unique, non-empty, printable), in the row order of ``positions``.
    skeleton : str or None
        Id of a skeleton declared on the control channel (``declare_skeleton``).
        Exactly one of ``joints`` and ``skeleton`` is given.
    units : str
        One of :data:`UNITS`.
    up : {"y", "z"} or None
        Up axis; ``None`` lets the daemon detect it.

    Raises
    ------
    DecodeError
        ``bad_schema`` for a wrong type, ``bad_value`` for a bad seq, t, units or up.
    InvalidFrame
        ``bad_shape`` (positions not (n_joints, 3), n_joints = 0, or not matching
        ``joints``), ``non_finite`` (NaN or inf, including float32 overflow),
        ``bad_joints`` (duplicate or empty names, or both/neither of joints and skeleton).
    """

    stream: str
    seq: int
    t: float
    positions: NDArray[np.float32]
    joints: tuple[str, ...] | None = None
    skeleton: str | None = None
    units: str = "m"
    up: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise fields through the back door, once
        set_(self, "stream", _stream("Frame", self.stream))
        set_(self, "seq", _int("Frame", "seq", self.seq))
        set_(self, "t", _float("Frame", "t", self.t))
        if _str("Frame", "units", self.units, empty=True) not in UNITS:
            raise _bad_value("Frame", "units", f"one of {UNITS}", self.units)
        if _str("Frame", "up", self.up, optional=True, empty=True) not in (None, *UP_AXES):
            raise _bad_value("Frame", "up", f"one of {UP_AXES} or None (nil; OSC spells it '')", self.up)
        if (self.joints is None) == (self.skeleton is None):
            raise InvalidFrame(
                f"Frame for stream {self.stream!r} must name exactly one of joints and skeleton, "
                f"got joints={'None' if self.joints is None else 'given'}, skeleton={self.skeleton!r}",
                reason="bad_joints",
            )
        if self.joints is not None:
            if not isinstance(self.joints, (tuple, list)):
                raise _schema("Frame", "joints", "a tuple of str", self.joints)
            joints = tuple(self.joints)
            problem = _names_problem(joints)
            if problem is not None:
                raise InvalidFrame(f"Frame for stream {self.stream!r}: {problem}, got {joints!r:.80}",
                                   reason="bad_joints")
            set_(self, "joints", joints)
        else:
            _id("Frame", "skeleton", self.skeleton)
        set_(self, "positions", self._checked_positions())

    def _checked_positions(self) -> NDArray[np.float32]:
        n_joints = None if self.joints is None else len(self.joints)
        return _read_only_positions(self.positions, f"Frame for stream {self.stream!r} seq {self.seq}", n_joints)

    @property
    def n_joints(self) -> int:
        return int(self.positions.shape[0])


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
        set_(self, "clip", _int("RankEntry", "clip", self.clip))
        _str("RankEntry", "name", self.name)
        _str("RankEntry", "label", self.label, optional=True, empty=True)
        set_(self, "score", _float("RankEntry", "score", self.score, 0.0, 1.0))
        set_(self, "start_s", _float("RankEntry", "start_s", self.start_s, 0.0))
        set_(self, "end_s", _float("RankEntry", "end_s", self.end_s, self.start_s))
        if self.clip_duration_s is not None:
            duration_s = _float("RankEntry", "clip_duration_s", self.clip_duration_s, 0.0)
            if duration_s == 0.0:
                raise _bad_value("RankEntry", "clip_duration_s", "> 0 or None", duration_s)
            if self.end_s > duration_s:
                # Protocol 1.1: a span lies within its clip (clamp it where it is computed).
                raise _bad_value("RankEntry", "end_s", f"<= clip_duration_s = {duration_s!r}", self.end_s)
            set_(self, "clip_duration_s", duration_s)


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
        set_(self, "stream", _stream("Rank", self.stream))
        set_(self, "seq", _int("Rank", "seq", self.seq))
        set_(self, "t", _float("Rank", "t", self.t))
        set_(self, "latency_ms", _float("Rank", "latency_ms", self.latency_ms, 0.0))
        set_(self, "window_s", _float("Rank", "window_s", self.window_s, 0.0))
        if not isinstance(self.results, (tuple, list)):
            raise _schema("Rank", "results", "a tuple of RankEntry", self.results)
        results = tuple(self.results)
        for i, entry in enumerate(results):
            if not isinstance(entry, RankEntry):
                raise _schema("Rank", f"results[{i}]", "a RankEntry", entry)
            if i and entry.score > results[i - 1].score:
                raise _bad_value("Rank", "results", "sorted by decreasing score",
                                 [e.score for e in results])
        set_(self, "results", results)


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
        set_(self, "stream", _stream("Event", self.stream))
        if self.kind not in EVENT_KINDS:
            raise _bad_value("Event", "kind", f"one of {EVENT_KINDS}", self.kind)
        set_(self, "event_id", _int("Event", "event_id", self.event_id))
        set_(self, "clip", _int("Event", "clip", self.clip))
        _str("Event", "name", self.name)
        _str("Event", "label", self.label, optional=True, empty=True)
        set_(self, "score", _float("Event", "score", self.score, 0.0, 1.0))
        set_(self, "t", _float("Event", "t", self.t))
        if self.kind == "start":
            if self.duration_s is not None:
                raise _bad_value("Event", "duration_s", "None on a 'start' event", self.duration_s)
        else:
            set_(self, "duration_s", _float("Event", "duration_s", self.duration_s, 0.0))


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
        set_(self, "uptime_s", _float("Status", "uptime_s", self.uptime_s, 0.0))
        for name in ("n_streams", "frames_in", "frames_out", "n_clips"):
            set_(self, name, _int("Status", name, getattr(self, name)))
        if not isinstance(self.drops, dict):
            raise _schema("Status", "drops", "a dict of str to int", self.drops)
        drops = {}
        for reason, count in self.drops.items():
            drops[_str("Status", "drops key", reason)] = _int("Status", f"drops[{reason!r}]", count)
        set_(self, "drops", drops)  # a copy: the daemon keeps mutating its own counters
        _str("Status", "index_version", self.index_version, empty=True)
        _str("Status", "index_path", self.index_path, empty=True)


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
        set_(self, "stream", _stream("Skeleton", self.stream))
        set_(self, "seq", _int("Skeleton", "seq", self.seq))
        set_(self, "t", _float("Skeleton", "t", self.t))
        if self.body_size is not None:
            size = _float("Skeleton", "body_size", self.body_size, 0.0)
            if size == 0.0:
                raise _bad_value("Skeleton", "body_size", "> 0 or None", size)
            set_(self, "body_size", size)
        set_(self, "positions", _read_only_positions(self.positions, f"Skeleton for stream {self.stream!r}",
                                                     N_CANONICAL_JOINTS))


@dataclass(frozen=True, slots=True)
class ControlRequest:
    """A command to the daemon on the control channel.

    Parameters
    ----------
    cmd : str
        Usually one of :data:`CONTROL_COMMANDS`; others are carried and refused by
        the daemon with an error reply, so new commands need no protocol change.
    args : dict
        Command arguments: plain data (None, bool, int, float, str, bytes, list,
        dict with str keys). Copied on construction.
    id : int or None
        Echoed in the reply so DEALER clients can match replies to requests.
    """

    cmd: str
    args: dict[str, Any] = field(default_factory=dict)
    id: int | None = None

    def __post_init__(self) -> None:
        _str("ControlRequest", "cmd", self.cmd)
        if not isinstance(self.args, dict):
            raise _schema("ControlRequest", "args", "a dict", self.args)
        _check_plain(self.args, "ControlRequest.args")
        object.__setattr__(self, "args", dict(self.args))
        if self.id is not None:
            object.__setattr__(self, "id", _int("ControlRequest", "id", self.id, None))


@dataclass(frozen=True, slots=True)
class ControlReply:
    """The daemon's answer to one :class:`ControlRequest`.

    Parameters
    ----------
    ok : bool
    result : Any
        Plain data (as for ``ControlRequest.args``); ``None`` when not ok.
    error : str or None
        Why the command failed, as a sentence for people; required when ``ok`` is False,
        None otherwise.
    id : int or None
        The request's id.
    reason : str or None
        Why the command failed, as a code for programs (one of
        ``errors.CONTROL_REASONS``, or a drop reason when the request itself was
        refused); None when ok. Optional on input (protocol 1.0 daemons send none).
    """

    ok: bool
    result: Any = None
    error: str | None = None
    id: int | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.ok, bool):
            raise _schema("ControlReply", "ok", "a bool", self.ok)
        _check_plain(self.result, "ControlReply.result")
        if self.ok and self.error is not None:
            raise _bad_value("ControlReply", "error", "None when ok is True", self.error)
        if self.ok and self.reason is not None:
            raise _bad_value("ControlReply", "reason", "None when ok is True", self.reason)
        if not self.ok:
            _str("ControlReply", "error", self.error)
            _str("ControlReply", "reason", self.reason, optional=True)
        if self.id is not None:
            object.__setattr__(self, "id", _int("ControlReply", "id", self.id, None))


#: Any message ``wire.encode`` accepts and ``wire.decode`` returns.
Message = Frame | Rank | Event | Status | Skeleton | ControlRequest | ControlReply
