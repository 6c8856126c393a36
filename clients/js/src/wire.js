// motionwords wire protocol (protocol/SPEC.md, sections 2-7): ZeroMQ parts <-> plain objects.
//
// decode(parts, {limits, socket}) follows SPEC 7.1's order of checks and throws a
// ProtocolError whose `name` is SPEC's error class (DecodeError, UnsupportedVersion,
// LimitExceeded, InvalidFrame) and whose `reason` is the drop reason. encode(msg) writes
// every key of the message's table in table order, floats as float64, so its output is
// the reference's byte for byte. Messages are plain objects: {type: "frame", stream,
// seq, t, joints | skeleton, pos: [[x, y, z], ...], units, up}, and so on (SPEC 4).

import { F64, Int, isMap, MsgpackError, pack, unpack } from "./msgpack.js";

export const PROTOCOL_VERSION = "1.1";
export const MAJOR = 1;
export const DEFAULT_LIMITS = Object.freeze({
  max_message_bytes: 1_048_576, max_joints: 512, max_streams: 64, max_stream_id_len: 128, max_name_len: 128,
});
export const UNITS = ["m", "cm", "mm", "in", "unknown"];
export const UP_AXES = ["y", "z"];
export const TOPICS = { frame: "frame/", rank: "rank/", event: "event/", skeleton: "skeleton/" };
export const STATUS_TOPIC = "status";
export const N_CANONICAL = 15;

export class ProtocolError extends Error {
  /** @param {string} errorClass SPEC's class name; @param {string} reason the drop reason */
  constructor(errorClass, reason, message) {
    super(message);
    this.name = errorClass;
    this.reason = reason;
  }
}
const decodeError = (reason, message) => new ProtocolError("DecodeError", reason, message);
const limitError = (reason, message) => new ProtocolError("LimitExceeded", reason, message);
const frameError = (reason, message) => new ProtocolError("InvalidFrame", reason, message);

// -- strings (SPEC 2: printable, lengths in code points) ----------------------------------

/** Length in code points, not UTF-16 units: "😀".length is 2, codePoints("😀") is 1. */
export function codePoints(s) {
  let n = 0;
  for (const _ of s) n++; // eslint-disable-line no-unused-vars
  return n;
}

/** SPEC 2: no C0/C1 controls, DEL, U+2028, U+2029 or lone surrogates. */
export function isPrintable(s) {
  for (const ch of s) {
    const c = ch.codePointAt(0);
    if (c <= 0x1f || (c >= 0x7f && c <= 0x9f) || c === 0x2028 || c === 0x2029 || (c >= 0xd800 && c <= 0xdfff)) {
      return false;
    }
  }
  return true;
}

const show = (v) => {
  try {
    return JSON.stringify(v, (_, x) => (typeof x === "bigint" ? x.toString() : x))?.slice(0, 60) ?? String(v);
  } catch {
    return String(v);
  }
};

// -- field checks ----------------------------------------------------------------------------

const isInt = (v) => typeof v === "bigint";
const isNum = (v) => typeof v === "bigint" || typeof v === "number";

function int(owner, name, v, min = 0n) {
  if (!isInt(v)) throw decodeError("bad_schema", `${owner}.${name} must be an int, got ${show(v)}`);
  if (min !== null && v < min) throw decodeError("bad_value", `${owner}.${name} must be >= ${min}, got ${v}`);
  return Number.isSafeInteger(Number(v)) ? Number(v) : v;
}

function num(owner, name, v, { min = null, max = null, finite = true, above = null } = {}) {
  if (!isNum(v)) throw decodeError("bad_schema", `${owner}.${name} must be a number, got ${show(v)}`);
  const x = Number(v);
  if ((finite && !Number.isFinite(x)) || (min !== null && !(x >= min)) || (max !== null && !(x <= max))
      || (above !== null && !(x > above))) {
    throw decodeError("bad_value", `${owner}.${name} out of range: ${x}`);
  }
  return x;
}

function str(owner, name, v) {
  if (typeof v !== "string") throw decodeError("bad_schema", `${owner}.${name} must be a str, got ${show(v)}`);
  return v;
}

