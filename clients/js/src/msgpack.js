// A strict msgpack reader, and the typed writer the encoders use.
//
// Why not @msgpack/msgpack's decoder: SPEC section 2 distinguishes int from float
// ("where a table lists int, a float is refused"), which its decoder cannot (1.0 and 1
// both come back as the number 1), and it turns invalid UTF-8 into replacement
// characters, where SPEC refuses it as not_msgpack. This reader returns ints as BigInt
// and floats as Number, str as string (fatal UTF-8), bin as Uint8Array, maps as
// null-prototype objects (str keys only), and enforces the unpacker caps of SPEC
// section 6. Writing uses @msgpack/msgpack for every scalar: ints in their smallest
// form, and floats always as float64 (SPEC: "encoders should write floats as float64").

import { Encoder } from "@msgpack/msgpack";

export class MsgpackError extends Error {
  constructor(message, { tooLarge = false } = {}) {
    super(message);
    this.name = "MsgpackError";
    this.tooLarge = tooLarge;
  }
}

/** A msgpack ext value (no motionwords field is one; kept so that it can be refused by type). */
export class Ext {
  constructor(type, data) {
    this.type = type;
    this.data = data;
  }
}

/** True for a decoded msgpack map (maps come back as null-prototype objects). */
export const isMap = (v) => v !== null && typeof v === "object" && Object.getPrototypeOf(v) === null;

const utf8 = new TextDecoder("utf-8", { fatal: true });
const MAX_DEPTH = 512;

/**
 * Read exactly one msgpack object from `bytes`.
 * @param {Uint8Array} bytes
 * @param {{str: number, bin: number, array: number, map: number}} caps  largest str/bin
 *   (bytes), array (elements) and map (keys); beyond them a MsgpackError with tooLarge.
 */
export function unpack(bytes, caps) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  let i = 0;
  const need = (n) => {
    if (i + n > bytes.length) throw new MsgpackError(`msgpack truncated at byte ${i} (needs ${n} more)`);
  };
  const cap = (kind, n) => {
    if (n > caps[kind]) throw new MsgpackError(`msgpack ${kind} of ${n} exceeds the cap of ${caps[kind]}`, { tooLarge: true });
  };
  const str = (n) => {
    cap("str", n);
    need(n);
    let s;
    try {
      s = utf8.decode(bytes.subarray(i, i + n));
    } catch {
      throw new MsgpackError(`msgpack str at byte ${i} is not valid UTF-8`);
    }
    i += n;
    return s;
  };
  const bin = (n) => {
    cap("bin", n);
    need(n);
    const b = bytes.slice(i, i + n);
    i += n;
    return b;
  };
  const array = (n, depth) => {
    cap("array", n);
    const out = new Array(n);
    for (let k = 0; k < n; k++) out[k] = read(depth + 1);
    return out;
  };
  const map = (n, depth) => {
    cap("map", n);
    const out = Object.create(null);
    for (let k = 0; k < n; k++) {
      const key = read(depth + 1);
      if (typeof key !== "string") throw new MsgpackError(`msgpack map key of type ${typeof key}; keys must be str`);
      out[key] = read(depth + 1);
    }
    return out;
  };
  const u = (n) => {
    need(n);
    let v;
    if (n === 1) v = BigInt(view.getUint8(i));
    else if (n === 2) v = BigInt(view.getUint16(i));
    else if (n === 4) v = BigInt(view.getUint32(i));
    else v = view.getBigUint64(i);
    i += n;
    return v;
  };
  const s = (n) => {
    need(n);
    let v;
    if (n === 1) v = BigInt(view.getInt8(i));
    else if (n === 2) v = BigInt(view.getInt16(i));
    else if (n === 4) v = BigInt(view.getInt32(i));
    else v = view.getBigInt64(i);
    i += n;
    return v;
  };
  const len = (n) => Number(u(n));
  const read = (depth) => {
    if (depth > MAX_DEPTH) throw new MsgpackError(`msgpack nests deeper than ${MAX_DEPTH}`);
    need(1);
    const b = bytes[i++];
    if (b <= 0x7f) return BigInt(b);
    if (b >= 0xe0) return BigInt(b - 0x100);
    if (b >= 0x80 && b <= 0x8f) return map(b & 0x0f, depth);
    if (b >= 0x90 && b <= 0x9f) return array(b & 0x0f, depth);
    if (b >= 0xa0 && b <= 0xbf) return str(b & 0x1f);
    switch (b) {
      case 0xc0: return null;
      case 0xc2: return false;
      case 0xc3: return true;
      case 0xc4: return bin(len(1));
      case 0xc5: return bin(len(2));
      case 0xc6: return bin(len(4));
      case 0xca: { need(4); const v = view.getFloat32(i); i += 4; return v; }
      case 0xcb: { need(8); const v = view.getFloat64(i); i += 8; return v; }
      case 0xcc: return u(1);
      case 0xcd: return u(2);
      case 0xce: return u(4);
      case 0xcf: return u(8);
      case 0xd0: return s(1);
      case 0xd1: return s(2);
      case 0xd2: return s(4);
      case 0xd3: return s(8);
      case 0xd9: return str(len(1));
      case 0xda: return str(len(2));
      case 0xdb: return str(len(4));
      case 0xdc: return array(len(2), depth);
      case 0xdd: return array(len(4), depth);
      case 0xde: return map(len(2), depth);
      case 0xdf: return map(len(4), depth);
      case 0xc7: case 0xc8: case 0xc9: case 0xd4: case 0xd5: case 0xd6: case 0xd7: case 0xd8: {
        // ext: valid msgpack, but no motionwords field is an ext; read it as an opaque value
        const n = { 0xc7: null, 0xc8: null, 0xc9: null, 0xd4: 1, 0xd5: 2, 0xd6: 4, 0xd7: 8, 0xd8: 16 }[b]
          ?? len({ 0xc7: 1, 0xc8: 2, 0xc9: 4 }[b]);
        need(1 + n);
        const ext = new Ext(view.getInt8(i), bytes.slice(i + 1, i + 1 + n));
        i += 1 + n;
        return ext;
      }
      default:
        throw new MsgpackError(`byte 0x${b.toString(16)} at ${i - 1} is not msgpack`);
    }
  };
  const value = read(0);
  if (i !== bytes.length) throw new MsgpackError(`${bytes.length - i} trailing bytes after the msgpack object`);
  return value;
}

