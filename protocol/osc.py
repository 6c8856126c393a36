"""OSC: every address motionwords uses, inbound frame assembly and outbound datagrams.

Inbound (UDP to the daemon), a frame arrives either as one bundle holding ``/mw/frame`` then one ``/mw/joint`` per
joint (the end of the bundle commits it), or, for senders that cannot bundle, as single-message datagrams
``/mw/frame``, ``/mw/joint``..., ``/mw/commit``. :class:`OscFrameAssembler` turns datagrams into
:class:`~motionwords.protocol.messages.Frame` objects; bundle time tags are ignored (a frame's time is its ``t``).
Outbound, :func:`rank_bundle` and :func:`event_message` build datagrams for TouchDesigner, Max or Unity, and
:func:`frame_bundle` / :func:`frame_messages` build a sender's. Sockets are the caller's: this module turns bytes into
messages and back. Datagrams are split, parsed and built by :mod:`motionwords.protocol.osc_codec` (its walker is
importable from here too); :mod:`motionwords.protocol.osc_layout` reads a bundle laid out as its stream's last.
"""

from __future__ import annotations

import struct
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from pythonosc import osc_message

from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded, ProtocolError
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import Event, Frame, Rank, RankEntry
from motionwords.protocol.osc_codec import (
    build_bundle,
    build_message,
    int_arg,
    is_bundle,
    is_number,
    message_address,
    osc_name,
    parse_message,
    read_string,
    split_datagram,
)
from motionwords.protocol.osc_layout import FrameLayouts

__all__ = [
    "ADDR_FRAME", "ADDR_JOINT", "ADDR_COMMIT", "ADDR_MATCH", "ADDR_EVENT", "RANK_FIELDS", "REASONS",
    "osc_name", "rank_address", "OscFrameAssembler", "rank_bundle", "event_message", "frame_bundle",
    "frame_messages", "is_bundle", "split_datagram", "message_address", "parse_message",
]

#: Inbound: stream s, seq i|h, t f|d|i|h [, units s [, up s ("" = detect)]]. Opens a frame.
ADDR_FRAME = "/mw/frame"
#: Inbound: name s, x, y, z (f|d|i|h). Adds a joint to the open frame.
ADDR_JOINT = "/mw/joint"
#: Inbound, plain form: stream s. Commits the open frame.
ADDR_COMMIT = "/mw/commit"
#: Outbound, one per ranked clip: stream s, rank i, clip name s, label s, score f, start_s f, end_s f.
ADDR_MATCH = "/mw/match"
#: Outbound: stream s, kind s, event_id i, clip name s, label s, score f, t f.
ADDR_EVENT = "/mw/event"
#: Outbound numeric channels per rank slot: /mw/<stream>/rank/<i>/<field>.
RANK_FIELDS = ("score", "clip", "phase")
_INBOUND = (ADDR_FRAME, ADDR_JOINT, ADDR_COMMIT)
_JOINT_HEAD = b"/mw/joint\x00\x00\x00,sfff\x00\x00\x00"  # address and type tags of (name s, x y z f)
_XYZ = struct.Struct(">fff")

#: Every ``reason`` ``OscFrameAssembler.feed`` can raise with.
REASONS = (
    "too_large",            # LimitExceeded: datagram > max_message_bytes
    "osc_parse",            # DecodeError: not OSC, truncated, bad bundle framing, bad UTF-8
    "osc_address",          # DecodeError: an address that is not /mw/frame, /mw/joint, /mw/commit
    "osc_args",             # DecodeError: wrong number or types of arguments
    "osc_no_header",        # InvalidFrame: /mw/joint or /mw/commit without an open /mw/frame
    "osc_incomplete",       # InvalidFrame: a new /mw/frame arrived before the open one was committed
    "osc_stream_mismatch",  # InvalidFrame: /mw/commit names another stream than the open frame
    "too_many_streams",     # LimitExceeded: more open frames (or frames per bundle) than max_streams
    "too_long",             # LimitExceeded: stream id or joint name over its limit
    "too_many_joints",      # LimitExceeded: more than max_joints /mw/joint in one frame
    "bad_value", "bad_shape", "non_finite", "bad_joints",  # from Frame, as in wire
)