function optStr(owner, name, v) {
  return v === undefined ? null : str(owner, name, v);
}

function streamId(owner, v) {
  const s = str(owner, "stream", v);
  if (s === "" || !isPrintable(s)) throw decodeError("bad_value", `${owner}.stream must be non-empty and printable, got ${show(s)}`);
  return s;
}

function required(owner, m, keys) {
  for (const k of keys) {
    if (m[k] === undefined) throw decodeError("bad_schema", `${owner}.${k} is required`);
  }
}

function floatRows(bytes, owner) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const rows = [];
  for (let r = 0; r < bytes.length / 12; r++) {
    rows.push([0, 1, 2].map((c) => view.getFloat32(12 * r + 4 * c, true)));
  }
  if (!rows.every((row) => row.every(Number.isFinite))) throw frameError("non_finite", `${owner}.pos holds NaN or infinity`);
  return rows;
}

function plain(owner, name, v, depth = 0) {
  if (depth > 32) throw decodeError("bad_schema", `${owner}.${name} nests deeper than 32 levels`);
  if (v === null || typeof v === "boolean" || typeof v === "string" || typeof v === "number" || v instanceof Uint8Array) return v;
  if (isInt(v)) return Number.isSafeInteger(Number(v)) ? Number(v) : v;
  if (Array.isArray(v)) return v.map((x) => plain(owner, name, x, depth + 1));
  if (isMap(v)) {
    const out = {};
    for (const [k, x] of Object.entries(v)) out[k] = plain(owner, name, x, depth + 1);
    return out;
  }
  throw decodeError("bad_schema", `${owner}.${name} holds a value that is not plain data`);
}

// -- per type (SPEC 4) --------------------------------------------------------------------------

function decodeFrame(m, limits) {
  const o = "frame";
  required(o, m, ["stream", "seq", "t", "pos"]);
  if (m.joints !== undefined) {
    if (!Array.isArray(m.joints)) throw decodeError("bad_schema", `frame.joints must be an array of str`);
    if (m.joints.length > limits.max_joints) {
      throw limitError("too_many_joints", `frame has ${m.joints.length} joints; max_joints=${limits.max_joints}`);
    }
  }
  if (typeof m.skeleton === "string" && codePoints(m.skeleton) > limits.max_name_len) {
    throw limitError("too_long", `frame.skeleton is over max_name_len=${limits.max_name_len} code points`);
  }
  let rows;
  if (m.pos instanceof Uint8Array) {
    if (m.pos.length % 12) throw frameError("bad_shape", `frame.pos is ${m.pos.length} bytes, not 12 per joint`);
    if (m.pos.length / 12 > limits.max_joints) throw limitError("too_many_joints", `frame.pos has over max_joints rows`);
  } else if (Array.isArray(m.pos)) {
    if (m.pos.length > limits.max_joints) throw limitError("too_many_joints", `frame.pos has over max_joints rows`);
    rows = m.pos.map((row) => {
      if (!Array.isArray(row) || row.length !== 3) throw frameError("bad_shape", `frame.pos rows must be [x, y, z]`);
      return row.map((x) => {
        if (!isNum(x)) throw decodeError("bad_schema", `frame.pos holds a non-number ${show(x)}`);
        return Math.fround(Number(x));
      });
    });
  } else {
    throw decodeError("bad_schema", `frame.pos must be bin or an array of [x, y, z], got ${show(m.pos)}`);
  }
  const stream = streamId(o, m.stream);
  const seq = int(o, "seq", m.seq);
  const t = num(o, "t", m.t);
  const units = m.units === undefined ? "m" : str(o, "units", m.units);
  if (!UNITS.includes(units)) throw decodeError("bad_value", `frame.units must be one of ${UNITS}, got ${show(units)}`);
  const up = optStr(o, "up", m.up);
  if (up !== null && !UP_AXES.includes(up)) throw decodeError("bad_value", `frame.up must be y, z or nil, got ${show(up)}`);
  if ((m.joints === undefined) === (m.skeleton === undefined)) {
    throw frameError("bad_joints", `frame must name exactly one of joints and skeleton`);
  }
  let joints = null;
  if (m.joints !== undefined) {
    const seen = new Set();
    for (const j of m.joints) {
      if (typeof j !== "string" || j === "" || !isPrintable(j) || seen.has(j)) {
        throw frameError("bad_joints", `frame.joints must be unique, non-empty, printable str; got ${show(j)}`);
      }
      seen.add(j);
    }
    joints = [...m.joints];
  } else {
    const sk = str(o, "skeleton", m.skeleton);
    if (sk === "") throw decodeError("bad_value", `frame.skeleton must be non-empty`);
    if (!isPrintable(sk)) throw frameError("bad_joints", `frame.skeleton must be printable, got ${show(sk)}`);
  }
  if (rows === undefined) {
    rows = [];
    const view = new DataView(m.pos.buffer, m.pos.byteOffset, m.pos.byteLength);
    for (let r = 0; r < m.pos.length / 12; r++) rows.push([0, 1, 2].map((c) => view.getFloat32(12 * r + 4 * c, true)));
  }
  if (rows.length === 0 || (joints !== null && rows.length !== joints.length)) {
    throw frameError("bad_shape", `frame.pos has ${rows.length} rows for ${joints ? joints.length : "a skeleton's"} joints`);
  }
  if (!rows.every((row) => row.every(Number.isFinite))) throw frameError("non_finite", `frame.pos holds NaN or infinity`);
  for (const j of joints ?? []) {
    if (codePoints(j) > limits.max_name_len) throw limitError("too_long", `joint name over max_name_len=${limits.max_name_len}`);
  }
  const out = { type: "frame", stream, seq, t };
  if (joints !== null) out.joints = joints;
  else out.skeleton = m.skeleton;
  return Object.assign(out, { pos: rows, units, up });
}

