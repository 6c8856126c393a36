"""Benchmark (not a test): what the stage view costs at 16 streams x 120 Hz, and how fast ranks reach a page.

Starts ``motionwords serve`` as a child process on loopback ports and paces 16 generated
performers at 120 Hz in real time, then:

1. skeleton topic: the daemon's CPU (``/proc``, all its threads) over the paced run with
   ``service.skeleton_topic`` off and on: the cost of republishing every stream's canonical
   pose at the analysis rate (30 Hz, 480 messages/s for 16 streams);
2. the view: ``motionwords view`` as a second child process, one page connected (headless
   chromium through Playwright when ``/usr/bin/chromium`` and Playwright are there, else a
   ``websockets`` reader), its CPU over the paced run, and the rank-to-page latency: the
   page's receive time of each rank against the time the same rank reached a ZeroMQ SUB of
   this process on the daemon's results socket (one machine clock; the SUB sees the rank
   about 0.1 ms after the daemon publishes it).

Usage::

    python tests/bench/bench_view.py [--index INDEX] [--seconds 15]

Without ``--index`` it builds one from the demo library. Figures are printed, never
asserted: this machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402
from bench_daemon import PORTS, cpu_s, encoded_frames  # noqa: E402

from motionwords.clients import synth  # noqa: E402
from motionwords.clients.schedule import load_sources  # noqa: E402
from motionwords.protocol import wire  # noqa: E402
from motionwords.protocol.bvh import write_bvh  # noqa: E402

VIEW_PORT = 25780
N_STREAMS = 16


def build(args, work: Path) -> Path:
    from motionwords.daemon.build import build_index
    from motionwords.daemon.config import load_config

    if args.index:
        return Path(args.index)
    library = work / "demo"
    synth.write_library(library, synth.library_specs(4))
    index = work / "index"
    config = load_config(None, {"build.cache_dir": str(work / "cache")})
    build_index([library], index, config.build, labels_csv=library / "labels.csv", progress=None)
    return index


def sources_120(work: Path):
    out = work / "queries"
    out.mkdir(exist_ok=True)
    for k, spec in enumerate(synth.query_specs(seed=1) + synth.query_specs(seed=2)):
        write_bvh(out / f"q{k:02d}.bvh", synth.generate(replace(spec, rate_hz=120.0)))
    return load_sources(sorted(out.glob("*.bvh")))


def start_daemon(index: Path, skeleton_topic: bool) -> subprocess.Popen:
    return machine.start_serve(index, PORTS, f"service.skeleton_topic={'true' if skeleton_topic else 'false'}")


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def paced_run(ctx, frames, seconds: float, pids: list[int]) -> tuple[dict, list, dict]:
    """Send every stream's frames at 120 Hz; returns SUB receipt times, CPU seconds per pid, counts."""
    sub = ctx.socket(zmq.SUB)
    for topic in (wire.RANK_TOPIC_PREFIX, b"skeleton/"):
        sub.setsockopt(zmq.SUBSCRIBE, topic)
    sub.connect(f"tcp://127.0.0.1:{PORTS['results']}")
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 100_000)
    pub.connect(f"tcp://127.0.0.1:{PORTS['frames']}")
    time.sleep(0.5)  # bench only: let both connections settle before the clock starts
    n = min(int(seconds * 120), len(frames[0]))
    seen: dict[tuple[str, int], float] = {}
    counts = {"rank": 0, "skeleton": 0}
    warm = int(2 * 120)  # the first 2 s open the streams: CPU is counted after them
    cpu_before = None
    t0 = time.perf_counter()
    for i in range(n):
        if i == warm:
            cpu_before = [cpu_s(pid)[1] for pid in pids]
            t_cpu = time.perf_counter()
        due = t0 + i / 120.0
        while (now := time.perf_counter()) < due:
            if sub.poll(max(0, int((due - now) * 1000))):
                while True:
                    try:
                        parts = sub.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    if parts[0].startswith(wire.RANK_TOPIC_PREFIX):
                        msg = wire.decode(parts)
                        seen[(msg.stream, msg.seq)] = time.time()
                        counts["rank"] += 1
                    else:
                        counts["skeleton"] += 1
        for stream in frames:
            pub.send_multipart(stream[i])
    elapsed = time.perf_counter() - t_cpu
    cpu = [(cpu_s(pid)[1] - b) / elapsed for pid, b in zip(pids, cpu_before)]
    sub.close(0)
    pub.close(0)
    return seen, cpu, counts


