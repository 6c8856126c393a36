// The package against the real daemon on loopback: a tiny index built from the demo
// library, `motionwords serve` on random ports, a held-out clip sent with Sender, its
// rankings and events read with Subscriber, and control() both ways.
//
// The daemon runs from the project's Python: $MOTIONWORDS_PYTHON, else ../../.venv/bin/python.
import assert from "node:assert/strict";
import { spawn, spawnSync } from "node:child_process";
import { existsSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { after, before, test } from "node:test";
import { fileURLToPath } from "node:url";

import { control, ControlError, Sender, Subscriber } from "../src/index.js";

const PYTHON = process.env.MOTIONWORDS_PYTHON ?? fileURLToPath(new URL("../../../.venv/bin/python", import.meta.url));
const CLI = ["-c", "import sys; from motionwords.daemon.cli import main; sys.exit(main(sys.argv[1:]))"];
const SKIP = existsSync(PYTHON) ? false : `no Python at ${PYTHON} (set MOTIONWORDS_PYTHON to the project's interpreter)`;

let work;
let daemon;
let endpoints;
let clip;

function motionwords(...args) {
  const out = spawnSync(PYTHON, [...CLI, ...args], { encoding: "utf8", timeout: 240_000 });
  assert.equal(out.status, 0, `motionwords ${args.join(" ")} failed:\n${out.stderr}`);
  return out.stdout;
}

before(async () => {
  if (SKIP) return;
  work = mkdtempSync(join(tmpdir(), "mw-js-"));
  const library = join(work, "library");
  motionwords("demo", "--write-library", library, "--variations", "2");
  motionwords("build", library, "-o", join(work, "index"), "--labels", join(library, "labels.csv"), "--quiet",
    "--scheduler", "serial", "--set", "build.n_words=32", "--set", "build.limb_words=32", "--set", "build.root_words=8",
    "--set", `build.cache_dir="${join(work, "cache")}"`);
  // A held-out clip (not in the library) as world positions, from the project's own generator.
  const code = `
import json, sys
from motionwords.clients import synth
from motionwords.protocol.kinematics import forward_kinematics
m = synth.generate(synth.ClipSpec("wave", speed=1.1, size=0.9, style=1.05, heading_deg=120.0, seed=71))
json.dump({"joints": list(m.skeleton.names), "frame_time_s": m.frame_time_s,
           "positions": forward_kinematics(m).tolist()}, sys.stdout)`;
  const out = spawnSync(PYTHON, ["-c", code], { encoding: "utf8", maxBuffer: 64 << 20 });
  assert.equal(out.status, 0, out.stderr);
  clip = JSON.parse(out.stdout);

  daemon = spawn(PYTHON, [...CLI, "serve", "--index", join(work, "index"),
    "--set", 'zmq.frames="tcp://127.0.0.1:*"', "--set", 'zmq.results="tcp://127.0.0.1:*"',
    "--set", 'zmq.control="tcp://127.0.0.1:*"', "--set", "osc.enabled=false", "--set", "osc.destinations=[]",
    "--set", "service.status_interval_s=0.1"], { stdio: ["ignore", "ignore", "pipe"] });
  endpoints = await new Promise((resolve, reject) => {
    let log = "";
    const timer = setTimeout(() => reject(new Error(`the daemon did not report its endpoints:\n${log}`)), 60_000);
    daemon.stderr.setEncoding("utf8");
    daemon.stderr.on("data", (chunk) => {
      log += chunk;
      const m = /frames (tcp:\/\/\S+), results (tcp:\/\/\S+), control (tcp:\/\/\S+?),/.exec(log);
      if (m) {
        clearTimeout(timer);
        resolve({ frames: m[1], results: m[2], control: m[3] });
      }
    });
    daemon.on("exit", (code) => reject(new Error(`the daemon exited (${code}):\n${log}`)));
  });
});

after(async () => {
  if (daemon && daemon.exitCode === null) {
    const exited = new Promise((resolve) => daemon.once("exit", resolve));
    daemon.kill("SIGTERM");
    await exited;
  }
  if (work) rmSync(work, { recursive: true, force: true });
});

test("control: ping, list_clips, params, and refusals with their reason", { skip: SKIP }, async () => {
  const opts = { endpoint: endpoints.control };
  assert.equal(await control("ping", {}, opts), "pong");
  const clips = await control("list_clips", {}, opts);
  assert.ok(new Set(clips.map((c) => c.label)).has("wave"));
  const params = await control("set_params", { enter: 0.6, min_hold_s: 0.7 }, opts);
  assert.equal(params.enter, 0.6);
  await assert.rejects(control("no_such_command", {}, opts), (err) => {
    assert.ok(err instanceof ControlError);
    assert.equal(err.reason, "unknown_command");
    assert.match(err.message, /no_such_command|fly|command/);
    return true;
  });
  await assert.rejects(control("set_params", { threshold: 0.5 }, opts), (err) => err.reason === "bad_args");
});

test("a held-out clip sent with Sender is ranked right; events and status arrive as objects", { skip: SKIP }, async () => {
  const sub = new Subscriber({ endpoint: endpoints.results, streams: ["js-stage 1"] });
  const statusSub = new Subscriber({ endpoint: endpoints.results, topics: ["status"] });
  const sender = new Sender({ endpoint: endpoints.frames, stream: "js-stage 1", joints: clip.joints, units: "cm" });
  try {
    // Subscriptions are live once a status message has come through.
    assert.ok(await statusSub.receive({ timeoutMs: 10_000 }), "no status message");
    // PUB/SUB: the sender's connection is live once the daemon lists the stream.
    for (let k = 0; ; k++) {
      await sender.send(clip.positions[k % 10], { t: k * clip.frame_time_s, seq: k });
      const streams = await control("list_streams", {}, { endpoint: endpoints.control });
      if (streams.some((s) => s.stream === "js-stage 1")) break;
      assert.ok(k < 200, "the daemon never saw the stream");
    }
    await control("reset_stream", { stream: "js-stage 1" }, { endpoint: endpoints.control });
    const t0 = 100.0; // after the probe frames: a later clock, a fresh seq 0 restarts the stream
    clip.positions.forEach((p, k) => sender.frame(p, { t: t0 + k * clip.frame_time_s, seq: k })); // all valid
    for (let k = 0; k < clip.positions.length; k++) {
      await sender.send(clip.positions[k], { t: t0 + k * clip.frame_time_s, seq: k });
    }
    const lastSeq = clip.positions.length - 1;
    const ranks = [];
    const events = [];
    let ended = false;
    for (;;) {
      const msg = await sub.receive({ timeoutMs: 10_000 });
      assert.ok(msg, `timed out with ${ranks.length} rankings`);
      if (msg.type === "rank") ranks.push(msg);
      if (msg.type === "event") events.push(msg);
      if (!ended && ranks.some((r) => r.seq >= lastSeq - 4)) {
        ended = true;
        await control("reset_stream", { stream: "js-stage 1" }, { endpoint: endpoints.control });
      }
      if (ended && events.some((e) => e.kind === "end")) break;
    }
    const votes = {};
    for (const r of ranks) if (r.results.length) votes[r.results[0].label] = (votes[r.results[0].label] ?? 0) + 1;
    const best = Object.entries(votes).sort((a, b) => b[1] - a[1])[0][0];
    assert.equal(best, "wave", JSON.stringify(votes));
    const r = ranks.at(-1);
    assert.equal(typeof r.latency_ms, "number");
    assert.ok(r.results.every((e) => e.score >= 0 && e.score <= 1 && e.start_s <= e.end_s));
    assert.deepEqual(events.map((e) => [e.kind, e.label]), [["start", "wave"], ["end", "wave"]]);
    assert.equal(events[0].event_id, events[1].event_id);
    assert.equal(events[0].duration_s, null);
    assert.ok(events[1].duration_s > 0);

    // Status messages queued since the subscription: read on to one that has seen the clip.
    let status;
    do {
      status = await statusSub.receive({ timeoutMs: 5000 });
      assert.ok(status, "no status message after the clip");
      assert.equal(status.type, "status");
    } while (status.frames_in < clip.positions.length);
    assert.equal(typeof status.drops, "object");
    assert.ok("bad_shape" in status.drops && "vmc_args" in status.drops, Object.keys(status.drops).join(","));
  } finally {
    sender.close();
    sub.close();
    statusSub.close();
  }
});

test("Sender refuses what the daemon would drop, with SPEC's reason", { skip: SKIP }, () => {
  const sender = new Sender({ endpoint: endpoints.frames, stream: "x", joints: ["a", "a"] });
  try {
    assert.throws(() => sender.frame([[0, 0, 0], [0, 1, 0]]), (err) => err.reason === "bad_joints");
    assert.throws(() => sender.frame([[0, 0, 0]], { joints: ["a"], t: Number.NaN }), (err) => err.reason === "bad_value");
    const tooLong = new Sender({ endpoint: endpoints.frames, stream: "😀".repeat(129), joints: ["a"] });
    try {
      assert.throws(() => tooLong.frame([[0, 0, 0]]), (err) => err.reason === "too_long");
      const ok = new Sender({ endpoint: endpoints.frames, stream: "😀".repeat(128), joints: ["a"] });
      ok.frame([[0, 0, 0]]); // 128 code points (256 UTF-16 units) is within the limit
      ok.close();
    } finally {
      tooLong.close();
    }
  } finally {
    sender.close();
  }
});