function decodeEntry(e) {
  const o = "rank.results[]";
  if (!isMap(e)) {
    throw decodeError("bad_schema", `${o} must be a map`);
  }
  for (const k of Object.keys(e)) if (e[k] === null) delete e[k]; // nil = absent (SPEC 2)
  required(o, e, ["clip", "name", "score", "start_s", "end_s"]);
  const clip = int(o, "clip", e.clip);
  const name = str(o, "name", e.name);
  if (name === "") throw decodeError("bad_value", `${o}.name must be non-empty`);
  const label = optStr(o, "label", e.label);
  const score = num(o, "score", e.score, { min: 0, max: 1 });
  const start_s = num(o, "start_s", e.start_s, { min: 0 });
  const end_s = num(o, "end_s", e.end_s, { min: start_s });
  const clip_duration_s = e.clip_duration_s === undefined ? null : num(o, "clip_duration_s", e.clip_duration_s, { above: 0 });
  if (clip_duration_s !== null && end_s > clip_duration_s) {
    throw decodeError("bad_value", `${o}.end_s ${end_s} is past clip_duration_s ${clip_duration_s}`);
  }
  return { clip, name, label, score, start_s, end_s, clip_duration_s };
}

function decodeRank(m) {
  const o = "rank";
  required(o, m, ["stream", "seq", "t", "latency_ms", "window_s", "results"]);
  const out = {
    type: "rank", stream: streamId(o, m.stream), seq: int(o, "seq", m.seq), t: num(o, "t", m.t),
    latency_ms: num(o, "latency_ms", m.latency_ms, { min: 0 }), window_s: num(o, "window_s", m.window_s, { min: 0 }),
  };
  if (!Array.isArray(m.results)) throw decodeError("bad_schema", `rank.results must be an array`);
  out.results = m.results.map(decodeEntry);
  for (let k = 1; k < out.results.length; k++) {
    if (out.results[k].score > out.results[k - 1].score) throw decodeError("bad_value", `rank.results must be best first`);
  }
  return out;
}

function decodeEvent(m) {
  const o = "event";
  required(o, m, ["stream", "kind", "event_id", "clip", "name", "score", "t"]);
  const out = { type: "event", stream: streamId(o, m.stream), kind: str(o, "kind", m.kind) };
  if (!["start", "end"].includes(out.kind)) throw decodeError("bad_value", `event.kind must be start or end`);
  Object.assign(out, {
    event_id: int(o, "event_id", m.event_id), clip: int(o, "clip", m.clip), name: str(o, "name", m.name),
    label: optStr(o, "label", m.label), score: num(o, "score", m.score, { min: 0, max: 1 }), t: num(o, "t", m.t),
    duration_s: m.duration_s === undefined ? null : num(o, "duration_s", m.duration_s, { min: 0 }),
  });
  if (out.kind === "end" && out.duration_s === null) throw decodeError("bad_schema", `event.duration_s is required on end`);
  return out;
}