// -- writing --------------------------------------------------------------------------

const scalar = new Encoder();
const float64 = new Encoder({ forceIntegerToFloat: true });

/** Marks a number to be written as float64 even when integer-valued (SPEC "float"). */
export class F64 {
  constructor(value) {
    this.value = value;
  }
}

/** Marks a number to be written as a msgpack int (SPEC "int"). */
export class Int {
  constructor(value) {
    this.value = value;
  }
}

function header(n, fix, b16, b32) {
  if (n < 16) return Uint8Array.of(fix | n);
  if (n < 0x10000) return Uint8Array.of(b16, n >> 8, n & 0xff);
  return Uint8Array.of(b32, (n >>> 24) & 0xff, (n >>> 16) & 0xff, (n >>> 8) & 0xff, n & 0xff);
}

/**
 * Encode a value tree to msgpack, keeping map key order. F64 -> float64; Int -> int;
 * other numbers: int when integer-valued (free-form data), else float64; BigInt -> int;
 * Uint8Array -> bin; arrays; plain objects -> maps with str keys.
 */
export function pack(value) {
  const chunks = [];
  const write = (v) => {
    if (v instanceof F64) {
      chunks.push(float64.encode(Number(v.value)));
    } else if (v instanceof Int) {
      chunks.push(packInt(BigInt(v.value)));
    } else if (typeof v === "bigint") {
      chunks.push(packInt(v));
    } else if (typeof v === "number") {
      chunks.push(Number.isInteger(v) ? packInt(BigInt(v)) : float64.encode(v));
    } else if (v === null || v === undefined || typeof v === "boolean" || typeof v === "string"
               || v instanceof Uint8Array) {
      chunks.push(scalar.encode(v ?? null));
    } else if (Array.isArray(v)) {
      chunks.push(header(v.length, 0x90, 0xdc, 0xdd));
      v.forEach(write);
    } else if (typeof v === "object") {
      const keys = Object.keys(v);
      chunks.push(header(keys.length, 0x80, 0xde, 0xdf));
      for (const k of keys) {
        chunks.push(scalar.encode(k));
        write(v[k]);
      }
    } else {
      throw new TypeError(`cannot encode a ${typeof v} as msgpack`);
    }
  };
  write(value);
  const out = new Uint8Array(chunks.reduce((n, c) => n + c.length, 0));
  let o = 0;
  for (const c of chunks) {
    out.set(c, o);
    o += c.length;
  }
  return out;
}

/** An int in its smallest msgpack form (unsigned formats for v >= 0), as the reference writes it. */
function packInt(v) {
  if (v < -(2n ** 63n) || v >= 2n ** 64n) throw new RangeError(`${v} does not fit a msgpack int`);
  const out = new DataView(new ArrayBuffer(9));
  let n;
  if (v >= 0n) {
    if (v < 0x80n) return Uint8Array.of(Number(v));
    if (v < 0x100n) { out.setUint8(0, 0xcc); out.setUint8(1, Number(v)); n = 2; }
    else if (v < 0x10000n) { out.setUint8(0, 0xcd); out.setUint16(1, Number(v)); n = 3; }
    else if (v < 0x100000000n) { out.setUint8(0, 0xce); out.setUint32(1, Number(v)); n = 5; }
    else { out.setUint8(0, 0xcf); out.setBigUint64(1, v); n = 9; }
  } else {
    if (v >= -32n) return Uint8Array.of(Number(v) & 0xff);
    if (v >= -0x80n) { out.setUint8(0, 0xd0); out.setInt8(1, Number(v)); n = 2; }
    else if (v >= -0x8000n) { out.setUint8(0, 0xd1); out.setInt16(1, Number(v)); n = 3; }
    else if (v >= -0x80000000n) { out.setUint8(0, 0xd2); out.setInt32(1, Number(v)); n = 5; }
    else { out.setUint8(0, 0xd3); out.setBigInt64(1, v); n = 9; }
  }
  return new Uint8Array(out.buffer, 0, n);
}
