// Sockets for the three ZeroMQ channels of SPEC section 1: a frame sender (PUB), a result
// subscriber (SUB) and the control helper (REQ). Messages are the plain objects of wire.js.
import * as zmq from "zeromq";

import { decode, DEFAULT_LIMITS, encode, STATUS_TOPIC, TOPICS } from "./wire.js";

export const ENDPOINTS = Object.freeze({
  frames: "tcp://127.0.0.1:5770", results: "tcp://127.0.0.1:5771", control: "tcp://127.0.0.1:5772",
});

/** A refused control request: `reason` is SPEC 4.5's code, `message` the daemon's sentence. */
export class ControlError extends Error {
  constructor(reply) {
    super(reply.error ?? "request failed");
    this.name = "ControlError";
    this.reason = reply.reason;
    this.reply = reply;
  }
}

/**
 * Sends one stream's frames to the daemon's frames socket.
 *
 * `send(positions)` takes an array of [x, y, z] rows (or a flat array/Float32Array of
 * 3 * n_joints numbers) in the order of `joints`; seq counts from 0 and t defaults to
 * seconds since the sender was made. Each frame is checked against SPEC before it goes
 * (the same decode the daemon runs), so a bad frame throws here instead of being dropped.
 */
export class Sender {
  constructor({ endpoint = ENDPOINTS.frames, stream, joints, units = "m", up = null, limits = DEFAULT_LIMITS } = {}) {
    if (typeof stream !== "string") throw new TypeError("Sender needs a stream id (str)");
    this.stream = stream;
    this.joints = joints ?? null;
    this.units = units;
    this.up = up;
    this.limits = limits;
    this.seq = 0;
    this.started = performance.now();
    this.socket = new zmq.Publisher({ linger: 0, sendHighWaterMark: 0 });
    this.socket.connect(endpoint);
  }

  /** Build (and check) the frame message without sending it. */
  frame(positions, { t, seq, joints, skeleton } = {}) {
    const rows = toRows(positions);
    const msg = {
      type: "frame", stream: this.stream, seq: seq ?? this.seq, t: t ?? (performance.now() - this.started) / 1000,
      pos: rows, units: this.units, up: this.up,
    };
    if (skeleton !== undefined) msg.skeleton = skeleton;
    else msg.joints = joints ?? this.joints;
    const parts = encode(msg);
    decode(parts, { limits: this.limits, socket: "frame" }); // throws a ProtocolError naming the rule
    return { msg, parts };
  }

  async send(positions, options = {}) {
    const { msg, parts } = this.frame(positions, options);
    await this.socket.send(parts);
    this.seq = msg.seq + 1;
    return msg;
  }

  close() {
    this.socket.close();
  }
}

function toRows(positions) {
  if (Array.isArray(positions) && positions.every(Array.isArray)) return positions;
  const flat = Array.from(positions);
  if (flat.length % 3) throw new TypeError(`${flat.length} numbers is not a whole number of [x, y, z] rows`);
  const rows = [];
  for (let k = 0; k < flat.length; k += 3) rows.push(flat.slice(k, k + 3));
  return rows;
}

/**
 * Receives rank, event, status (and skeleton, if subscribed) messages as plain objects.
 * `streams` filters by exact stream id (ZeroMQ subscriptions are prefixes, SPEC 3).
 */
export class Subscriber {
  constructor({ endpoint = ENDPOINTS.results, topics = ["rank/", "event/", STATUS_TOPIC], streams = null,
    limits = DEFAULT_LIMITS } = {}) {
    this.socket = new zmq.Subscriber({ linger: 0 });
    this.socket.connect(endpoint);
    for (const topic of topics) this.socket.subscribe(topic);
    this.streams = streams === null ? null : new Set(streams);
    this.limits = limits;
    this.errors = 0;
  }

  /**
   * The next message, or null after `timeoutMs` without one. Messages that do not decode
   * are counted in `errors` and skipped, as are topics this client does not know.
   */
  async receive({ timeoutMs = 5000 } = {}) {
    const deadline = performance.now() + timeoutMs;
    for (;;) {
      const left = deadline - performance.now();
      if (left <= 0) return null;
      this.socket.receiveTimeout = Math.max(1, Math.round(left));
      let parts;
      try {
        parts = await this.socket.receive();
      } catch (err) {
        if (err.code === "EAGAIN") return null;
        throw err;
      }
      const topic = parts[0].toString("latin1");
      if (parts.length === 2 && !topic.startsWith(TOPICS.rank) && !topic.startsWith(TOPICS.event)
          && !topic.startsWith(TOPICS.skeleton) && topic !== STATUS_TOPIC) {
        continue; // receivers ignore topics they do not know (SPEC 4.7)
      }
      let msg;
      try {
        msg = decode(parts, { limits: this.limits });
      } catch (err) {
        if (err.reason === undefined) throw err;
        this.errors += 1;
        continue;
      }
      if (this.streams !== null && msg.stream !== undefined && !this.streams.has(msg.stream)) continue;
      return msg;
    }
  }

  async *[Symbol.asyncIterator]() {
    for (;;) {
      const msg = await this.receive({ timeoutMs: 2 ** 31 - 1 });
      if (msg === null) return;
      yield msg;
    }
  }

  close() {
    this.socket.close();
  }
}

let nextId = 1;

/**
 * One control request (SPEC 4.5, 4.6): resolves to the reply's `result`, or throws
 * ControlError (with the reply's `reason`) when `ok` is false, or an Error on timeout.
 */
export async function control(cmd, args = {}, { endpoint = ENDPOINTS.control, timeoutMs = 5000, limits = DEFAULT_LIMITS } = {}) {
  const socket = new zmq.Request({ linger: 0, receiveTimeout: timeoutMs, sendTimeout: timeoutMs });
  try {
    socket.connect(endpoint);
    const id = nextId++;
    await socket.send(encode({ type: "request", cmd, args, id }));
    let parts;
    try {
      parts = await socket.receive();
    } catch (err) {
      if (err.code === "EAGAIN") throw new Error(`no reply to ${cmd} from ${endpoint} within ${timeoutMs} ms`);
      throw err;
    }
    const reply = decode(parts, { limits });
    if (reply.type !== "reply") throw new Error(`expected a reply, got a ${reply.type}`);
    if (reply.id !== null && reply.id !== id) throw new Error(`reply id ${reply.id} answers no request of ours (${id})`);
    if (!reply.ok) throw new ControlError(reply);
    return reply.result;
  } finally {
    socket.close();
  }
}
