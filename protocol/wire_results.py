"""The payload bytes of the daemon's two most frequent results, ``rank`` and ``skeleton``, packed directly.

``wire.encode`` sends a :class:`Rank` or a :class:`Skeleton` here. The bytes are the very
bytes of ``msgpack.packb(wire.to_map(msg), use_bin_type=True)``: a msgpack map is its
header followed by each key and value packed in turn, so the payload is put together from
``msgpack.packb`` of each key and value, the constant keys packed once at import, and each
float as msgpack packs a Python float (``0xcb`` and the IEEE double, big-endian). What
changes per message is packed per message; what a clip's entries share (its id, name,
label and duration) is packed once per clip and kept in a small cache. A message this
does not cover (more than 15 entries) returns None, and ``wire`` packs its map as usual.
``tests/unit/test_protocol_wire_results.py`` compares the two byte for byte.
"""

from __future__ import annotations

import struct

import msgpack

from motionwords.protocol.messages import PROTOCOL_VERSION, Rank, RankEntry, Skeleton
from motionwords.protocol.wire_maps import POS_DTYPE

__all__ = ["rank_payload", "skeleton_payload", "n_cached_clips", "MAX_CACHED_CLIPS"]

#: Packed clip heads kept (clip, name, label, duration -> bytes); the cache is emptied when full.
MAX_CACHED_CLIPS = 16_384


def _packed(*items: object) -> bytes:
    return b"".join(msgpack.packb(item, use_bin_type=True) for item in items)


_NIL = msgpack.packb(None)
# Rank: 8 keys in wire order (v, type, stream, seq, t, latency_ms, window_s, results).
_RANK_HEAD = b"\x88" + _packed("v", PROTOCOL_VERSION, "type", "rank", "stream")
_SEQ = _packed("seq")
# t, latency_ms and window_s: each key, then the float marker and its 8 bytes.
_RANK_KEYS = tuple(_packed(k) + b"\xcb" for k in ("t", "latency_ms", "window_s"))
_RANK_FLOATS = struct.Struct(">" + "".join(f"{len(key)}sd" for key in _RANK_KEYS))
_RESULTS = _packed("results")
# An entry: 7 keys (clip, name, label, score, start_s, end_s, clip_duration_s).
_START, _END = _packed("start_s") + b"\xcb", _packed("end_s") + b"\xcb"
_ENTRY_FLOATS = struct.Struct(f">d{len(_START)}sd{len(_END)}sd")
# Skeleton: 7 keys (v, type, stream, seq, t, pos, body_size).
_SKELETON_HEAD = b"\x87" + _packed("v", PROTOCOL_VERSION, "type", "skeleton", "stream")
_SKELETON_T = _packed("t") + b"\xcb"
_POS, _BODY_SIZE = _packed("pos"), _packed("body_size")
_DOUBLE = struct.Struct(">d")

_clip_heads: dict[tuple, tuple[bytes, bytes]] = {}


def _clip_pieces(entry: RankEntry) -> tuple[bytes, bytes]:
    """An entry's bytes before its score (up to the float marker) and after its end_s."""
    key = (entry.clip, entry.name, entry.label, entry.clip_duration_s)
    pieces = _clip_heads.get(key)
    if pieces is None:
        if len(_clip_heads) >= MAX_CACHED_CLIPS:
            _clip_heads.clear()
        pieces = _clip_heads[key] = (
            b"\x87" + _packed("clip", entry.clip, "name", entry.name, "label", entry.label, "score") + b"\xcb",
            _packed("clip_duration_s", entry.clip_duration_s))
    return pieces


def n_cached_clips() -> int:
    """Clip heads in the cache now (at most MAX_CACHED_CLIPS)."""
    return len(_clip_heads)


def rank_payload(rank: Rank) -> bytes | None:
    """``msgpack.packb(wire.to_map(rank), use_bin_type=True)``, or None for more than 15 entries."""
    results = rank.results
    if len(results) > 15:
        return None
    parts = [_RANK_HEAD, msgpack.packb(rank.stream), _SEQ, msgpack.packb(rank.seq),
             _RANK_FLOATS.pack(_RANK_KEYS[0], rank.t, _RANK_KEYS[1], rank.latency_ms, _RANK_KEYS[2], rank.window_s),
             _RESULTS, bytes((0x90 | len(results),))]
    for entry in results:
        head, tail = _clip_pieces(entry)
        parts += (head, _ENTRY_FLOATS.pack(entry.score, _START, entry.start_s, _END, entry.end_s), tail)
    return b"".join(parts)


def skeleton_payload(skeleton: Skeleton) -> bytes:
    """``msgpack.packb(wire.to_map(skeleton), use_bin_type=True)``."""
    size, pos = skeleton.body_size, skeleton.positions.astype(POS_DTYPE, copy=False).tobytes()
    return b"".join((_SKELETON_HEAD, msgpack.packb(skeleton.stream), _SEQ, msgpack.packb(skeleton.seq),
                     _SKELETON_T, _DOUBLE.pack(skeleton.t), _POS, msgpack.packb(pos, use_bin_type=True),
                     _BODY_SIZE, _NIL if size is None else b"\xcb" + _DOUBLE.pack(size)))