def rank_address(stream: str, i: int, field_name: str) -> str:
    """``/mw/<osc_name(stream)>/rank/<i>/<field_name>``, ``i`` 0-based, field in RANK_FIELDS.

    >>> rank_address("stage 1/left", 0, "score")
    '/mw/stage_1_left/rank/0/score'
    """
    return f"/mw/{osc_name(stream)}/rank/{i}/{field_name}"


# -- inbound ------------------------------------------------------------------------


@dataclass(slots=True)
class _Partial:
    """A frame being assembled: its header and the joints received so far."""

    stream: str
    seq: int
    t: float
    units: str
    up: str | None
    names: list[str] = field(default_factory=list)
    xyz: list[float] = field(default_factory=list)

    def commit(self) -> Frame:
        positions = np.array(self.xyz, dtype=np.float64).reshape(len(self.names), 3)
        # Frame takes any real array and converts it to float32 once (refusing overflow as non_finite).
        return Frame(stream=self.stream, seq=self.seq, t=self.t, positions=cast(NDArray[np.float32], positions),
                     joints=tuple(self.names), units=self.units, up=self.up)


class OscFrameAssembler:
    """Turns inbound OSC datagrams into Frames, bundle form or plain form.

    Bundle form: one datagram, a bundle of ``/mw/frame`` then ``/mw/joint`` x n;
    each ``/mw/frame`` in it opens a frame, committed at the next ``/mw/frame`` or
    the end of the bundle (``/mw/commit`` inside is allowed). A bundle stands alone.
    Plain form: ``/mw/frame``, ``/mw/joint``..., ``/mw/commit`` as separate
    datagrams; the open frame is kept per ``source`` (a sender's address), since
    ``/mw/joint`` does not name its stream. At most ``max_streams`` sources keep an
    open frame; a new one evicts the oldest.

    Parameters
    ----------
    limits : Limits
        ``max_message_bytes`` per datagram, ``max_joints`` per frame, ``max_streams``
        open frames (and frames per bundle), ``max_stream_id_len``, ``max_name_len``.
    """

    def __init__(self, limits: Limits = DEFAULT_LIMITS) -> None:
        self.limits = limits
        self._open: dict[Hashable, _Partial] = {}
        self._layouts = FrameLayouts(ADDR_FRAME, _JOINT_HEAD, self._header)  # frame_bundle's, learnt per stream

    @property
    def n_open(self) -> int:
        """Plain-form frames opened and not yet committed."""
        return len(self._open)

    def feed(self, datagram: bytes, source: Hashable = None) -> list[Frame]:
        """Parse one UDP datagram; return the frames it completes (often none).

        Parameters
        ----------
        datagram : bytes-like
            One datagram as received.
        source : hashable, optional
            Who sent it, e.g. the ``(host, port)`` from ``recvfrom``; keys the
            plain form's open frame. ``None`` if there is a single sender.

        Returns
        -------
        list of Frame

        Raises
        ------
        ProtocolError
            ``DecodeError``, ``InvalidFrame`` or ``LimitExceeded`` with ``reason`` in
            :data:`REASONS`; nothing else, whatever the bytes. A bundle is accepted or
            refused whole. In the plain form the datagram's effect is kept when the
            error only reports a loss: a ``/mw/frame`` that replaced an uncommitted
            frame (``osc_incomplete``) or evicted another source's (``too_many_streams``)
            is still open. Any error on a ``/mw/joint`` drops that source's open frame; a
            refused ``/mw/commit`` leaves it open.
        """
        known = self._layouts.read(datagram, self.limits)  # a bundle laid out as its stream's last one
        if known is not None:
            return [known]
        elements = split_datagram(datagram, self.limits)
        if is_bundle(datagram):
            frames = self._feed_bundle(elements)
            self._layouts.learn(datagram, frames, self.limits)
            return frames
        address, args = parse_message(elements[0], _INBOUND)
        return self._feed_plain(address, args, source)

    def _feed_bundle(self, elements: list[bytes]) -> list[Frame]:
        frames: list[Frame] = []
        current: _Partial | None = None
        for element in elements:
            if current is not None and element.startswith(_JOINT_HEAD):
                # The common element, read straight: what parse_message reads for it.
                name = read_string(element, len(_JOINT_HEAD))
                if name is not None and name[1] + _XYZ.size <= len(element):
                    args = [name[0], *_XYZ.unpack_from(element, name[1])]
                    self._add_joint(current, self._joint_name(args), args)
                    continue
            address, args = parse_message(element, _INBOUND)
            if address == ADDR_FRAME:
                if current is not None:
                    frames.append(current.commit())
                current = self._header(args)
            elif current is None:
                if address == ADDR_JOINT:
                    self._joint_name(args)
                else:
                    self._commit_stream(args)
                raise InvalidFrame(f"OSC bundle has {address} before any {ADDR_FRAME}", reason="osc_no_header")
            elif address == ADDR_JOINT:
                self._add_joint(current, self._joint_name(args), args)
            else:
                self._check_commit(current, self._commit_stream(args))
                frames.append(current.commit())
                current = None
            self._check_n_frames(frames)
        if current is not None:
            frames.append(current.commit())
            self._check_n_frames(frames)
        return frames

    def _check_n_frames(self, frames: list[Frame]) -> None:
        if len(frames) > self.limits.max_streams:
            raise LimitExceeded(f"OSC bundle holds more than max_streams={self.limits.max_streams} frames",
                                reason="too_many_streams")

    def _feed_plain(self, address: str, args: list[Any], source: Hashable) -> list[Frame]:
        if address == ADDR_FRAME:
            partial = self._header(args)
            replaced = self._open.pop(source, None)
            evicted = None
            if len(self._open) >= self.limits.max_streams:
                oldest = next(iter(self._open))  # dicts keep insertion order: the oldest open frame
                evicted = (oldest, self._open.pop(oldest))
            self._open[source] = partial
            if replaced is not None:
                raise InvalidFrame(f"stream {replaced.stream!r} seq {replaced.seq} was never committed "
                                   f"({len(replaced.names)} joints) before {ADDR_FRAME} seq {partial.seq}; "
                                   "it was dropped", reason="osc_incomplete")
            if evicted is not None:
                raise LimitExceeded(f"more than max_streams={self.limits.max_streams} senders have open "
                                    f"frames; dropped the oldest, stream {evicted[1].stream!r} from "
                                    f"{evicted[0]!r}", reason="too_many_streams")
            return []
        # Arguments before state: a malformed message is osc_args whatever is open.
        if address == ADDR_JOINT:
            try:
                name = self._joint_name(args)
                self._add_joint(self._open_frame(address, source), name, args)
            except ProtocolError:
                self._open.pop(source, None)  # a frame missing a joint must not be committed later
                raise
            return []
        stream = self._commit_stream(args)
        partial = self._open_frame(address, source)
        self._check_commit(partial, stream)
        del self._open[source]
        return [partial.commit()]

    def _open_frame(self, address: str, source: Hashable) -> _Partial:
        partial = self._open.get(source)
        if partial is None:
            raise InvalidFrame(f"{address} from {source!r} without an open {ADDR_FRAME}",
                               reason="osc_no_header")
        return partial

    def _header(self, args: list[Any]) -> _Partial:
        if not (3 <= len(args) <= 5 and type(args[0]) is str and type(args[1]) is int and is_number(args[2])
                and all(type(a) is str for a in args[3:])):
            raise DecodeError(f"{ADDR_FRAME} takes (stream s, seq i, t f [, units s [, up s]]), got "
                              f"{args!r:.80}", reason="osc_args")
        stream = args[0]
        if len(stream) > self.limits.max_stream_id_len:
            raise LimitExceeded(f"stream id {stream[:40]!r}... is {len(stream)} characters; the limit is "
                                f"max_stream_id_len={self.limits.max_stream_id_len}", reason="too_long")
        # OSC has no nil: an empty string is how it spells one (SPEC 2), so "" is the default.
        units = args[3] if len(args) > 3 and args[3] else "m"
        up = args[4] if len(args) > 4 and args[4] else None
        return _Partial(stream=stream, seq=args[1], t=float(args[2]), units=units, up=up)

    def _joint_name(self, args: list[Any]) -> str:
        if not (len(args) == 4 and type(args[0]) is str and all(is_number(a) for a in args[1:])):
            raise DecodeError(f"{ADDR_JOINT} takes (name s, x f, y f, z f), got {args!r:.80}", reason="osc_args")
        if len(args[0]) > self.limits.max_name_len:
            raise LimitExceeded(f"joint name {args[0][:40]!r}... is {len(args[0])} characters; the limit is "
                                f"max_name_len={self.limits.max_name_len}", reason="too_long")
        return args[0]

    def _add_joint(self, partial: _Partial, name: str, args: list[Any]) -> None:
        if len(partial.names) >= self.limits.max_joints:
            raise LimitExceeded(f"frame for stream {partial.stream!r} has more than max_joints="
                                f"{self.limits.max_joints} {ADDR_JOINT} messages", reason="too_many_joints")
        partial.names.append(name)
        partial.xyz.extend(args[1:])

    @staticmethod
    def _commit_stream(args: list[Any]) -> str:
        if not (len(args) == 1 and type(args[0]) is str):
            raise DecodeError(f"{ADDR_COMMIT} takes (stream s), got {args!r:.80}", reason="osc_args")
        return args[0]

    @staticmethod
    def _check_commit(partial: _Partial, stream: str) -> None:
        if stream != partial.stream:
            raise InvalidFrame(f"{ADDR_COMMIT} for stream {stream!r:.60} but the open frame is stream "
                               f"{partial.stream!r}", reason="osc_stream_mismatch")