class Page:
    """A page on the view: headless chromium when possible, else a websockets reader."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.kind = "websockets reader"
        self.received: list[tuple[str, int, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._ready = threading.Event()
        self._thread.start()
        self._ready.wait(30)

    def _run(self) -> None:
        try:
            from playwright.sync_api import sync_playwright

            if not Path("/usr/bin/chromium").exists() or os.environ.get("MW_BENCH_READER") == "ws":
                raise ImportError("no chromium, or a websockets reader asked for")
        except ImportError:
            asyncio.run(self._ws_reader())
            return
        self.kind = "headless chromium"
        with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                profile, executable_path="/usr/bin/chromium", headless=True, viewport={"width": 1600, "height": 1000},
                args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                      "--disable-component-update", "--disable-sync", "--no-first-run"])
            page = browser.new_page()
            page.goto(self.url)
            self._ready.set()
            while not self._stop.is_set():
                page.wait_for_timeout(200)
            self.received = [tuple(r) for r in page.evaluate("window.mwRankLog")]
            self.kind += f", {page.evaluate('window.mwDrawMs'):.1f} ms per drawn frame"
            browser.close()

    async def _ws_reader(self) -> None:
        import websockets

        async with websockets.connect(self.url.replace("http", "ws") + "ws", max_size=None) as ws:
            self._ready.set()
            while not self._stop.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                t = time.time() * 1000.0
                m = json.loads(text)
                if m["type"] == "rank":
                    self.received.append((m["stream"], m["seq"], t))

    def close(self) -> list[tuple[str, int, float]]:
        self._stop.set()
        self._thread.join(30)
        return self.received


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--index")
    parser.add_argument("--seconds", type=float, default=15.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        index = build(args, work)
        frames = encoded_frames(sources_120(work), N_STREAMS, int(args.seconds * 120) + 1)
        ctx = zmq.Context()
        print(f"{N_STREAMS} streams x 120 Hz, {args.seconds:.0f} s paced, CPU counted after the first 2 s "
              f"({os.cpu_count()} cores)")
        for topic in (False, True):
            daemon = start_daemon(index, topic)
            try:
                _, (cpu,), counts = paced_run(ctx, frames, args.seconds, [daemon.pid])
            finally:
                stop(daemon)
            print(f"  daemon, skeleton_topic={'on ' if topic else 'off'}: {100 * cpu:5.1f} % of a core "
                  f"({1e6 * cpu / (N_STREAMS * 120):.1f} us per frame); received {counts['rank']} ranks, "
                  f"{counts['skeleton']} skeletons")
        daemon = start_daemon(index, True)
        view = subprocess.Popen([sys.executable, "-m", "motionwords.daemon.cli", "view", "--index", str(index),
                                 "--listen", f"127.0.0.1:{VIEW_PORT}",
                                 "--results", f"tcp://127.0.0.1:{PORTS['results']}",
                                 "--control", f"tcp://127.0.0.1:{PORTS['control']}"],
                                stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(2.0)
            page = Page(f"http://127.0.0.1:{VIEW_PORT}/")
            seen, (cpu_daemon, cpu_view), counts = paced_run(ctx, frames, args.seconds, [daemon.pid, view.pid])
            received = page.close()
        finally:
            stop(view)
            stop(daemon)
        delays = np.array([t_ms - 1000.0 * seen[(s, q)] for s, q, t_ms in received if (s, q) in seen])
        print(f"  view (motionwords view, one page: {page.kind}): {100 * cpu_view:5.1f} % of a core; "
              f"daemon meanwhile {100 * cpu_daemon:5.1f} %")
        if delays.size:
            print(f"  rank -> page: {delays.size} ranks, p50 {np.percentile(delays, 50):.1f} ms, "
                  f"p99 {np.percentile(delays, 99):.1f} ms, max {delays.max():.1f} ms "
                  f"(from the SUB's receipt of the rank)")
        else:
            print("  rank -> page: no rank matched")
        ctx.term()


if __name__ == "__main__":
    main()
