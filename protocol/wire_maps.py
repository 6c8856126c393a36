"""Payload bytes -> map -> message: the capped unpacker and one builder per message type.

``wire.decode`` checks what every message shares (parts, size, topic, ``v``, ``type``)
around :func:`unpack_payload`, the one call into msgpack on untrusted bytes, and hands the
map to the builder of its type here, which takes the fields out
(a missing required key is ``bad_schema``), checks what only the map can tell (the
joint count and ``pos`` byte length against ``Limits``, before any array is built) and
constructs the message, whose own checks do the rest. The byte layout is documented in
``wire``; the field rules are in ``fields`` and ``names``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import (
    N_CANONICAL_JOINTS,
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

__all__ = ["POS_DTYPE", "BYTES_PER_JOINT", "BUILDERS", "unpack_payload", "frame_from_map"]

#: ``pos`` on the wire: little-endian float32, rows x, y, z.
POS_DTYPE = np.dtype("<f4")
BYTES_PER_JOINT = 3 * POS_DTYPE.itemsize
# The unpacker's per-container caps are a memory guard, not the rule: they sit a
# factor above the field limits so that a frame a little over max_joints is
# refused as "too_many_joints" by the schema check, which names the problem.
_UNPACK_HEADROOM = 4
_UTF8_MAX_BYTES = 4  # name limits count characters, msgpack counts bytes
_MAX_FRAME_MAP_KEYS = 64  # 9 defined keys, room for future minors' extras


_LAST_OPTIONS: dict[bool, tuple[Limits | None, dict[str, int]]] = {True: (None, {}), False: (None, {})}


@functools.lru_cache(maxsize=16)
def _unpack_options(limits: Limits, frame_channel: bool) -> dict[str, int]:
    if not frame_channel:
        # Results and control: bounded by the message size alone (control replies
        # can list thousands of clips).
        n = limits.max_message_bytes
        return {"max_str_len": n, "max_bin_len": n, "max_array_len": n, "max_map_len": n}
    longest_name = max(limits.max_name_len, limits.max_stream_id_len)
    return {
        "max_str_len": _UTF8_MAX_BYTES * longest_name * _UNPACK_HEADROOM,
        "max_bin_len": BYTES_PER_JOINT * limits.max_joints * _UNPACK_HEADROOM,
        "max_array_len": limits.max_joints * _UNPACK_HEADROOM,
        "max_map_len": _MAX_FRAME_MAP_KEYS,
    }


def unpack_payload(payload: bytes, limits: Limits, frame_channel: bool) -> Any:
    """The msgpack object in ``payload``, under the unpacker caps of ``limits``.

    Frames get tight per-container caps derived from the field limits; results and control
    only the message size. Raises ``LimitExceeded`` (``too_large``: a cap) or ``DecodeError``
    (``not_msgpack``), nothing else.
    """
    # Identity first: hashing the Limits dataclass costs more than unpacking a small frame.
    cached = _LAST_OPTIONS[frame_channel]
    if cached[0] is limits:
        options = cached[1]
    else:
        options = _unpack_options(limits, frame_channel)
        _LAST_OPTIONS[frame_channel] = (limits, options)
    # The one call into msgpack on untrusted bytes. It raises ValueError and its
    # subclasses (ExtraData, FormatError, StackError, UnicodeDecodeError, plain
    # ValueError for truncation, bad map keys, bad timestamps and exceeded caps),
    # and TypeError for unhashable keys; UnpackException covers the rest of its tree.
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=True, **options)
    except ValueError as exc:
        # msgpack states an exceeded cap only in the text: "5 exceeds max_str_len(4)".
        if type(exc) is ValueError and "exceeds max_" in str(exc):
            raise LimitExceeded(f"payload refused by the unpacker caps {options}: {exc}",
                                reason="too_large") from exc
        raise DecodeError(f"payload is not valid msgpack ({type(exc).__name__}: {exc})",
                          reason="not_msgpack") from exc
    except (TypeError, msgpack.UnpackException) as exc:
        raise DecodeError(f"payload is not valid msgpack ({type(exc).__name__}: {exc})",
                          reason="not_msgpack") from exc


def _get(m: dict[str, Any], key: str, owner: str) -> Any:
    try:
        return m[key]
    except KeyError:
        raise DecodeError(f"{owner} message has no {key!r} field (required)", reason="bad_schema") from None


def _frame(m: dict[str, Any], limits: Limits) -> Frame:
    # The order of these checks is SPEC 7.1 step 7: presence, counts and sizes, fields, names.
    stream, seq, t, pos = _get(m, "stream", "frame"), _get(m, "seq", "frame"), _get(m, "t", "frame"), \
        _get(m, "pos", "frame")
    joints, skeleton = m.get("joints"), m.get("skeleton")
    if joints is not None:
        if not isinstance(joints, list):
            raise DecodeError(f"frame 'joints' must be an array of str, got {type(joints).__name__}",
                              reason="bad_schema")
        if len(joints) > limits.max_joints:
            raise LimitExceeded(f"frame for stream {stream!r:.60} names {len(joints)} joints; the limit "
                                f"is max_joints={limits.max_joints}", reason="too_many_joints")
    check_len(skeleton, "skeleton id", limits.max_name_len, "max_name_len")
    positions = _positions(pos, limits, stream)
    frame = Frame(stream=stream, seq=seq, t=t, positions=positions,
                  joints=None if joints is None else tuple(joints), skeleton=skeleton, units=m.get("units", "m"),
                  up=m.get("up"))
    # After construction the names are known to be str; the unpacker caps bound their size.
    if frame.joints is not None and _longest_name(frame.joints) > limits.max_name_len:
        check_len(max(frame.joints, key=len), "joint name", limits.max_name_len, "max_name_len")
    return frame


def frame_from_map(m: Any, topic_stream: str, limits: Limits) -> Frame | None:
    """The frame of the unpacked payload ``m`` of topic ``frame/<topic_stream>``, or None.

    ``wire.decode_frame``'s hot path: for a map whose envelope (``v``, ``type``, stream,
    required keys, ``pos`` as bin, counts and lengths against ``limits``) plainly passes
    every check of the general path, the frame is built as that path builds it, with the
    same arguments, so the message's own checks raise what they would raise there. For
    anything else it returns None and the caller takes the general path, which names the
    problem exactly (nil values, a missing key, a list ``pos``...).
    """
    if type(m) is not dict or m.get("type") != "frame" or m.get("v") != PROTOCOL_VERSION:
        return None
    stream, seq, t, pos = m.get("stream"), m.get("seq"), m.get("t"), m.get("pos")
    if type(stream) is not str or stream != topic_stream or len(stream) > limits.max_stream_id_len \
            or seq is None or t is None or type(pos) is not bytes:
        return None
    n_joints, rest = divmod(len(pos), BYTES_PER_JOINT)
    if rest or not 0 < n_joints <= limits.max_joints:
        return None
    joints, skeleton = m.get("joints"), m.get("skeleton")
    if joints is not None:
        if type(joints) is not list or len(joints) != n_joints or skeleton is not None:
            return None
        names: tuple[Any, ...] | None = tuple(joints)
    elif type(skeleton) is str and len(skeleton) <= limits.max_name_len:
        names = None
    else:
        return None
    units = m.get("units")
    # np.ndarray over the bytes: the read-only view frombuffer + reshape give, in one call.
    frame = Frame.decoded(stream, seq, t, np.ndarray((n_joints, 3), POS_DTYPE, pos), names, skeleton,
                          "m" if units is None else units, m.get("up"))
    if names is not None and _longest_name(frame.joints) > limits.max_name_len:
        check_len(max(names, key=len), "joint name", limits.max_name_len, "max_name_len")
    return frame


# A stream sends the same names with every frame (Frame's own name check is cached the same way).
@functools.lru_cache(maxsize=256)
def _longest_name(joints: tuple[str, ...]) -> int:
    return max(map(len, joints))


def _positions(pos: Any, limits: Limits, stream: Any) -> NDArray[np.floating]:
    """``pos`` as an (n_joints, 3) array; Frame then checks dtype, shape and finiteness."""
    if isinstance(pos, bytes):
        if len(pos) % BYTES_PER_JOINT:
            raise InvalidFrame(f"frame for stream {stream!r:.60}: pos holds {len(pos)} bytes; it must be "
                               f"{BYTES_PER_JOINT} per joint (x, y, z little-endian float32)",
                               reason="bad_shape")
        n_joints = len(pos) // BYTES_PER_JOINT
        if n_joints > limits.max_joints:
            raise LimitExceeded(f"frame for stream {stream!r:.60} carries {n_joints} joints; the limit "
                                f"is max_joints={limits.max_joints}", reason="too_many_joints")
        return np.frombuffer(pos, dtype=POS_DTYPE).reshape(n_joints, 3)
    if isinstance(pos, list):
        # The convenience form for hand-written senders; per-row checks are fine off the hot path.
        if len(pos) > limits.max_joints:
            raise LimitExceeded(f"frame for stream {stream!r:.60} carries {len(pos)} joints; the limit "
                                f"is max_joints={limits.max_joints}", reason="too_many_joints")
        for i, row in enumerate(pos):
            if not isinstance(row, list) or len(row) != 3:
                raise InvalidFrame(f"frame for stream {stream!r:.60}: pos[{i}] must be [x, y, z], got "
                                   f"{row!r:.60}", reason="bad_shape")
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in row):
                raise DecodeError(f"frame for stream {stream!r:.60}: pos[{i}] must hold numbers, got "
                                  f"{row!r:.60}", reason="bad_schema")
        return np.array(pos, dtype=np.float64).reshape(len(pos), 3)
    raise DecodeError(f"frame 'pos' must be bin (float32 LE) or an array of [x, y, z], got "
                      f"{type(pos).__name__}", reason="bad_schema")


def _rank(m: dict[str, Any], limits: Limits) -> Rank:
    results = _get(m, "results", "rank")
    if not isinstance(results, list):
        raise DecodeError(f"rank 'results' must be an array of maps, got {type(results).__name__}",
                          reason="bad_schema")
    entries = []
    for e in results:
        if type(e) is not dict:
            raise DecodeError(f"rank result must be a map, got {type(e).__name__}", reason="bad_schema")
        entries.append(RankEntry(
            clip=_get(e, "clip", "rank result"), name=_get(e, "name", "rank result"), label=e.get("label"),
            score=_get(e, "score", "rank result"), start_s=_get(e, "start_s", "rank result"),
            end_s=_get(e, "end_s", "rank result"), clip_duration_s=e.get("clip_duration_s")))
    return Rank(stream=_get(m, "stream", "rank"), seq=_get(m, "seq", "rank"), t=_get(m, "t", "rank"),
                latency_ms=_get(m, "latency_ms", "rank"), results=tuple(entries),
                window_s=_get(m, "window_s", "rank"))


def _event(m: dict[str, Any], limits: Limits) -> Event:
    return Event(stream=_get(m, "stream", "event"), kind=_get(m, "kind", "event"),
                 event_id=_get(m, "event_id", "event"),
                 clip=_get(m, "clip", "event"), name=_get(m, "name", "event"), label=m.get("label"),
                 score=_get(m, "score", "event"), t=_get(m, "t", "event"), duration_s=m.get("duration_s"))


def _status(m: dict[str, Any], limits: Limits) -> Status:
    return Status(**{name: _get(m, name, "status") for name in Status.__dataclass_fields__})


def _request(m: dict[str, Any], limits: Limits) -> ControlRequest:
    return ControlRequest(cmd=_get(m, "cmd", "request"), args=m.get("args", {}), id=m.get("id"))


def _reply(m: dict[str, Any], limits: Limits) -> ControlReply:
    return ControlReply(ok=_get(m, "ok", "reply"), result=m.get("result"), error=m.get("error"),
                        id=m.get("id"), reason=m.get("reason"))


def _skeleton(m: dict[str, Any], limits: Limits) -> Skeleton:
    pos = _get(m, "pos", "skeleton")
    if not isinstance(pos, bytes):
        raise DecodeError(f"skeleton 'pos' must be bin (float32 LE), got {type(pos).__name__}", reason="bad_schema")
    if len(pos) != N_CANONICAL_JOINTS * BYTES_PER_JOINT:
        raise InvalidFrame(f"skeleton 'pos' holds {len(pos)} bytes; it must be {N_CANONICAL_JOINTS * BYTES_PER_JOINT} "
                           f"({N_CANONICAL_JOINTS} canonical joints x 3 little-endian float32)", reason="bad_shape")
    return Skeleton(stream=_get(m, "stream", "skeleton"), seq=_get(m, "seq", "skeleton"),
                    t=_get(m, "t", "skeleton"), positions=np.frombuffer(pos, dtype=POS_DTYPE).reshape(-1, 3),
                    body_size=m.get("body_size"))


#: ``type`` -> the builder of that message from its payload map (nil values already removed).
BUILDERS: dict[str, Callable[[dict[str, Any], Limits], Message]] = {
    "frame": _frame, "rank": _rank, "event": _event, "status": _status, "skeleton": _skeleton,
    "request": _request, "reply": _reply}
