"""Messages <-> ZeroMQ multipart bytes: ``encode``, ``decode`` and the refusal reasons.

This module owns the byte layout of the ZeroMQ channels (topics and msgpack payload
maps) and the order in which untrusted input is checked; the capped unpacker and the
map -> message builders are in ``wire_maps``, the direct packing of ranks and skeletons (the
same bytes) in ``wire_results``, the message classes and their field rules in ``messages``, the
bounds in ``limits``, OSC in ``osc``. Sockets are not opened here.

Wire format, protocol 1.x, as the ordered list of ZeroMQ frames::

    Frame, Rank, Event, Status, Skeleton (PUB -> SUB; SUB filters on the topic prefix)
    [
      topic,    b"frame/<stream>" | b"rank/<stream>" | b"event/<stream>" | b"status"
                | b"skeleton/<stream>" (1.1)
                (<stream> is the stream id in UTF-8 and equals payload["stream"])
      payload,  msgpack map, below
    ]

    ControlRequest, ControlReply (REQ or DEALER client <-> ROUTER daemon)
    [
      payload,  msgpack map, below (ROUTER identity and the REQ empty delimiter
                frame belong to the socket layer and are not part of the message)
    ]

Every payload is one msgpack map with str keys; ``encode`` writes the keys in the
order below (so its bytes are reproducible), decoders must not rely on the order,
must ignore unknown keys, and treat a key whose value is nil exactly as an absent key::

    frame    v, type="frame", stream, seq, t, joints | skeleton, pos, units, up
             pos = n_joints*3 little-endian float32 as msgpack bin (rows x,y,z),
                   or, accepted on input only, an array of [x, y, z] arrays
    rank     v, type="rank", stream, seq, t, latency_ms, window_s,
             results = array of maps {clip, name, label, score, start_s, end_s,
                                      clip_duration_s}
    event    v, type="event", stream, kind, event_id, clip, name, label, score, t,
             duration_s
    status   v, type="status", uptime_s, n_streams, frames_in, frames_out, drops,
             index_version, index_path, n_clips
    skeleton v, type="skeleton", stream, seq, t, pos, body_size     (1.1)
             pos = 15*3 little-endian float32 as msgpack bin (canonical joints)
    request  v, type="request", cmd, args, id
    reply    v, type="reply", ok, result, error, id, reason           (reason: 1.1)

``v`` is :data:`~motionwords.protocol.messages.PROTOCOL_VERSION`; another major
is refused (``UnsupportedVersion``), any minor accepted. Field types and units are
documented on the dataclasses and in ``SPEC.md``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import msgpack

from motionwords.protocol.errors import DecodeError, LimitExceeded, UnsupportedVersion
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import (
    PROTOCOL_VERSION,
    ControlReply,
    ControlRequest,
    Event,
    Frame,
    Message,
    Rank,
    RankEntry,
    Skeleton,
    Status,
)
from motionwords.protocol.names import check_len
from motionwords.protocol.wire_maps import BUILDERS, POS_DTYPE, frame_from_map, unpack_payload
from motionwords.protocol.wire_results import rank_payload, skeleton_payload

__all__ = [
    "FRAME_TOPIC_PREFIX",
    "RANK_TOPIC_PREFIX",
    "EVENT_TOPIC_PREFIX",
    "STATUS_TOPIC",
    "SKELETON_TOPIC_PREFIX",
    "REASONS",
    "topic_of",
    "to_map",
    "to_json",
    "encode",
    "decode",
    "decode_frame",
    "decode_control",
]

FRAME_TOPIC_PREFIX = b"frame/"
RANK_TOPIC_PREFIX = b"rank/"
EVENT_TOPIC_PREFIX = b"event/"
STATUS_TOPIC = b"status"
#: Protocol 1.1: a stream's canonical pose at the analysis rate (``Skeleton``).
SKELETON_TOPIC_PREFIX = b"skeleton/"
_FRAME_PREFIX_LEN = len(FRAME_TOPIC_PREFIX)

#: Every ``reason`` ``decode`` can put on a ProtocolError, roughly in the order checks run.
#: The daemon can create its drop counters from this (plus ``osc.REASONS``).
REASONS = (
    "bad_parts",        # DecodeError: not 1 (control) or 2 (topic + payload) parts
    "too_large",        # LimitExceeded: > max_message_bytes, or a container over the unpacker caps
    "bad_topic",        # DecodeError: unknown topic, or topic disagrees with type/stream
    "not_msgpack",      # DecodeError: truncated, trailing bytes, bad UTF-8, non-str map key...
    "bad_schema",       # DecodeError: not a map, missing field, field of the wrong type
    "bad_version",      # DecodeError (malformed v) or UnsupportedVersion (other major)
    "unknown_type",     # DecodeError: type is not one this major defines
    "wrong_message_type",  # DecodeError: a known type on the wrong topic or socket (a frame without topic...)
    "bad_value",        # DecodeError: right type, out of range (seq < 0, score > 1, units)
    "too_long",         # LimitExceeded: stream id or name over its length limit
    "too_many_joints",  # LimitExceeded: n_joints > max_joints
    "bad_shape",        # InvalidFrame: pos length != 3 * n_joints, ragged rows, no joints
    "non_finite",       # InvalidFrame: NaN or inf in pos
    "bad_joints",       # InvalidFrame: duplicate/empty names, or not exactly one of joints/skeleton
)

_MAJOR = int(PROTOCOL_VERSION.split(".")[0])
_VERSION_RE = re.compile(r"(0|[1-9][0-9]{0,5})\.(0|[1-9][0-9]{0,5})", re.ASCII)
_TOPIC_KINDS = ((FRAME_TOPIC_PREFIX, "frame"), (RANK_TOPIC_PREFIX, "rank"), (EVENT_TOPIC_PREFIX, "event"),
                (SKELETON_TOPIC_PREFIX, "skeleton"))
_CHANNEL_OF_TYPE = {
    "frame": "frame",
    "rank": "rank",
    "event": "event",
    "status": "status",
    "skeleton": "skeleton",
    "request": "control",
    "reply": "control",
}


def topic_of(msg: Message) -> bytes | None:
    """The ZeroMQ topic of ``msg``, or ``None`` for control messages (no topic frame)."""
    if isinstance(msg, Frame):
        return FRAME_TOPIC_PREFIX + msg.stream.encode("utf-8")
    if isinstance(msg, Rank):
        return RANK_TOPIC_PREFIX + msg.stream.encode("utf-8")
    if isinstance(msg, Event):
        return EVENT_TOPIC_PREFIX + msg.stream.encode("utf-8")
    if isinstance(msg, Status):
        return STATUS_TOPIC
    if isinstance(msg, Skeleton):
        return SKELETON_TOPIC_PREFIX + msg.stream.encode("utf-8")
    if isinstance(msg, (ControlRequest, ControlReply)):
        return None
    raise TypeError(f"topic_of() takes a motionwords message, got {type(msg).__name__}")


def _entry_map(e: RankEntry) -> dict[str, Any]:
    return {"clip": e.clip, "name": e.name, "label": e.label, "score": e.score,
            "start_s": e.start_s, "end_s": e.end_s, "clip_duration_s": e.clip_duration_s}


def to_map(msg: Message) -> dict[str, Any]:
    """The payload map of ``msg``, keys in wire order, ``pos`` as little-endian float32 bytes.

    Raises
    ------
    TypeError
        If ``msg`` is not a motionwords message.
    """
    head: dict[str, Any] = {"v": PROTOCOL_VERSION}
    if isinstance(msg, Frame):
        head.update(type="frame", stream=msg.stream, seq=msg.seq, t=msg.t)
        if msg.joints is not None:
            head["joints"] = list(msg.joints)
        else:
            head["skeleton"] = msg.skeleton
        head.update(pos=msg.positions.astype(POS_DTYPE, copy=False).tobytes(),
                    units=msg.units, up=msg.up)
    elif isinstance(msg, Rank):
        head.update(type="rank", stream=msg.stream, seq=msg.seq, t=msg.t, latency_ms=msg.latency_ms,
                    window_s=msg.window_s, results=[_entry_map(e) for e in msg.results])
    elif isinstance(msg, Event):
        head.update(type="event", stream=msg.stream, kind=msg.kind, event_id=msg.event_id, clip=msg.clip,
                    name=msg.name, label=msg.label, score=msg.score, t=msg.t, duration_s=msg.duration_s)
    elif isinstance(msg, Status):
        head.update(type="status", uptime_s=msg.uptime_s, n_streams=msg.n_streams, frames_in=msg.frames_in,
                    frames_out=msg.frames_out, drops=dict(msg.drops), index_version=msg.index_version,
                    index_path=msg.index_path, n_clips=msg.n_clips)
    elif isinstance(msg, Skeleton):
        head.update(type="skeleton", stream=msg.stream, seq=msg.seq, t=msg.t,
                    pos=msg.positions.astype(POS_DTYPE, copy=False).tobytes(), body_size=msg.body_size)
    elif isinstance(msg, ControlRequest):
        head.update(type="request", cmd=msg.cmd, args=msg.args, id=msg.id)
    elif isinstance(msg, ControlReply):
        head.update(type="reply", ok=msg.ok, result=msg.result, error=msg.error, id=msg.id, reason=msg.reason)
    else:
        raise TypeError(f"to_map() takes a motionwords message, got {type(msg).__name__}")
    return head


def to_json(msg: Message) -> dict[str, Any]:
    """``to_map(msg)`` without ``"v"`` and with ``pos`` as nested lists: JSON-ready.

    This is the ``"decoded"`` form of ``tests/vectors/wire_vectors.json``.
    """
    out = to_map(msg)
    del out["v"]
    if isinstance(msg, (Frame, Skeleton)):
        out["pos"] = msg.positions.tolist()
    return out


def encode(msg: Message) -> list[bytes]:
    """Serialise ``msg`` into the ZeroMQ frames to send with ``send_multipart``.

    Returns
    -------
    list of bytes
        ``[topic, payload]`` for Frame, Rank, Event and Status; ``[payload]`` for
        ControlRequest and ControlReply. Deterministic: same message, same bytes.

    Raises
    ------
    TypeError
        If ``msg`` is not a motionwords message.

    Examples
    --------
    >>> import numpy as np
    >>> parts = encode(Frame("s1", 0, 0.0, np.zeros((1, 3)), joints=("hips",)))
    >>> parts[0]
    b'frame/s1'
    >>> decode(parts).joints
    ('hips',)
    """
    if type(msg) is Rank and (payload := rank_payload(msg)) is not None:  # the same bytes (wire_results)
        return [RANK_TOPIC_PREFIX + msg.stream.encode("utf-8"), payload]
    if type(msg) is Skeleton:
        return [SKELETON_TOPIC_PREFIX + msg.stream.encode("utf-8"), skeleton_payload(msg)]
    payload = msgpack.packb(to_map(msg), use_bin_type=True)
    topic = topic_of(msg)
    return [payload] if topic is None else [topic, payload]


def decode(frames: Sequence[bytes], limits: Limits = DEFAULT_LIMITS) -> Message:
    """Parse and validate the ZeroMQ frames of one message, cheapest checks first.

    Checks run in the order of :data:`REASONS` (SPEC section 6 states it exactly):
    number of parts, total bytes (before anything is parsed), topic, msgpack with
    per-container caps derived from ``limits``, then the map (v, type, type against
    topic, topic stream against payload), the fields, and last the arrays (joint
    count, shape, finiteness). Unknown keys are ignored; a nil value is an absent key.

    Parameters
    ----------
    frames : sequence of bytes-like
        As returned by ``recv_multipart``: ``[topic, payload]`` or ``[payload]``.
    limits : Limits

    Returns
    -------
    Frame, Rank, Event, Status, Skeleton, ControlRequest or ControlReply

    Raises
    ------
    DecodeError, UnsupportedVersion, LimitExceeded, InvalidFrame
        All ProtocolError, with ``reason`` one of :data:`REASONS`. Nothing else is
        raised for any bytes.
    """
    return _decode(frames, limits, expect=None)


def decode_frame(frames: Sequence[bytes], limits: Limits = DEFAULT_LIMITS) -> Frame:
    """:func:`decode` for the daemon's frames socket: only ``[b"frame/<stream>", payload]``.

    Another part count is ``bad_parts``; a message of another type (by its topic, or by
    its payload's ``type``) is ``wrong_message_type``.
    """
    if len(frames) == 2:
        # The hot path, straight: the checks of _decode in the same order, for the common shape
        # (bytes parts, a frame topic). A message it cannot vouch for continues down the
        # general path from the same point, so refusals (reason and text) are the same.
        topic, payload = frames
        if (type(topic) is bytes and type(payload) is bytes and topic.startswith(FRAME_TOPIC_PREFIX)
                and len(topic) + len(payload) <= limits.max_message_bytes):
            try:
                topic_stream = topic[_FRAME_PREFIX_LEN:].decode("utf-8")
            except UnicodeDecodeError:
                return _decode(frames, limits, expect="frame")  # type: ignore[return-value]
            obj = unpack_payload(payload, limits, True)
            frame = frame_from_map(obj, topic_stream, limits)
            if frame is not None:
                return frame
            return _decode_map(obj, frames, "frame", topic_stream, limits, "frame")  # type: ignore[return-value]
    return _decode(frames, limits, expect="frame")  # type: ignore[return-value]


def decode_control(frames: Sequence[bytes], limits: Limits = DEFAULT_LIMITS) -> ControlRequest:
    """:func:`decode` for the daemon's control socket: only ``[payload]`` with a request.

    ``frames`` is the message without the socket's envelope (ROUTER identity, REQ empty
    delimiter). Two parts that start with a known topic are ``wrong_message_type`` (a
    frame or result sent to the control socket); any other count of parts is
    ``bad_parts``; a valid message of another type (reply, a frame without its topic...)
    is ``wrong_message_type``.
    """
    return _decode(frames, limits, expect="control")  # type: ignore[return-value]


def _decode(frames: Sequence[bytes], limits: Limits, expect: str | None) -> Message:
    n_parts = len(frames)
    if n_parts not in (1, 2) or (expect == "frame" and n_parts != 2):
        raise DecodeError(f"message has {n_parts} ZeroMQ parts; must be "
                          + ("[topic, payload]" if expect == "frame" else "[topic, payload] or [payload]"),
                          reason="bad_parts")
    n_bytes = 0
    for part in frames:  # bytes is recv_multipart's usual answer; zmq.Frame and the like too
        n_bytes += len(part) if type(part) is bytes else memoryview(part).nbytes
    if n_bytes > limits.max_message_bytes:
        raise LimitExceeded(f"message is {n_bytes} bytes; the limit is max_message_bytes="
                            f"{limits.max_message_bytes}", reason="too_large")
    if expect == "control" and n_parts == 2:
        channel = _known_channel(bytes(frames[0]))
        if channel is None:
            raise DecodeError("control message has 2 ZeroMQ parts; it must be [payload] (one part, after "
                              f"the socket's envelope); the first part is {_show(bytes(frames[0]))}",
                              reason="bad_parts")
        raise DecodeError(f"the control socket takes requests; got a message on the {channel} topic "
                          f"{_show(bytes(frames[0]))}", reason="wrong_message_type")
    channel, topic_stream = ("control", None) if n_parts == 1 else _parse_topic(bytes(frames[0]))
    if expect == "frame" and channel != "frame":
        raise DecodeError(f"the frames socket takes frame messages; got the {channel} topic "
                          f"{_show(bytes(frames[0]))}", reason="wrong_message_type")
    obj = unpack_payload(frames[-1], limits, channel == "frame")
    return _decode_map(obj, frames, channel, topic_stream, limits, expect)


def _decode_map(obj: Any, frames: Sequence[bytes], channel: str, topic_stream: str | None, limits: Limits,
                expect: str | None) -> Message:
    """:func:`_decode` from the unpacked payload on: the map, its type against the channel, the fields."""
    if type(obj) is not dict:
        raise DecodeError(f"payload must be a msgpack map, got {type(obj).__name__}", reason="bad_schema")
    if None in obj.values():
        # One rule for nil: a key whose value is nil is an absent key.
        obj = {key: value for key, value in obj.items() if value is not None}
    _check_version(obj.get("v"))
    mtype = obj.get("type")
    if not isinstance(mtype, str) or mtype not in _CHANNEL_OF_TYPE:  # str first: a list is unhashable
        raise DecodeError(f"unknown message type {mtype!r:.40}; protocol {PROTOCOL_VERSION} defines "
                          f"{sorted(_CHANNEL_OF_TYPE)}", reason="unknown_type")
    if _CHANNEL_OF_TYPE[mtype] != channel or (expect == "control" and mtype != "request"):
        where = "no topic (the control channel)" if channel == "control" else f"topic {_show(bytes(frames[0]))}"
        raise DecodeError(f"a {mtype!r} message cannot arrive with {where}"
                          + ("; the control socket takes requests" if expect == "control" else ""),
                          reason="wrong_message_type")
    if topic_stream is not None:
        stream = obj.get("stream")
        if isinstance(stream, str) and stream != topic_stream:
            raise DecodeError(f"topic names stream {topic_stream!r:.60} but the payload says {stream!r:.60}",
                              reason="bad_topic")
        check_len(stream, "stream id", limits.max_stream_id_len, "max_stream_id_len")
    return BUILDERS[mtype](obj, limits)


def _show(data: bytes) -> str:
    """A short, safe picture of untrusted bytes for an error text: never a raw dump."""
    head = data[:40]
    if head.isascii() and all(32 <= c < 127 for c in head):
        return repr(head) + ("..." if len(data) > 40 else "")
    return f"<{len(data)} bytes, starting {data[:8].hex()}>"


def _known_channel(topic: bytes) -> str | None:
    if topic == STATUS_TOPIC:
        return "status"
    for prefix, channel in _TOPIC_KINDS:
        if topic.startswith(prefix):
            return channel
    return None


def _parse_topic(topic: bytes) -> tuple[str, str | None]:
    if topic == STATUS_TOPIC:
        return "status", None
    for prefix, channel in _TOPIC_KINDS:
        if topic.startswith(prefix):
            try:
                stream = topic[len(prefix):].decode("utf-8")
            except UnicodeDecodeError as exc:
                raise DecodeError(f"topic {_show(topic)}: stream id is not UTF-8", reason="bad_topic") from exc
            # An empty stream id is not the topic's fault: the payload's stream must match
            # it, and the stream rule (non-empty) refuses it as bad_value, as on OSC.
            return channel, stream
    raise DecodeError(f"unknown topic {_show(topic)}; expected frame/<stream>, rank/<stream>, "
                      "event/<stream>, skeleton/<stream> or status", reason="bad_topic")


def _check_version(v: Any) -> None:
    if type(v) is str and v == PROTOCOL_VERSION:  # nearly every message: skip the regex
        return
    match = _VERSION_RE.fullmatch(v) if isinstance(v, str) else None
    if match is None:
        raise DecodeError(f"message field 'v' must be a 'major.minor' str such as {PROTOCOL_VERSION!r}, "
                          f"got {v!r:.40}", reason="bad_version")
    if int(match[1]) != _MAJOR:
        raise UnsupportedVersion(f"message is protocol {v}; this build speaks {_MAJOR}.x "
                                 f"({PROTOCOL_VERSION})", reason="bad_version")