# -- outbound -----------------------------------------------------------------------


def _phase(entry: RankEntry) -> float:
    if entry.clip_duration_s is None:
        return -1.0
    return min(entry.end_s / entry.clip_duration_s, 1.0)


def rank_bundle(rank: Rank, clip_count: int | None = None, *, n_slots: int | None = None) -> bytes:
    """One OSC bundle for a ranking: numeric channels per slot, plus ``/mw/match`` per entry.

    For each slot ``i`` in ``range(n_slots)``: ``/mw/<stream>/rank/<i>/score`` (f, in
    [0, 1]), ``.../clip`` (i, clip number) and ``.../phase`` (f, ``end_s /
    clip_duration_s`` clipped to 1: how far into the clip the live motion is), the
    numeric-only channels TouchDesigner's OSC In CHOP reads. Slots past the results
    carry score 0, clip -1, phase -1 (phase is also -1 when the duration is unknown),
    so the channel set never changes. Then ``/mw/match`` (stream s, rank i, clip name
    s, label s or "", score f, start_s f, end_s f) for each of the first ``n_slots``
    entries, for Max and Unity.

    Parameters
    ----------
    rank : Rank
    clip_count : int, optional
        Clips in the index. When given, every entry's clip number must be below it,
        since receivers index their own clip tables with it.
    n_slots : int, optional
        Slots to publish; default ``len(rank.results)``. The daemon passes its
        configured ``window.top_k`` for the life of the process (SPEC 9), not the live
        one, so receivers see a fixed channel set whatever ``set_params`` does: fewer
        results leave empty slots, more are cut to the first ``n_slots``.

    Returns
    -------
    bytes
        One datagram (bundle, time tag "immediately").

    Raises
    ------
    ValueError
        If ``n_slots`` is not an int >= 0, or a clip number is not below ``clip_count``.
    """
    n = len(rank.results) if n_slots is None else n_slots
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"rank_bundle: n_slots must be an int >= 0, got {n_slots!r}")
    if clip_count is not None:
        bad = [e.clip for e in rank.results if e.clip >= clip_count]
        if bad:
            raise ValueError(f"rank_bundle: stream {rank.stream!r} ranks clip {bad[0]}, but the index "
                             f"has clip_count={clip_count} clips")
    messages = []
    for i in range(n):
        if i < len(rank.results):
            entry = rank.results[i]
            score, clip, phase = entry.score, entry.clip, _phase(entry)
        else:
            score, clip, phase = 0.0, -1, -1.0
        messages.append(build_message(rank_address(rank.stream, i, "score"), (score, "f")))
        messages.append(build_message(rank_address(rank.stream, i, "clip"), int_arg(clip)))
        messages.append(build_message(rank_address(rank.stream, i, "phase"), (phase, "f")))
    for i, entry in enumerate(rank.results[:n]):
        messages.append(build_message(ADDR_MATCH, (rank.stream, "s"), (i, "i"), (entry.name, "s"),
                                 (entry.label or "", "s"), (entry.score, "f"), (entry.start_s, "f"),
                                 (entry.end_s, "f")))
    return build_bundle(messages)