function decodeStatus(m) {
  const o = "status";
  required(o, m, ["uptime_s", "n_streams", "frames_in", "frames_out", "drops", "index_version", "index_path", "n_clips"]);
  if (!isMap(m.drops)) {
    throw decodeError("bad_schema", `status.drops must be a map`);
  }
  const drops = {};
  for (const [k, v] of Object.entries(m.drops)) drops[k] = int(o, `drops.${k}`, v);
  return {
    type: "status", uptime_s: num(o, "uptime_s", m.uptime_s, { min: 0 }), n_streams: int(o, "n_streams", m.n_streams),
    frames_in: int(o, "frames_in", m.frames_in), frames_out: int(o, "frames_out", m.frames_out), drops,
    index_version: str(o, "index_version", m.index_version), index_path: str(o, "index_path", m.index_path),
    n_clips: int(o, "n_clips", m.n_clips),
  };
}

function decodeRequest(m) {
  const o = "request";
  required(o, m, ["cmd"]);
  const cmd = str(o, "cmd", m.cmd);
  if (cmd === "") throw decodeError("bad_value", `request.cmd must be non-empty`);
  let args = {};
  if (m.args !== undefined) {
    if (!isMap(m.args)) {
      throw decodeError("bad_schema", `request.args must be a map`);
    }
    args = plain(o, "args", m.args);
  }
  const id = m.id === undefined ? null : int(o, "id", m.id, null);
  return { type: "request", cmd, args, id };
}

function decodeReply(m) {
  const o = "reply";
  required(o, m, ["ok"]);
  if (typeof m.ok !== "boolean") throw decodeError("bad_schema", `reply.ok must be a bool`);
  const out = {
    type: "reply", ok: m.ok, result: m.result === undefined ? null : plain(o, "result", m.result),
    error: optStr(o, "error", m.error), id: m.id === undefined ? null : int(o, "id", m.id, null),
    reason: optStr(o, "reason", m.reason),
  };
  if (!out.ok && out.error === null) throw decodeError("bad_schema", `reply.error is required when ok is false`);
  return out;
}

function decodeSkeleton(m) {
  const o = "skeleton";
  required(o, m, ["stream", "seq", "t", "pos"]);
  const out = { type: "skeleton", stream: streamId(o, m.stream), seq: int(o, "seq", m.seq), t: num(o, "t", m.t) };
  if (!(m.pos instanceof Uint8Array)) throw decodeError("bad_schema", `skeleton.pos must be bin`);
  if (m.pos.length !== 12 * N_CANONICAL) throw frameError("bad_shape", `skeleton.pos must be ${12 * N_CANONICAL} bytes`);
  out.pos = floatRows(m.pos, o);
  out.body_size = m.body_size === undefined ? null : num(o, "body_size", m.body_size, { above: 0 });
  return out;
}

const DECODERS = {
  frame: decodeFrame, rank: decodeRank, event: decodeEvent, status: decodeStatus, request: decodeRequest,
  reply: decodeReply, skeleton: decodeSkeleton,
};
const TOPIC_KIND = { frame: "frame", rank: "rank", event: "event", skeleton: "skeleton" };

function parseTopic(bytes) {
  // Returns {kind, stream} or null for an unknown topic; throws bad_topic for bad UTF-8.
  const latin = String.fromCharCode(...bytes.subarray(0, 16));
  if (bytes.length === STATUS_TOPIC.length && latin === STATUS_TOPIC) return { kind: "status", stream: null };
  for (const [kind, prefix] of Object.entries(TOPICS)) {
    if (latin.startsWith(prefix)) {
      try {
        return { kind, stream: new TextDecoder("utf-8", { fatal: true }).decode(bytes.subarray(prefix.length)) };
      } catch {
        throw decodeError("bad_topic", `the stream id in topic ${kind}/ is not UTF-8`);
      }
    }
  }
  return null;
}

