"""The live order re-rank's cost: per hop in process, and the daemon's latency off and on (a measurement script).

The index is bandai1's with its ``order.npz`` (``rerank.method = "order"``, the default).
Two parts, every mode alternated in the same run so that the machine's load hits each alike:

1. in process: 16 bandai1 clips at 120 Hz (``bench_daemon.encoded_frames``' streams, decoded)
   through one ``StreamTable``, ``handle_many`` a group of 16 frames at a time, for
   ``rerank.live`` off and on (``live_events`` "reranked" and "cosine"): wall time per frame,
   and the time of ``order_live.rerank_top`` per hop (median, p99);
2. the daemon (``motionwords serve`` as a child process, as ``bench_daemon.py``): 16 streams
   x 120 Hz paced in real time for ``--seconds``, p50 / p99 / max of every rank's
   ``latency_ms`` (frame arrival to the rank's encoding, the daemon's clock), off and on,
   ``--rounds`` times each.

Usage::

    python tests/bench/live_rerank_cost.py [--seconds 4] [--rounds 2] [--quick]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine  # noqa: E402
from bench_daemon import BANDAI, PORTS, encoded_frames, free_ports, latency_run  # noqa: E402

from motionwords.clients.schedule import load_sources  # noqa: E402
from motionwords.daemon import streams  # noqa: E402
from motionwords.daemon.build import build_index  # noqa: E402
from motionwords.daemon.config import load_config  # noqa: E402
from motionwords.daemon.loaded_index import Engine  # noqa: E402
from motionwords.daemon.stream_table import StreamTable  # noqa: E402
from motionwords.protocol import wire  # noqa: E402

#: Modes: (name, rerank.live, rerank.live_events).
MODES = (("off", False, "reranked"), ("on, events reranked", True, "reranked"), ("on, events cosine", True, "cosine"))


def in_process(engine: Engine, frames: list[list[list[bytes]]], n_frames: int) -> dict[str, tuple]:
    """Per mode: (us per frame, rerank_top us per hop: median, p99, hops)."""
    decoded = [[wire.decode(stream[i]) for stream in frames] for i in range(n_frames)]
    hop_us: list[float] = []
    inner = streams.rerank_top

    def timed(*a, **k):
        t0 = time.perf_counter_ns()
        out = inner(*a, **k)
        hop_us.append((time.perf_counter_ns() - t0) / 1e3)
        return out

    streams.rerank_top = timed  # type: ignore[assignment]  # bench only: the hop's re-rank, timed
    results: dict[str, list] = {name: [] for name, *_ in MODES}
    hops: dict[str, list[float]] = {name: [] for name, *_ in MODES}
    try:
        for _ in range(3):  # interleaved rounds
            for name, live, events in MODES:
                table = StreamTable(engine, load_config(None, {"rerank.live": live, "rerank.live_events": events}))
                hop_us.clear()
                t0 = time.perf_counter()
                for group in decoded:
                    table.handle_many([(f, f.t) for f in group])
                results[name].append((time.perf_counter() - t0) * 1e6 / (n_frames * len(frames)))
                hops[name] += hop_us
    finally:
        streams.rerank_top = inner  # type: ignore[assignment]
    out = {}
    for name, *_ in MODES:
        h = np.array(hops[name]) if hops[name] else np.array([np.nan])
        out[name] = (min(results[name]), float(np.median(h)), float(np.percentile(h, 99)), len(hops[name]) // 3)
    return out


def start(index: Path, live: bool, events: str) -> subprocess.Popen:
    return machine.start_serve(index, PORTS, "streams.max_frame_rate_hz=1000000.0",
                               f"rerank.live={'true' if live else 'false'}", f'rerank.live_events="{events}"')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="2 s runs, one round")
    args = parser.parse_args()
    if args.quick:
        args.seconds, args.rounds = 2.0, 1
    print(machine.describe())
    PORTS.update(zip(("frames", "results", "control"), free_ports(3)))
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        config = load_config(None, {"build.cache_dir": str(work / "cache")})
        index = work / "index"
        build_index([BANDAI], index, config.build, labels_csv=BANDAI / "labels.csv", progress=None,
                    rerank=config.rerank)
        engine = Engine.load(index)
        if engine.order is None:
            raise SystemExit("the index has no order.npz (rerank.method must be \"order\")")
        sources = load_sources(sorted(BANDAI.glob("*.bvh"))[:16])
        n_frames = int(args.seconds * 120) + 1
        frames = encoded_frames(sources, 16, n_frames)
        print(f"\nin process, 16 streams x {n_frames} frames at 120 Hz, handle_many per group of 16, best of 3:")
        for name, (us, med, p99, n_hops) in in_process(engine, frames, n_frames).items():
            print(f"  {name:<22} {us:6.1f} us/frame; rerank_top per hop median {med:6.0f} us, p99 {p99:6.0f} us "
                  f"({n_hops} hops)")
        print(f"\ndaemon, 16 x 120 Hz paced, {args.seconds:g} s per run, rank latency_ms:")
        ctx = zmq.Context()
        try:
            for r in range(args.rounds):
                for _name, live, events in MODES[:2]:  # the daemon's events do not change its cost
                    proc = start(index, live, events)
                    try:
                        lat = latency_run(ctx, frames, args.seconds)
                    finally:
                        proc.terminate()
                        proc.wait(10)
                    q = np.percentile(lat, [50, 99, 100]) if lat else [float("nan")] * 3
                    print(f"  round {r + 1} {'on' if live else 'off':<4} {len(lat):5d} ranks: p50 {q[0]:.3f} ms, "
                          f"p99 {q[1]:.3f} ms, max {q[2]:.3f} ms   [{machine.load_note()}]", flush=True)
        finally:
            ctx.term()


if __name__ == "__main__":
    main()
