"""Soak (not a test; CI does not run it): a daemon process under 16 live streams and random
faults for a bounded time, reporting whether anything grows or degrades.

Streams are library clips replayed in real time (30 or 120 Hz, looped, seq and t going on).
Every ``--fault-every-s`` one fault is drawn (seeded): a garbage burst on ZeroMQ and OSC, a
clock jump forward or a step back (seq rising), a huge time (1e21), a rig switch (joint names
renamed), a rate switch (30 <-> 120 Hz), a sender restart (new socket, seq and t from 0), a
reload of the good index, a reload of a broken one. Every ``--report-s`` it prints frames in
and out, drops by reason (in that interval), ranking latency p50/p99 (the daemon's
``latency_ms`` and end to end, send to arrival), the share of rankings whose top-1 is the
stream's label, the daemon's RSS and open file descriptors; at the end the same from first
to last report, so growth shows.

Usage::

    python tests/bench/soak.py [--minutes 10] [--index INDEX --library DIR] [--streams 16] [--seed 0]

Without ``--index`` it generates the demo library and builds its index in a temporary folder.
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import heapq
import os
import random
import shutil
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))
from faults_support import DaemonProcess, Motion, percentile  # noqa: E402

from motionwords.clients import synth  # noqa: E402
from motionwords.protocol import osc, wire  # noqa: E402
from motionwords.protocol.messages import PROTOCOL_VERSION, Frame, Rank  # noqa: E402

FAULTS = ("garbage", "jump_forward", "step_back", "huge_time", "rig_switch", "rate_switch", "sender_restart",
          "reload", "reload_broken")


class Performer:
    """One stream: a clip looped in real time on its own PUB, with faults applied to it."""

    def __init__(self, ctx: zmq.Context, endpoint: str, stream: str, motion: Motion, label: str) -> None:
        self.ctx, self.endpoint, self.stream, self.label = ctx, endpoint, stream, label
        self.motions = {30: motion, 120: motion.at_rate(120.0)}
        self.rate = 30
        self.i = 0  # frames sent at this rate since the last switch
        self.seq = 0
        self.t0 = 0.0  # stream clock of frame i = t0 + i / rate
        self.joints = motion.joints
        self.next_due = time.perf_counter()
        self.sock = self._connect()

    def _connect(self) -> zmq.Socket:
        sock = self.ctx.socket(zmq.PUB)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SNDHWM, 10_000)
        sock.connect(self.endpoint)
        return sock

    def send_next(self, sent: dict) -> None:
        motion = self.motions[self.rate]
        frame = Frame(stream=self.stream, seq=self.seq, t=self.t0 + self.i / self.rate,
                      positions=motion.positions[self.i % len(motion.positions)], joints=self.joints)
        try:
            self.sock.send_multipart(wire.encode(frame), zmq.NOBLOCK)
            sent[(self.stream, self.seq)] = time.perf_counter()
        except zmq.Again:
            pass
        self.seq += 1
        self.i += 1
        self.next_due += 1.0 / self.rate

    @property
    def t(self) -> float:
        return self.t0 + self.i / self.rate

    def clock_offset(self, delta_s: float) -> None:
        self.t0 += delta_s

    def switch_rate(self) -> None:
        t = self.t
        self.rate = 120 if self.rate == 30 else 30
        self.t0, self.i = t, 0

    def switch_rig(self) -> None:
        base = self.motions[30].joints
        self.joints = base if self.joints != base else tuple(f"alt:{j}" for j in base)

    def restart(self) -> None:
        self.sock.close(linger=0)
        self.sock = self._connect()
        self.seq, self.i, self.t0 = 0, 0, 0.0

    def close(self) -> None:
        self.sock.close(linger=0)


class Results(threading.Thread):
    """The results subscriber: per-interval latencies, top-1 hits and counts."""

    def __init__(self, ctx: zmq.Context, endpoint: str, labels: dict[str, str], sent: dict) -> None:
        super().__init__(daemon=True)
        self.sock = ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, 0)
        self.sock.setsockopt(zmq.SUBSCRIBE, wire.RANK_TOPIC_PREFIX)
        self.sock.setsockopt(zmq.SUBSCRIBE, wire.EVENT_TOPIC_PREFIX)
        self.sock.connect(endpoint)
        self.labels, self.sent = labels, sent
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.reset()
        self.n_ranks_total = 0
        self.n_events_total = 0

    def reset(self) -> dict:
        with self.lock:
            out = getattr(self, "interval", None)
            self.interval = {"latency_ms": [], "e2e_ms": [], "right": 0, "ranked": 0, "events": 0,
                             "streams": set()}
        return out

    def run(self) -> None:
        while not self.stop_event.is_set():
            if not self.sock.poll(100):
                continue
            while True:
                try:
                    parts = self.sock.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                now = time.perf_counter()
                msg = wire.decode(parts)
                with self.lock:
                    if isinstance(msg, Rank):
                        self.n_ranks_total += 1
                        iv = self.interval
                        iv["latency_ms"].append(msg.latency_ms)
                        sent_at = self.sent.pop((msg.stream, msg.seq), None)
                        if sent_at is not None:
                            iv["e2e_ms"].append((now - sent_at) * 1000.0)
                        if msg.results:
                            iv["ranked"] += 1
                            iv["right"] += msg.results[0].label == self.labels.get(msg.stream)
                        iv["streams"].add(msg.stream)
                    else:
                        self.n_events_total += 1
                        self.interval["events"] += 1
        self.sock.close(linger=0)


class Garbage:
    """Bursts of junk on one ZeroMQ PUB and one UDP socket."""

    def __init__(self, ctx: zmq.Context, endpoint: str, osc_address: tuple[str, int], motion: Motion) -> None:
        self.pub = ctx.socket(zmq.PUB)
        self.pub.setsockopt(zmq.LINGER, 0)
        self.pub.connect(endpoint)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.osc_address = osc_address
        base = {"v": PROTOCOL_VERSION, "type": "frame", "stream": "junk", "seq": 0, "t": 0.0,
                "joints": list(motion.joints), "pos": motion.positions[0].astype("<f4").tobytes()}
        self.zmq_junk = [[b"frame/junk", os.urandom(100)], [b"frame/junk", msgpack.packb({**base, "seq": -1})],
                         [b"frame/junk", msgpack.packb({**base, "pos": b"\0" * 8})], [b"frame/junk"],
                         [b"frame/junk", msgpack.packb({**base, "v": "7.0"})]]
        good = osc.frame_bundle(Frame("osc-junk", 0, 0.0, motion.positions[0], motion.joints))
        self.osc_junk = [os.urandom(200), good[: len(good) // 2], b"#bundle\0" + os.urandom(40)]
        self.n_sent = 0

    def burst(self, rng: random.Random, n: int) -> None:
        for k in range(n):
            parts = rng.choice(self.zmq_junk) if k % 3 else wire.encode(
                Frame(f"junk-{rng.randrange(10**9)}", 0, 0.0, np.zeros((3, 3), np.float32) + 1.0 + k,
                      ("a", "b", "c")))
            try:
                self.pub.send_multipart(parts, zmq.NOBLOCK)
            except zmq.Again:
                pass
            try:
                self.udp.sendto(rng.choice(self.osc_junk), self.osc_address)
            except OSError:
                pass
            self.n_sent += 2

    def close(self) -> None:
        self.pub.close(linger=0)
        self.udp.close()


def _broken_index(index: Path, work: Path) -> Path:
    broken = work / "broken.index"
    if not broken.exists():
        shutil.copytree(index, broken)
        text = (broken / "manifest.json").read_bytes()
        (broken / "manifest.json").write_bytes(text[: len(text) // 2])
    return broken


def build(args: argparse.Namespace, work: Path) -> tuple[Path, Path]:
    if args.index:
        if not args.library:
            raise SystemExit("--index needs --library (the clips to stream)")
        return Path(args.index), Path(args.library)
    from motionwords.daemon.build import build_index
    from motionwords.daemon.config import load_config

    library = work / "library"
    synth.write_library(library, synth.library_specs(n_variations=2, seed=0))
    index = work / "demo.index"
    config = load_config(None, {"build.cache_dir": str(work / "cache"), "build.n_words": 64})
    build_index([library], index, config.build, labels_csv=library / "labels.csv", progress=None)
    return index, library


def _labels(library: Path) -> dict[str, str]:
    import csv

    path = library / "labels.csv"
    if not path.exists():
        return {p.stem: p.stem.split("_")[0] for p in library.glob("*.bvh")}
    with open(path, newline="") as fh:
        return {Path(row["file"]).stem: row["label"] for row in csv.DictReader(fh)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="how long (default 10)")
    parser.add_argument("--streams", type=int, default=16)
    parser.add_argument("--fault-every-s", type=float, default=2.0)
    parser.add_argument("--report-s", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--faults", default=",".join(FAULTS),
                        help=f"comma-separated kinds to draw from (default all: {','.join(FAULTS)}; '' for none)")
    parser.add_argument("--index", help="index directory (with --library: the BVH clips to stream)")
    parser.add_argument("--library")
    args = parser.parse_args(argv)
    kinds = [k for k in args.faults.split(",") if k]
    if set(kinds) - set(FAULTS):
        parser.error(f"unknown fault kinds {sorted(set(kinds) - set(FAULTS))}; known: {', '.join(FAULTS)}")
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="motionwords-soak-"))
    daemon = None
    ctx = zmq.Context()
    performers: list[Performer] = []
    try:
        index, library = build(args, work)
        broken = _broken_index(index, work)
        labels_by_clip = _labels(library)
        clips = sorted(library.glob("*.bvh"))
        daemon = DaemonProcess(index, work / "daemon", settings={"service.status_interval_s": "1.0",
                                                                 "service.log_level": '"WARNING"'}).start()
        sent: dict = {}
        labels = {}
        for k in range(args.streams):
            clip = clips[k % len(clips)]
            stream = f"soak-{k:02d}"
            labels[stream] = labels_by_clip.get(clip.stem, clip.stem)
            performers.append(Performer(ctx, daemon.endpoint("frames"), stream, Motion.from_bvh(clip), labels[stream]))
        results = Results(ctx, daemon.endpoint("results"), labels, sent)
        results.start()
        garbage = Garbage(ctx, daemon.endpoint("frames"), daemon.osc, performers[0].motions[30])
        faults: Counter[str] = Counter()
        interval_faults: Counter[str] = Counter()
        reload_failures: Counter[str] = Counter()
        print(f"soak: {args.streams} streams, {args.minutes:g} min, a fault every {args.fault_every_s:g} s, "
              f"seed {args.seed}; daemon pid {daemon.pid}, index {index}", flush=True)
        print(f"{'min':>5} {'in/s':>6} {'out/s':>6} {'p50ms':>6} {'p99ms':>6} {'e2e99':>6} {'top1':>5} "
              f"{'strm':>4} {'RSS MB':>7} {'fds':>4}  faults | drops", flush=True)
        t_start = time.perf_counter()
        t_end = t_start + args.minutes * 60.0
        next_fault = t_start + args.fault_every_s
        next_report = t_start + args.report_s
        last_status = daemon.ctl("status").result
        last_report_t = t_start
        rows = []
        heap = [(p.next_due, k) for k, p in enumerate(performers)]
        heapq.heapify(heap)
        while True:
            now = time.perf_counter()
            if now >= t_end:
                break
            due, k = heap[0]
            if due > now:
                time.sleep(min(due - now, 0.005))
                continue
            heapq.heappop(heap)
            p = performers[k]
            p.send_next(sent)
            heapq.heappush(heap, (p.next_due, k))
            if kinds and now >= next_fault:
                next_fault = now + args.fault_every_s
                kind = rng.choice(kinds)
                victim = rng.choice(performers)
                if kind == "garbage":
                    garbage.burst(rng, 500)
                elif kind == "jump_forward":
                    victim.clock_offset(10 ** rng.uniform(1, 9))
                elif kind == "step_back":
                    victim.clock_offset(-(10 ** rng.uniform(0.5, 3)))
                elif kind == "huge_time":
                    saved = victim.t0
                    victim.clock_offset(1e21)
                    victim.send_next(sent)
                    victim.t0 = saved
                elif kind == "rig_switch":
                    victim.switch_rig()
                elif kind == "rate_switch":
                    victim.switch_rate()
                    victim.next_due = time.perf_counter()
                elif kind == "sender_restart":
                    victim.restart()
                else:
                    reply = daemon.ctl("reload", timeout_ms=10_000,
                                       **({"path": str(broken)} if kind == "reload_broken" else {}))
                    if reply.ok == (kind == "reload_broken"):
                        reload_failures[kind] += 1  # a good reload refused, or a broken one taken
                if kind in ("rate_switch",):
                    heap = [(q.next_due, j) for j, q in enumerate(performers)]
                    heapq.heapify(heap)
                faults[kind] += 1
                interval_faults[kind] += 1
            if now >= next_report:
                next_report = now + args.report_s
                status = daemon.ctl("status").result
                iv = results.reset()
                span = now - last_report_t
                drops = {k: v - last_status["drops"].get(k, 0) for k, v in status["drops"].items()
                         if v - last_status["drops"].get(k, 0)}
                row = {"min": (now - t_start) / 60, "in": (status["frames_in"] - last_status["frames_in"]) / span,
                       "out": (status["frames_out"] - last_status["frames_out"]) / span,
                       "p50": percentile(iv["latency_ms"], 50), "p99": percentile(iv["latency_ms"], 99),
                       "e2e99": percentile(iv["e2e_ms"], 99),
                       "top1": iv["right"] / iv["ranked"] if iv["ranked"] else float("nan"),
                       "streams": status["n_streams"], "rss": daemon.rss_kb() / 1024, "fds": daemon.n_fds()}
                rows.append(row)
                fault_text = " ".join(f"{k}:{v}" for k, v in sorted(interval_faults.items()))
                drop_text = " ".join(f"{k}:{v}" for k, v in sorted(drops.items(), key=lambda kv: -kv[1]))
                print(f"{row['min']:5.1f} {row['in']:6.0f} {row['out']:6.0f} {row['p50']:6.2f} {row['p99']:6.2f} "
                      f"{row['e2e99']:6.1f} {row['top1']:5.2f} {row['streams']:4d} {row['rss']:7.1f} "
                      f"{row['fds']:4d}  {fault_text} | {drop_text}", flush=True)
                interval_faults.clear()
                last_status, last_report_t = status, now
                if len(sent) > 100_000:  # frames whose ranking never came (no rank for that seq): forget them
                    sent.clear()
        status = daemon.ctl("status").result
        results.stop_event.set()
        results.join(5)
        alive = daemon.alive()
        code = daemon.stop()
        garbage.close()
        by_kind = ", ".join(f"{k} {v}" for k, v in sorted(faults.items()))
        print(f"\nsoak done: {sum(faults.values())} faults ({by_kind})")
        print(f"daemon: alive to the end {alive}, exit code on SIGTERM {code}; frames in {status['frames_in']}, "
              f"rankings out {status['frames_out']}, rankings received {results.n_ranks_total}, "
              f"events received {results.n_events_total}; reloads answered wrongly {dict(reload_failures) or 0}")
        print(f"drops over the run: {', '.join(f'{k} {v}' for k, v in sorted(status['drops'].items()) if v)}")
        print(f"counts over the run: {', '.join(f'{k} {v}' for k, v in sorted(status['counts'].items()) if v)}")
        if len(rows) >= 2:
            first, last = rows[0], rows[-1]
            print(f"RSS {first['rss']:.1f} MB at {first['min']:.1f} min -> {last['rss']:.1f} MB at {last['min']:.1f} "
                  f"min (max {max(r['rss'] for r in rows):.1f}); fds {first['fds']} -> {last['fds']} "
                  f"(max {max(r['fds'] for r in rows)}); latency p99 per interval max "
                  f"{max(r['p99'] for r in rows):.2f} ms, median {float(np.median([r['p99'] for r in rows])):.2f} ms")
        log_tail = [line for line in daemon.log_text().splitlines() if " ERROR " in line]
        print(f"daemon log: {len(log_tail)} ERROR lines" + (f"; first: {log_tail[0][:200]}" if log_tail else ""))
    finally:
        for p in performers:
            p.close()
        if daemon is not None and daemon.alive():
            daemon.stop()
        ctx.destroy(linger=0)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