def event_message(event: Event) -> bytes:
    """``/mw/event`` (stream s, kind s, event_id i, clip name s, label s or "", score f, t f).

    ``t`` goes as float32, what Max and Unity read: exact to about 1e-7 relative
    (a sender clock near 1.7e9 s keeps only ~2 minutes); use the ZeroMQ event for
    exact times.
    """
    return build_message(ADDR_EVENT, (event.stream, "s"), (event.kind, "s"), int_arg(event.event_id),
                    (event.name, "s"), (event.label or "", "s"), (event.score, "f"), (event.t, "f")).dgram


def _frame_parts(frame: Frame) -> tuple[osc_message.OscMessage, list[osc_message.OscMessage]]:
    if frame.joints is None:
        raise InvalidFrame(f"frame for stream {frame.stream!r} references skeleton {frame.skeleton!r}; "
                           "OSC frames must carry joint names", reason="bad_joints")
    # t as double: a sender clock near 1.7e9 s would keep only ~2 minutes' precision in float32.
    header = build_message(ADDR_FRAME, (frame.stream, "s"), int_arg(frame.seq), (frame.t, "d"),
                      (frame.units, "s"), (frame.up or "", "s"))
    joints = [build_message(ADDR_JOINT, (name, "s"), (float(x), "f"), (float(y), "f"), (float(z), "f"))
              for name, (x, y, z) in zip(frame.joints, frame.positions.tolist())]
    return header, joints


def frame_bundle(frame: Frame) -> bytes:
    """The bundle form of ``frame`` for senders: ``/mw/frame`` then one ``/mw/joint`` per joint.

    The header is (stream s, seq i (h past 2**31), t d, units s, up s or ""), each joint
    (name s, x f, y f, z f). Frames referencing a skeleton raise ``InvalidFrame``.
    """
    header, joints = _frame_parts(frame)
    return build_bundle([header, *joints])


def frame_messages(frame: Frame) -> list[bytes]:
    """The plain form of ``frame``: datagrams ``/mw/frame``, ``/mw/joint`` x n, ``/mw/commit``."""
    header, joints = _frame_parts(frame)
    commit = build_message(ADDR_COMMIT, (frame.stream, "s"))
    return [header.dgram, *(j.dgram for j in joints), commit.dgram]
