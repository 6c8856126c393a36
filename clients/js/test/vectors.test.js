// The shared vectors (tests/vectors/*.json): every wire case decodes to its normalised
// form or is refused with its class and reason; canonical cases re-encode byte for byte.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";

import { codePoints, decode, encode, isPrintable } from "../src/wire.js";

const VECTORS = new URL("../../../tests/vectors/", import.meta.url);
const wire = JSON.parse(readFileSync(new URL("wire_vectors.json", VECTORS), "utf8"));
const hex = (s) => Buffer.from(s, "hex");
const SOCKETS = { frame: "frame", control: "control" };

// Numbers compare by value (12 equals 12.0): JSON and JS have one number type anyway.
function normalise(value) {
  return JSON.parse(JSON.stringify(value, (_, x) => (typeof x === "bigint" ? Number(x) : x)));
}

for (const c of wire.cases) {
  test(`wire ${c.name}`, () => {
    const parts = c.hex.map(hex);
    const options = { limits: { ...wire.default_limits, ...(c.limits ?? {}) }, socket: SOCKETS[c.decoder] ?? null };
    if (c.error) {
      assert.throws(() => decode(parts, options), (err) => {
        assert.equal(err.name, c.error, `${c.name}: ${err.message}`);
        assert.equal(err.reason, c.reason, `${c.name}: ${err.message}`);
        return true;
      });
      return;
    }
    const decoded = decode(parts, options);
    assert.deepEqual(normalise(decoded), c.decoded);
    if (c.canonical) {
      const again = encode(decoded).map((p) => p.toString("hex"));
      assert.deepEqual(again, c.hex, `${c.name} re-encodes to other bytes`);
    }
  });
}

test("every wire reason of the vectors is met", () => {
  const reasons = new Set(wire.cases.filter((c) => c.error).map((c) => c.reason));
  assert.ok(reasons.size >= 12, [...reasons].join(", "));
});

test("lengths count code points and printable follows SPEC 2", () => {
  assert.equal("😀".length, 2);
  assert.equal(codePoints("😀"), 1);
  assert.ok(isPrintable("a\u00a0b\u200bc"));
  for (const bad of ["a\u0085", "\t", "\u2028", "\u007f", "\u2029"]) assert.ok(!isPrintable(bad), JSON.stringify(bad));
});

test("integer-valued floats are written as float64 where SPEC says float", () => {
  const [, payload] = encode({ type: "frame", stream: "s", seq: 3, t: 12, joints: ["a"], pos: [[0, 1, 2]] });
  const tKey = payload.indexOf(Buffer.from("a174", "hex")); // fixstr "t"
  assert.equal(payload[tKey + 2], 0xcb, "t = 12 must be a float64 (0xcb), not the int 12");
  assert.equal(payload[payload.indexOf(Buffer.from("a3736571", "hex")) + 4], 3, "seq stays an int");
});

// OSC vectors: the package has no OSC code, but each outbound case starts from a ZeroMQ
// rank, event or frame (`wire`), which must decode and re-encode byte for byte.
const oscVectors = JSON.parse(readFileSync(new URL("osc_vectors.json", VECTORS), "utf8"));
for (const c of oscVectors.outbound) {
  test(`osc outbound ${c.name}: its wire message round-trips`, () => {
    const decoded = decode(c.wire.map(hex));
    assert.ok(["rank", "event", "frame"].includes(decoded.type), decoded.type);
    assert.deepEqual(encode(decoded).map((p) => p.toString("hex")), c.wire);
  });
}

// Stream vectors: every frame step, in its decoded form, encodes to a frame that decodes
// back to the same form (the sender side of the daemon's stream rules).
const streamVectors = JSON.parse(readFileSync(new URL("stream_vectors.json", VECTORS), "utf8"));
for (const c of streamVectors.cases) {
  test(`stream ${c.name}: every frame step encodes and decodes back`, () => {
    const limits = { ...streamVectors.default_limits, ...(c.limits ?? {}) };
    for (const step of c.steps.filter((s) => s.frame)) {
      const parts = encode(step.frame);
      assert.deepEqual(normalise(decode(parts, { limits, socket: "frame" })), normalise(step.frame));
    }
  });
}
