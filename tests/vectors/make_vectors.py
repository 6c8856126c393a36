"""Write wire_vectors.json and osc_vectors.json, the shared protocol test vectors.

Run from the project root: ``.venv/bin/python tests/vectors/make_vectors.py``. The
tests never run this script; they read the JSON, which is the contract for clients
in any language. Valid cases come from ``encode``; refused cases are hand-built
bytes, each breaking one rule, so that every refusal ``reason`` appears at least once.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import msgpack
import numpy as np

from motionwords.protocol import osc, wire
from motionwords.protocol.limits import DEFAULT_LIMITS
from motionwords.protocol.messages import (
    PROTOCOL_VERSION,
    ControlReply,
    ControlRequest,
    Event,
    Frame,
    Rank,
    RankEntry,
    Skeleton,
    Status,
)

HERE = Path(__file__).resolve().parent
LE_F32 = "<f4"


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def pos_bytes(rows) -> bytes:
    return np.asarray(rows, dtype=LE_F32).tobytes()


def frame_map(**changes):
    """A valid 2-joint frame payload map (key order as encode writes it), with changes."""
    m = {"v": PROTOCOL_VERSION, "type": "frame", "stream": "stage-1", "seq": 41, "t": 12.5,
         "joints": ["hips", "head"], "pos": pos_bytes([[0.0, 1.0, 0.0], [0.0, 1.75, 0.25]]),
         "units": "m", "up": "y"}
    for key, value in changes.items():
        if value is DROP:
            del m[key]
        else:
            m[key] = value
    return m


DROP = object()
FRAME = Frame("stage-1", 41, 12.5, [[0.0, 1.0, 0.0], [0.0, 1.75, 0.25]], joints=("hips", "head"), up="y")
RANK = Rank("stage-1", 41, 12.5, 3.25, (
    RankEntry(7, "walk_normal_001", "walk", 0.75, 0.5, 2.0, 4.0),
    RankEntry(2, "run_sad_001", None, 0.5, 0.0, 1.5),
), 2.0)
EVENT_START = Event("stage-1", "start", 3, 7, "walk_normal_001", "walk", 0.75, 12.5)
EVENT_END = Event("stage-1", "end", 3, 7, "walk_normal_001", "walk", 0.5, 14.0, duration_s=1.5)
# A standing pose in body units (the humerus is 1): canonical joints in rigs.CANONICAL_JOINTS order.
POSE = np.array([
    [0.0, 3.0, 0.0], [0.0, 5.0, 0.0], [0.0, 5.75, 0.0],                      # root, neck, head
    [0.5, 3.0, 0.0], [0.5, 1.5, 0.0], [0.5, 0.25, 0.0],                      # l_hip, l_knee, l_ankle
    [-0.5, 3.0, 0.0], [-0.5, 1.5, 0.0], [-0.5, 0.25, 0.0],                   # r_hip, r_knee, r_ankle
    [0.75, 4.75, 0.0], [0.75, 3.75, 0.0], [0.75, 2.75, 0.0],                 # l_shoulder, l_elbow, l_wrist
    [-0.75, 4.75, 0.0], [-0.75, 3.75, 0.0], [-0.75, 2.75, 0.0],              # r_shoulder, r_elbow, r_wrist
], dtype=np.float32)
SKELETON = Skeleton("stage-1", 41, 12.5, POSE, body_size=0.25)


def hexes(parts) -> list[str]:
    return [bytes(p).hex() for p in parts]


def ok(name, parts, message, comment, canonical, limits=None):
    case = {"name": name, "hex": hexes(parts), "decoded": wire.to_json(message), "canonical": canonical,
            "comment": comment}
    if limits:
        case["limits"] = limits
    return case


def bad(name, parts, error, reason, comment, limits=None, decoder=None):
    case = {"name": name, "hex": hexes(parts), "error": error, "reason": reason, "comment": comment}
    if limits:
        case["limits"] = limits
    if decoder:
        case["decoder"] = decoder  # "frame": wire.decode_frame, "control": wire.decode_control
    return case


def wire_cases() -> list[dict]:
    topic = b"frame/stage-1"
    cases = []
    for name, msg, comment in [
        ("frame_joints", FRAME, "2 joints named inline; pos = 6 little-endian float32 (24-byte bin)"),
        ("frame_skeleton", Frame("cam-2", 0, 0.0, np.arange(9, dtype=np.float32).reshape(3, 3) * 10,
                                 skeleton="rig-a", units="cm"),
         "joints by reference to a skeleton declared with declare_skeleton; up nil = detect"),
        ("rank", RANK, "two entries, best first; the second has label nil and clip_duration_s nil (written "
                       "as nil, since encode writes every key)"),
        ("rank_empty", Rank("stage-1", 42, 12.5, 0.5, (), 2.0), "a ranking may be empty"),
        ("event_start", EVENT_START, "duration_s is nil on start"),
        ("event_end", EVENT_END, "duration_s in seconds on end; same event_id as its start"),
        ("status", Status(12.5, 1, 300, 290, {"bad_shape": 2, "too_large": 1}, "mw-index 1.0 / 0.1.0",
                          "/srv/index", 96), "topic is exactly b'status'"),
        ("request_ping", ControlRequest("ping", {}, 1), "control messages are one frame, no topic"),
        ("request_set_params", ControlRequest("set_params", {"enter": 0.5, "top_k": 5}, 2),
         "args is a map of get_params keys (1.1 erratum: 1.0 showed 'threshold', not a parameter); id is "
         "echoed in the reply"),
        ("request_declare_skeleton", ControlRequest("declare_skeleton", {"skeleton": "rig-a",
                                                    "joints": ["hips", "spine", "head"]}, None),
         "id may be nil (REQ clients need no matching)"),
        ("reply_ok", ControlReply(True, [{"stream": "stage-1", "frames": 300, "joints": 15, "rig": "mixamo",
                                          "up": "y", "last_seq": 299, "last_t": 9.966}], None, 1),
         "a list_streams result: an array of maps (1.1 erratum: 1.0 showed a map); error and reason nil when ok"),
        ("reply_error", ControlReply(False, None, "There is no command 'fly'; the commands are ping, status, "
                                     "list_streams, list_clips, get_params, set_params, reset_stream, reload, "
                                     "declare_skeleton.", 9, "unknown_command"),
         "result nil; error is a sentence for people, reason (1.1) a code for programs"),
        ("skeleton", SKELETON, "1.1: topic skeleton/<stream>; pos = 15 canonical joints x 3 little-endian float32 "
                               "(180-byte bin), Y-up, body units; body_size in the sender's units"),
        ("skeleton_no_body_size", Skeleton("cam-2", 0, 0.0, POSE), "body_size nil: not given"),
    ]:
        cases.append(ok(name, wire.encode(msg), msg, comment, canonical=True))

    nested = frame_map(pos=[[0.0, 1.0, 0.0], [0, 1.75, 0.25]])
    cases += extra_valid_cases(topic)
    cases.append(ok("frame_pos_nested_lists", [topic, pack(nested)], FRAME,
                    "pos as an array of [x, y, z] (ints allowed) is accepted; encode writes bin", False))
    cases.append(ok("future_minor_accepted", [topic, pack(frame_map(v="1.7"))], FRAME,
                    "same major, newer minor: accepted", False))
    cases.append(ok("unknown_key_ignored", [topic, pack(frame_map(extra={"future": [1, 2, 3]}))], FRAME,
                    "keys this version does not define are ignored", False))
    minimal = frame_map(units=DROP, up=DROP)
    cases.append(ok("frame_defaults", [topic, pack(minimal)],
                    Frame("stage-1", 41, 12.5, FRAME.positions, joints=("hips", "head")),
                    "units and up may be omitted: units 'm', up nil (detect)", False))
    reordered = dict(reversed(list(frame_map().items())))
    cases.append(ok("keys_any_order", [topic, pack(reordered)], FRAME, "map order carries no meaning", False))

    good = pack(frame_map())
    cases += [
        bad("three_parts", [topic, good, b""], "DecodeError", "bad_parts", "only [topic, payload] or [payload]"),
        bad("oversize", [topic, good], "LimitExceeded", "too_large",
            "total bytes (topic + payload) > max_message_bytes, refused before unpacking",
            limits={"max_message_bytes": 64}),
        bad("unpacker_cap", [topic, pack(frame_map(joints=[f"j{i}" for i in range(9)]))], "LimitExceeded",
            "too_large", "an array longer than 4 * max_joints is refused inside the unpacker",
            limits={"max_joints": 2}),
        bad("unknown_topic", [b"frames/stage-1", good], "DecodeError", "bad_topic", "topic must be "
            "frame/<s>, rank/<s>, event/<s> or status"),
        bad("topic_stream_mismatch", [b"frame/stage-2", good], "DecodeError", "bad_topic",
            "the topic's stream id must equal payload stream"),
        bad("frame_without_topic", [good], "DecodeError", "wrong_message_type",
            "frames travel with a topic; a one-part message is the control channel (1.1 erratum: 1.0 said bad_topic)"),
        bad("request_with_topic", [b"rank/stage-1", wire.encode(ControlRequest("ping"))[0]], "DecodeError",
            "wrong_message_type", "control messages have no topic; a known type under another kind's topic "
            "(1.1 erratum: 1.0 said bad_topic)"),
        bad("not_msgpack", [topic, b"\xc1"], "DecodeError", "not_msgpack", "0xc1 is never used by msgpack"),
        bad("truncated", [topic, good[:-5]], "DecodeError", "not_msgpack", "payload cut short"),
        bad("trailing_bytes", [topic, good + b"\x00"], "DecodeError", "not_msgpack",
            "one msgpack object per payload"),
        bad("invalid_utf8", [topic, good.replace(b"\xa4hips", b"\xa4hi\xffs")], "DecodeError",
            "not_msgpack", "msgpack str must be UTF-8"),
        bad("int_map_key", [topic, pack({1: "x"})], "DecodeError", "not_msgpack", "map keys must be str"),
        bad("not_a_map", [topic, pack(["frame", 41])], "DecodeError", "bad_schema", "payload must be a map"),
        bad("missing_field", [topic, pack(frame_map(seq=DROP))], "DecodeError", "bad_schema",
            "seq is required"),
        bad("seq_wrong_type", [topic, pack(frame_map(seq="41"))], "DecodeError", "bad_schema",
            "seq must be an int"),
        bad("t_wrong_type", [topic, pack(frame_map(t=None))], "DecodeError", "bad_schema",
            "t must be a number"),
        bad("pos_wrong_type", [topic, pack(frame_map(pos="0,1,0"))], "DecodeError", "bad_schema",
            "pos must be bin or an array of [x, y, z]"),
        bad("missing_version", [topic, pack(frame_map(v=DROP))], "DecodeError", "bad_version",
            "v is required"),
        bad("malformed_version", [topic, pack(frame_map(v="1"))], "DecodeError", "bad_version",
            "v is 'major.minor'"),
        bad("unknown_major", [topic, pack(frame_map(v="2.0"))], "UnsupportedVersion", "bad_version",
            "another major is refused"),
        bad("unknown_type", [topic, pack(frame_map(type="pose"))], "DecodeError", "unknown_type",
            "type must be one this major defines"),
        bad("seq_negative", [topic, pack(frame_map(seq=-1))], "DecodeError", "bad_value", "seq >= 0"),
        bad("t_nan", [topic, pack(frame_map(t=math.nan))], "DecodeError", "bad_value", "t must be finite"),
        bad("unknown_units", [topic, pack(frame_map(units="furlong"))], "DecodeError", "bad_value",
            "units: m, cm, mm, in or unknown"),
        bad("score_above_one", [b"rank/stage-1", pack({**wire.to_map(RANK), "results": [
            {**wire.to_map(RANK)["results"][0], "score": 1.5}]})], "DecodeError", "bad_value",
            "scores are in [0, 1]"),
        bad("results_unsorted", [b"rank/stage-1", pack({**wire.to_map(RANK), "results":
            wire.to_map(RANK)["results"][::-1]})], "DecodeError", "bad_value", "results are best first"),
        bad("stream_id_too_long", [b"frame/stage-1", good], "LimitExceeded", "too_long",
            "stream id longer than max_stream_id_len characters", limits={"max_stream_id_len": 4}),
        bad("too_many_joints", [topic, pack(frame_map(joints=["a", "b", "c"], pos=pos_bytes(np.zeros((3, 3)))))],
            "LimitExceeded", "too_many_joints", "3 joints, max_joints = 2", limits={"max_joints": 2}),
        bad("too_many_joints_skeleton", [topic, pack(frame_map(joints=DROP, skeleton="rig-a",
                                                               pos=pos_bytes(np.zeros((3, 3)))))],
            "LimitExceeded", "too_many_joints", "36-byte pos = 3 joints, max_joints = 2",
            limits={"max_joints": 2}),
        bad("pos_length_mismatch", [topic, pack(frame_map(pos=pos_bytes(np.zeros((3, 3)))))], "InvalidFrame",
            "bad_shape", "2 joints named, 3 positions sent"),
        bad("pos_not_whole_joints", [topic, pack(frame_map(pos=b"\x00" * 20))], "InvalidFrame", "bad_shape",
            "pos must be 12 bytes per joint"),
        bad("pos_ragged_rows", [topic, pack(frame_map(pos=[[0, 1, 0], [0, 1]]))], "InvalidFrame", "bad_shape",
            "every row is [x, y, z]"),
        bad("nan_position", [topic, pack(frame_map(pos=pos_bytes([[0.0, 1.0, 0.0], [math.nan, 1.75, 0.25]])))],
            "InvalidFrame", "non_finite", "NaN in pos"),
        bad("duplicate_joint", [topic, pack(frame_map(joints=["hips", "hips"]))], "InvalidFrame", "bad_joints",
            "joint names are unique"),
        bad("joints_and_skeleton", [topic, pack(frame_map(skeleton="rig-a"))], "InvalidFrame", "bad_joints",
            "exactly one of joints and skeleton"),
    ]
    cases += extra_bad_cases(topic)
    return cases


def extra_valid_cases(topic: bytes) -> list[dict]:
    """Protocol 1.1 additions: compatibility, ints for floats, nil, printable and code points."""
    pose = FRAME.positions
    cases = [
        ok("protocol_1_0_accepted", [topic, pack(frame_map(v="1.0"))], FRAME,
           "the bytes a 1.0 sender writes: same major, accepted", False),
        ok("frame_ints_for_floats", [topic, pack(frame_map(t=12, pos=[[0, 1, 0], [0, 1.75, 0.25]]))],
           Frame("stage-1", 41, 12.0, pose, joints=("hips", "head"), up="y"),
           "t = 12 as a msgpack int where a float is listed (JS encoders write integer-valued floats as "
           "ints): accepted; decoded shows the number", False),
        ok("rank_ints_for_floats", [b"rank/stage-1", pack({**wire.to_map(RANK), "t": 12, "latency_ms": 3,
                                                           "window_s": 2, "results": [
            {**wire.to_map(RANK)["results"][0], "score": 1, "start_s": 0, "end_s": 2, "clip_duration_s": 4}]})],
           Rank("stage-1", 41, 12.0, 3.0, (RankEntry(7, "walk_normal_001", "walk", 1.0, 0.0, 2.0, 4.0),), 2.0),
           "every float field of a rank written as an int", False),
        ok("nil_is_absent", [topic, pack(frame_map(units=None, up=None))],
           Frame("stage-1", 41, 12.5, pose, joints=("hips", "head")),
           "a nil value means the key is absent: units nil = default 'm', up nil = detect", False),
        ok("joints_nil_beside_skeleton", [topic, pack(frame_map(joints=None, skeleton="rig-a"))],
           Frame("stage-1", 41, 12.5, pose, skeleton="rig-a", up="y"),
           "joints nil is joints absent, so skeleton is the one given", False),
        ok("printable_nbsp_zwsp", [b"frame/st\xc2\xa0age\xe2\x80\x8b1",
                                   pack(frame_map(stream="st\u00a0age\u200b1", joints=["hips\u00a0l", "head"]))],
           Frame("st\u00a0age\u200b1", 41, 12.5, pose, joints=("hips\u00a0l", "head"), up="y"),
           "no-break space U+00A0 (Zs) and zero-width space U+200B (Cf) are printable: only U+0000-U+001F, "
           "U+007F-U+009F, U+2028, U+2029 and surrogates are not", True),
        ok("stream_id_128_code_points", [b"frame/" + ("\U0001f600" * 128).encode(),
                                         pack(frame_map(stream="\U0001f600" * 128))],
           Frame("\U0001f600" * 128, 41, 12.5, pose, joints=("hips", "head"), up="y"),
           "128 U+1F600: 128 code points (512 UTF-8 bytes, 256 UTF-16 units) = max_stream_id_len: accepted",
           True),
    ]
    return cases


def extra_bad_cases(topic: bytes) -> list[dict]:
    """Protocol 1.1 additions: the refusals the new rules define."""
    good = pack(frame_map())
    stream_129 = "\U0001f600" * 129
    rank_map = wire.to_map(RANK)
    return [
        bad("stream_id_129_code_points", [b"frame/" + stream_129.encode(), pack(frame_map(stream=stream_129))],
            "LimitExceeded", "too_long", "129 code points > max_stream_id_len = 128 (lengths count code points)"),
        bad("stream_c1_control", [b"frame/a\xc2\x85b", pack(frame_map(stream="a\u0085b"))], "DecodeError",
            "bad_value", "U+0085 (a C1 control) is not printable"),
        bad("stream_line_separator", [b"frame/a\xe2\x80\xa8b", pack(frame_map(stream="a\u2028b"))], "DecodeError",
            "bad_value", "U+2028 LINE SEPARATOR is not printable"),
        bad("joint_name_tab", [topic, pack(frame_map(joints=["hips", "he\tad"]))], "InvalidFrame", "bad_joints",
            "U+0009 in a joint name"),
        bad("stream_id_empty", [b"frame/", pack(frame_map(stream=""))], "DecodeError", "bad_value",
            "an empty stream id is bad_value, as on OSC (1.1: the topic frame/ with nothing after it is not "
            "itself the fault)"),
        bad("up_empty_string", [topic, pack(frame_map(up=""))], "DecodeError", "bad_value",
            "on ZeroMQ, detect is nil (or absent); '' is how OSC spells nil, not a ZeroMQ value"),
        bad("span_past_clip_end", [b"rank/stage-1", pack({**rank_map, "results": [
            {**rank_map["results"][0], "end_s": 4.000001}]})], "DecodeError", "bad_value",
            "1.1: end_s <= clip_duration_s when the duration is given"),
        bad("skeleton_wrong_joint_count", [b"skeleton/stage-1", pack({**wire.to_map(SKELETON),
                                                                      "pos": pos_bytes(np.zeros((14, 3)))})],
            "InvalidFrame", "bad_shape", "a skeleton pose has exactly the 15 canonical joints (180 bytes)"),
        bad("skeleton_nan", [b"skeleton/stage-1", pack({**wire.to_map(SKELETON),
                                                        "pos": pos_bytes(np.full((15, 3), np.nan))})],
            "InvalidFrame", "non_finite", "NaN in a skeleton pose"),
        bad("control_three_parts", [b"", good, b""], "DecodeError", "bad_parts",
            "decode_control (the daemon's control socket): after the envelope, one part only", decoder="control"),
        bad("control_payload_and_extra", [wire.encode(ControlRequest("ping"))[0], b"x"], "DecodeError",
            "bad_parts", "decode_control: two parts whose first is no topic", decoder="control"),
        bad("control_gets_frame", [topic, good], "DecodeError", "wrong_message_type",
            "decode_control: a frame, with its topic, sent to the control socket", decoder="control"),
        bad("control_gets_status", wire.encode(Status(1.0, 0, 0, 0, {}, "", "", 0))[1:], "DecodeError",
            "wrong_message_type", "decode_control: a status payload alone (one part) is no request",
            decoder="control"),
        bad("control_gets_reply", wire.encode(ControlReply(True, "pong", None, 1)), "DecodeError",
            "wrong_message_type", "decode_control: replies go the other way", decoder="control"),
        bad("frames_socket_gets_rank", wire.encode(RANK), "DecodeError", "wrong_message_type",
            "decode_frame (the daemon's frames socket): only frame/<stream> topics", decoder="frame"),
        bad("frames_socket_one_part", [good], "DecodeError", "bad_parts",
            "decode_frame: frames are [topic, payload]", decoder="frame"),
    ]


# -- OSC --------------------------------------------------------------------------


def osc_msg(address: str, *args) -> bytes:
    """Hand-encoded OSC message; args are (tag, value) pairs."""
    def ostr(s: bytes) -> bytes:
        return s + b"\x00" * (4 - len(s) % 4)
    out = ostr(address.encode()) + ostr(("," + "".join(tag for tag, _ in args)).encode())
    for tag, value in args:
        out += {"s": lambda v: ostr(v.encode() if isinstance(v, str) else v),
                "i": lambda v: struct.pack(">i", v), "h": lambda v: struct.pack(">q", v),
                "f": lambda v: struct.pack(">f", v), "d": lambda v: struct.pack(">d", v),
                "b": lambda v: struct.pack(">i", len(v)) + ostr(v)}[tag](value)
    return out


def osc_bundle(*elements: bytes) -> bytes:
    out = b"#bundle\x00" + (1).to_bytes(8, "big")
    for e in elements:
        out += len(e).to_bytes(4, "big", signed=True) + e
    return out


HEADER = osc_msg("/mw/frame", ("s", "stage-1"), ("i", 41), ("f", 12.5))
HIPS = osc_msg("/mw/joint", ("s", "hips"), ("f", 0.0), ("f", 1.0), ("f", 0.0))
HEAD = osc_msg("/mw/joint", ("s", "head"), ("f", 0.0), ("f", 1.75), ("f", 0.25))
COMMIT = osc_msg("/mw/commit", ("s", "stage-1"))
FRAME_M = Frame("stage-1", 41, 12.5, FRAME.positions, joints=("hips", "head"))


def osc_in(name, datagrams, comment, frames=None, error=None, reason=None, limits=None, sources=None):
    case = {"name": name, "datagrams": [d.hex() for d in datagrams], "comment": comment}
    if sources:
        case["sources"] = sources
    if error is None:
        case["frames"] = [wire.to_json(f) for f in frames]
    else:
        case["error"], case["reason"] = error, reason
    if limits:
        case["limits"] = limits
    return case


def osc_inbound_cases() -> list[dict]:
    second = osc_msg("/mw/frame", ("s", "cam-2"), ("h", 7), ("d", 3.0), ("s", "cm"), ("s", "z"))
    cam = Frame("cam-2", 7, 3.0, [[1.0, 2.0, 3.0]], joints=("hips",), units="cm", up="z")
    cam_joint = osc_msg("/mw/joint", ("s", "hips"), ("i", 1), ("f", 2.0), ("d", 3.0))
    nan_joint = osc_msg("/mw/joint", ("s", "head"), ("f", math.nan), ("f", 1.75), ("f", 0.25))
    return [
        osc_in("bundle_frame", [osc_bundle(HEADER, HIPS, HEAD)], "the end of the bundle commits", [FRAME_M]),
        osc_in("plain_frame", [HEADER, HIPS, HEAD, COMMIT], "one message per datagram, then /mw/commit",
               [FRAME_M]),
        osc_in("bundle_two_frames", [osc_bundle(HEADER, HIPS, HEAD, second, cam_joint)],
               "a second /mw/frame commits the first; int64 seq, double t, units and up args; int and "
               "double coordinates", [FRAME_M, cam]),
        osc_in("nested_bundle", [osc_bundle(osc_bundle(HEADER, HIPS), osc_bundle(HEAD))],
               "nested bundles are flattened in order", [FRAME_M]),
        osc_in("printable_nbsp_and_empty_units", [osc_bundle(
            osc_msg("/mw/frame", ("s", "st\u00a0age"), ("i", 41), ("f", 12.5), ("s", ""), ("s", "")), HIPS)],
               "1.1: a stream id with U+00A0 is printable; units '' and up '' are OSC's nil: 'm' and detect",
               [Frame("st\u00a0age", 41, 12.5, [[0.0, 1.0, 0.0]], joints=("hips",))]),
        osc_in("control_character_in_stream", [osc_bundle(
            osc_msg("/mw/frame", ("s", "st\u0085age"), ("i", 41), ("f", 12.5)), HIPS)],
               "U+0085 (C1 control) is not printable", error="DecodeError", reason="bad_value"),
        osc_in("not_osc", [b"hello world!"], "neither '/' nor '#bundle'", error="DecodeError",
               reason="osc_parse"),
        osc_in("bundle_negative_size", [osc_bundle() + struct.pack(">i", -4)],
               "element size -4 (python-osc's OscBundle loops forever on this)", error="DecodeError",
               reason="osc_parse"),
        osc_in("bundle_truncated", [osc_bundle(HEADER, HIPS)[:-6]], "element runs past the datagram",
               error="DecodeError", reason="osc_parse"),
        osc_in("bad_utf8", [osc_msg("/mw/joint", ("s", b"hi\xffs"), ("f", 0.0), ("f", 1.0), ("f", 0.0))],
               "OSC strings must be UTF-8 here", error="DecodeError", reason="osc_parse"),
        osc_in("unknown_address", [osc_msg("/mw/pose", ("s", "stage-1"))], "only /mw/frame, /mw/joint, "
               "/mw/commit", error="DecodeError", reason="osc_address"),
        osc_in("wrong_arg_types", [HEADER, osc_msg("/mw/joint", ("i", 3), ("f", 0.0), ("f", 1.0), ("f", 0.0))],
               "joint name must be a string", error="DecodeError", reason="osc_args"),
        osc_in("blob_arg", [osc_msg("/mw/commit", ("b", b"stage-1"))], "only i, h, f, d, s tags",
               error="DecodeError", reason="osc_args"),
        osc_in("joint_without_header", [HIPS], "plain /mw/joint with no open frame", error="InvalidFrame",
               reason="osc_no_header"),
        osc_in("commit_without_header", [COMMIT], "plain /mw/commit with no open frame",
               error="InvalidFrame", reason="osc_no_header"),
        osc_in("commit_other_stream", [HEADER, HIPS, osc_msg("/mw/commit", ("s", "cam-2"))],
               "commit must name the open frame's stream", error="InvalidFrame", reason="osc_stream_mismatch"),
        osc_in("header_replaces_open_frame", [HEADER, HIPS, HEADER],
               "a /mw/frame before the commit: the open frame is dropped and reported, the new one kept",
               error="InvalidFrame", reason="osc_incomplete"),
        osc_in("too_many_joints", [osc_bundle(HEADER, HIPS, HEAD)], "2 joints, max_joints = 1",
               error="LimitExceeded", reason="too_many_joints", limits={"max_joints": 1}),
        osc_in("too_many_streams", [HEADER, HEADER.replace(b"stage-1", b"stage-2")],
               "plain form keeps one open frame per sender; a second sender with max_streams = 1 evicts "
               "the first", error="LimitExceeded", reason="too_many_streams", limits={"max_streams": 1},
               sources=["sender-a", "sender-b"]),
        osc_in("stream_id_too_long", [osc_bundle(HEADER, HIPS)], "stream 'stage-1' > 4 characters",
               error="LimitExceeded", reason="too_long", limits={"max_stream_id_len": 4}),
        osc_in("oversize", [osc_bundle(HEADER, HIPS, HEAD)], "datagram > max_message_bytes",
               error="LimitExceeded", reason="too_large", limits={"max_message_bytes": 64}),
        osc_in("nan_joint", [osc_bundle(HEADER, HIPS, nan_joint)], "NaN coordinate", error="InvalidFrame",
               reason="non_finite"),
        osc_in("duplicate_joint", [osc_bundle(HEADER, HIPS, HIPS)], "joint names are unique",
               error="InvalidFrame", reason="bad_joints"),
        osc_in("no_joints", [HEADER, COMMIT], "a frame needs at least one joint", error="InvalidFrame",
               reason="bad_shape"),
        osc_in("bad_units", [osc_bundle(osc_msg("/mw/frame", ("s", "a"), ("i", 0), ("f", 0.0), ("s", "ft")),
                                        HIPS)], "units: m, cm, mm, in or unknown", error="DecodeError",
               reason="bad_value"),
    ]


def contents(datagram: bytes) -> list:
    from pythonosc.osc_bundle import OscBundle
    from pythonosc.osc_message import OscMessage
    if datagram.startswith(b"#bundle"):
        return [[m.address, list(m.params)] for m in OscBundle(datagram)]
    m = OscMessage(datagram)
    return [[m.address, list(m.params)]]


def osc_outbound_cases() -> list[dict]:
    out = []
    for name, builder, msg, kwargs, comment in [
        ("rank_bundle", "rank_bundle", RANK, {"n_slots": 3, "clip_count": 10},
         "3 slots for 2 results: slot 2 is padding (score 0, clip -1, phase -1); the second entry has "
         "no clip_duration_s so phase -1; phase of the first = end_s / clip_duration_s = 2.0 / 4.0"),
        ("event_message", "event_message", EVENT_START, {}, "label nil goes as ''"),
        ("frame_bundle", "frame_bundle", FRAME, {}, "what a sender (replay) puts on UDP"),
        ("frame_messages", "frame_messages", FRAME, {}, "plain form: header, joints, commit"),
    ]:
        result = getattr(osc, builder)(msg, **kwargs)
        datagrams = result if isinstance(result, list) else [result]
        out.append({"name": name, "builder": builder, "kwargs": kwargs, "wire": hexes(wire.encode(msg)),
                    "message": wire.to_json(msg), "datagrams": [d.hex() for d in datagrams],
                    "contents": [contents(d) for d in datagrams], "comment": comment})
    return out


# -- stream sequences (daemon rules) ---------------------------------------------------

MIXAMO = ("Hips", "Neck", "Head", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
          "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand")
BODY = POSE * 0.3  # the standing pose with a 0.3 m humerus: metres


def step(seq, t, expect=None, stream="stage-1", received_s=None, joints=MIXAMO, skeleton=None, pos=None, up="y"):
    frame = Frame(stream, seq, t, BODY if pos is None else pos, joints=None if skeleton else joints,
                  skeleton=skeleton, up=up)
    return {"frame": wire.to_json(frame), "received_s": t if received_s is None else received_s,
            "expect": expect}


def run(n, t0=0.0, seq0=0, dt=1 / 30, **kw):
    return [step(seq0 + i, t0 + i * dt, **kw) for i in range(n)]


def stream_case(name, steps, comment, drops=None, counts=None, config=None, limits=None):
    refused: dict[str, int] = {}
    for s in steps:
        if s.get("expect"):
            refused[s["expect"]] = refused.get(s["expect"], 0) + 1
    case = {"name": name, "comment": comment, "steps": steps, "drops": drops if drops is not None else refused,
            "counts": counts or {}}
    if config:
        case["config"] = config
    if limits:
        case["limits"] = limits
    return case


def stream_cases() -> list[dict]:
    """Frame sequences and the drop counters (and counts) they must move: SPEC 7.2 and 7.3."""
    dt = 1 / 30
    return [
        stream_case("accepted", run(5), "five frames in order: nothing dropped, one stream opened",
                    counts={"frames_lost": 0, "streams_opened": 1}),
        stream_case("duplicate_seq", [*run(3), step(2, 3 * dt, "duplicate_seq")],
                    "the same seq twice in a row"),
        stream_case("out_of_order", [*run(4), step(1, 4 * dt, "out_of_order")],
                    "a seq below the last one, not 0, with the clock going on: out of order"),
        stream_case("restart_at_seq_0", [*run(4), step(0, 4 * dt)],
                    "seq 0 again is a sender restart, not out_of_order: the stream starts over",
                    counts={"stream_restarts": 1}),
        stream_case("time_not_increasing", [*run(3), step(3, 2 * dt, "time_not_increasing")],
                    "t equal to the previous frame's (seq rising)"),
        stream_case("time_out_of_range", [step(0, 1e10, "time_out_of_range")],
                    "|t| beyond 2^32 s: float64 cannot resolve the analysis grid there"),
        stream_case("seq_gap", [*run(2), step(5, 2 * dt)],
                    "seq 2, 3, 4 never arrived: seq_gap 3", drops={"seq_gap": 3}, counts={"frames_lost": 3}),
        stream_case("refused_frames_are_no_gap", [*run(3), step(3, 2 * dt, "time_not_increasing"), step(4, 3 * dt)],
                    "seq 3 arrived and was refused: counted as time_not_increasing, not again as a gap",
                    drops={"time_not_increasing": 1, "seq_gap": 0}, counts={"frames_lost": 0}),
        stream_case("unknown_skeleton", [step(0, 0.0, "unknown_skeleton", skeleton="rig-x")],
                    "skeleton names an id never declared"),
        stream_case("declared_skeleton", [{"declare": {"skeleton": "rig-a", "joints": list(MIXAMO)}},
                                          step(0, 0.0, skeleton="rig-a"), step(1, dt, skeleton="rig-a")],
                    "after declare_skeleton, frames may name the skeleton instead of their joints"),
        stream_case("rig_unmapped", [step(0, 0.0, "rig_unmapped", joints=tuple(f"j{i}" for i in range(15)))],
                    "15 joints no naming scheme knows"),
        stream_case("degenerate_pose", [step(0, 0.0, "degenerate_pose", pos=np.zeros((15, 3), np.float32), up=None)],
                    "every joint at the origin and up nil: no up axis to detect (1.0 counted it as internal)"),
        stream_case("rate_limited", [*run(10, received_s=0.0), step(10, 10 * dt, "rate_limited", received_s=0.0),
                                     step(11, 11 * dt, "rate_limited", received_s=0.0)],
                    "all 12 frames arrive at once with streams.max_frame_rate_hz = 20: the burst is "
                    "max(10, 0.5 s x 20) = 10 frames, the 11th and 12th are refused",
                    drops={"rate_limited": 2}, config={"streams.max_frame_rate_hz": 20.0}),
        stream_case("too_many_streams", [*run(3), step(0, 3 * dt, "too_many_streams", stream="stage-2")],
                    "max_streams = 1 and stage-1 is established (streams.establish_frames = 3 frames): a "
                    "new stream is refused, the established one goes on",
                    config={"streams.establish_frames": 3}, limits={"max_streams": 1}),
    ]


def main() -> None:
    limits = {f: getattr(DEFAULT_LIMITS, f) for f in DEFAULT_LIMITS.__dataclass_fields__}
    wire_doc = {
        "format": "motionwords-wire-vectors", "protocol_version": PROTOCOL_VERSION,
        "about": "ZeroMQ multipart messages. hex: the parts, in order. Decode each with the default limits "
                 "overridden by the case's 'limits', with wire.decode, or with the daemon's socket decoders "
                 "when 'decoder' is 'frame' (decode_frame) or 'control' (decode_control). 'decoded' is the "
                 "message in a normalised JSON form: the payload map as encode writes it (every key, defaults "
                 "filled in, nil as null, unknown keys removed, ints given for floats shown as numbers), "
                 "without 'v', pos as nested lists of float32 values; 'canonical' cases must also re-encode "
                 "to exactly these bytes. Refused cases give the error class and reason.",
        "default_limits": limits, "cases": wire_cases(),
    }
    osc_doc = {
        "format": "motionwords-osc-vectors", "protocol_version": PROTOCOL_VERSION,
        "about": "inbound: feed 'datagrams' in order to a fresh assembler (from one sender, or from "
                 "'sources[i]' when given); the frames it returns "
                 "are 'frames', or the last datagram raises 'error' with 'reason'. outbound: decode 'wire', "
                 "call 'builder' with 'kwargs'; the result must equal 'datagrams' byte for byte. 'contents' "
                 "is each datagram parsed back as [address, args].",
        "default_limits": limits, "inbound": osc_inbound_cases(), "outbound": osc_outbound_cases(),
    }
    stream_doc = {
        "format": "motionwords-stream-vectors", "protocol_version": PROTOCOL_VERSION,
        "about": "Daemon rules (SPEC 7.2, 7.3). Each case starts from a fresh daemon with the default "
                 "configuration changed by 'config' (dotted keys) and 'limits'. Run 'steps' in order: "
                 "'declare' is the declare_skeleton command; 'frame' (decoded form, as in wire vectors) "
                 "arrives at 'received_s' seconds and is accepted ('expect' null) or refused with the drop "
                 "reason 'expect'. After the last step, status.drops must hold 'drops' (per reason; "
                 "absent reasons unchanged from 0 unless refused by a step) and the status counts 'counts'.",
        "default_limits": limits, "cases": stream_cases(),
    }
    for name, doc in (("wire_vectors.json", wire_doc), ("osc_vectors.json", osc_doc),
                      ("stream_vectors.json", stream_doc)):
        (HERE / name).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