/**
 * Decode one ZeroMQ message.
 * @param {Uint8Array[]} parts  [topic, payload] or [payload]
 * @param {{limits?: object, socket?: "frame" | "control"}} options  socket: check as the
 *   daemon's frames or control socket would (SPEC 3, 7.1); default any message.
 * @returns {object} the message as a plain object (SPEC 4, nil as null, defaults filled)
 * @throws {ProtocolError}
 */
export function decode(parts, { limits = DEFAULT_LIMITS, socket = null } = {}) {
  limits = { ...DEFAULT_LIMITS, ...limits };
  parts = parts.map((p) => (p instanceof Uint8Array ? p : new Uint8Array(p)));
  // 1. parts
  const knownFirst = parts.length === 2 && parseTopicSafe(parts[0]) !== null;
  const okParts = socket === "frame" ? parts.length === 2
    : socket === "control" ? parts.length === 1 || knownFirst
      : parts.length === 1 || parts.length === 2;
  if (!okParts) throw decodeError("bad_parts", `${parts.length} parts; expected [topic, payload] or [payload]`);
  // 2. size
  const total = parts.reduce((n, p) => n + p.length, 0);
  if (total > limits.max_message_bytes) {
    throw limitError("too_large", `message is ${total} bytes; max_message_bytes=${limits.max_message_bytes}`);
  }
  // 3. topic
  let topic = null;
  if (parts.length === 2) {
    topic = parseTopic(parts[0]);
    if (topic === null) throw decodeError("bad_topic", `unknown topic ${show(new TextDecoder().decode(parts[0]))}`);
    if ((socket === "frame" && topic.kind !== "frame") || socket === "control") {
      throw decodeError("wrong_message_type", `a ${topic.kind} topic on the ${socket} socket`);
    }
  }
  // 4. unpack
  const big = limits.max_message_bytes;
  const longest = Math.max(limits.max_stream_id_len, limits.max_name_len);
  const caps = topic?.kind === "frame"
    ? { str: 16 * longest, bin: 4 * 12 * limits.max_joints, array: 4 * limits.max_joints, map: 64 }
    : { str: big, bin: big, array: big, map: big };
  let m;
  try {
    m = unpack(parts[parts.length - 1], caps);
  } catch (exc) {
    if (!(exc instanceof MsgpackError)) throw exc;
    throw exc.tooLarge ? limitError("too_large", exc.message) : decodeError("not_msgpack", exc.message);
  }
  // 5. a map; nil values are absent
  if (!isMap(m)) {
    throw decodeError("bad_schema", `payload must be a map, got ${show(m)}`);
  }
  for (const k of Object.keys(m)) if (m[k] === null) delete m[k];
  // 6. v, type, type vs topic/socket, topic stream, stream length
  if (m.v === undefined) throw decodeError("bad_version", `v is missing`);
  const version = typeof m.v === "string" ? /^(0|[1-9][0-9]{0,5})\.(0|[1-9][0-9]{0,5})$/.exec(m.v) : null;
  if (version === null) throw decodeError("bad_version", `v must be "major.minor", got ${show(m.v)}`);
  if (Number(version[1]) !== MAJOR) {
    throw new ProtocolError("UnsupportedVersion", "bad_version", `protocol major ${version[1]}; this client speaks ${MAJOR}`);
  }
  if (m.type === undefined || typeof m.type !== "string") throw decodeError("bad_schema", `type must be a str`);
  if (!(m.type in DECODERS)) throw decodeError("unknown_type", `type ${show(m.type)} is not defined by protocol ${MAJOR}`);
  if (topic !== null) {
    if (topic.kind !== m.type) throw decodeError("wrong_message_type", `a ${m.type} under a ${topic.kind} topic`);
  } else if (socket === "control" ? m.type !== "request" : !["request", "reply"].includes(m.type)) {
    throw decodeError("wrong_message_type", `a one-part ${m.type}: one-part messages are control requests and replies`);
  }
  if (topic !== null && topic.stream !== null && typeof m.stream === "string" && m.stream !== topic.stream) {
    throw decodeError("bad_topic", `topic stream ${show(topic.stream)} differs from the payload's ${show(m.stream)}`);
  }
  if (typeof m.stream === "string" && codePoints(m.stream) > limits.max_stream_id_len) {
    throw limitError("too_long", `stream id is over max_stream_id_len=${limits.max_stream_id_len} code points`);
  }
  // 7. fields
  return DECODERS[m.type](m, limits);
}

function parseTopicSafe(bytes) {
  try {
    return parseTopic(bytes);
  } catch {
    return { kind: "bad" };
  }
}

// -- encoding -----------------------------------------------------------------------------

const te = new TextEncoder();
const f = (x) => new F64(x);
const i = (x) => (x === null || x === undefined ? null : new Int(x));
const fOrNil = (x) => (x === null || x === undefined ? null : new F64(x));

function posBytes(pos) {
  const a = new Float32Array(pos.length * 3);
  pos.forEach((row, r) => {
    if (row.length !== 3) throw new TypeError(`pos row ${r} is not [x, y, z]`);
    a.set(row.map(Number), 3 * r);
  });
  // Float32Array is platform-endian; SPEC says little-endian: write explicitly.
  const out = new Uint8Array(a.length * 4);
  const view = new DataView(out.buffer);
  a.forEach((x, k) => view.setFloat32(4 * k, x, true));
  return out;
}

const ENCODERS = {
  frame: (m) => ({
    stream: m.stream, seq: i(m.seq), t: f(m.t), ...(m.skeleton != null ? { skeleton: m.skeleton } : { joints: m.joints }),
    pos: m.pos instanceof Uint8Array ? m.pos : posBytes(m.pos), units: m.units ?? "m", up: m.up ?? null,
  }),
  rank: (m) => ({
    stream: m.stream, seq: i(m.seq), t: f(m.t), latency_ms: f(m.latency_ms), window_s: f(m.window_s),
    results: m.results.map((e) => ({
      clip: i(e.clip), name: e.name, label: e.label ?? null, score: f(e.score), start_s: f(e.start_s),
      end_s: f(e.end_s), clip_duration_s: fOrNil(e.clip_duration_s),
    })),
  }),
  event: (m) => ({
    stream: m.stream, kind: m.kind, event_id: i(m.event_id), clip: i(m.clip), name: m.name, label: m.label ?? null,
    score: f(m.score), t: f(m.t), duration_s: fOrNil(m.duration_s),
  }),
  status: (m) => ({
    uptime_s: f(m.uptime_s), n_streams: i(m.n_streams), frames_in: i(m.frames_in), frames_out: i(m.frames_out),
    drops: Object.fromEntries(Object.entries(m.drops).map(([k, v]) => [k, i(v)])), index_version: m.index_version,
    index_path: m.index_path, n_clips: i(m.n_clips),
  }),
  request: (m) => ({ cmd: m.cmd, args: m.args ?? {}, id: i(m.id) }),
  reply: (m) => ({ ok: m.ok, result: m.result ?? null, error: m.error ?? null, id: i(m.id), reason: m.reason ?? null }),
  skeleton: (m) => ({
    stream: m.stream, seq: i(m.seq), t: f(m.t), pos: m.pos instanceof Uint8Array ? m.pos : posBytes(m.pos),
    body_size: fOrNil(m.body_size),
  }),
};

/**
 * Encode a message object to its ZeroMQ parts: [topic, payload] or, for control, [payload].
 * Keys in SPEC table order, every key written (nil ones too), SPEC floats as float64 even
 * when integer-valued, so the output equals the reference encoder's.
 * @returns {Buffer[]}
 */
export function encode(msg) {
  const body = ENCODERS[msg.type];
  if (body === undefined) throw new TypeError(`unknown message type ${msg.type}`);
  const payload = Buffer.from(pack({ v: PROTOCOL_VERSION, type: msg.type, ...body(msg) }));
  if (msg.type === "request" || msg.type === "reply") return [payload];
  const topic = msg.type === "status" ? STATUS_TOPIC : TOPICS[msg.type] + msg.stream;
  return [Buffer.from(te.encode(topic)), payload];
}

export { TOPIC_KIND };
