"""Profile (not a test): where the daemon's time goes under N streams x 120 Hz (issue 14, ingest).

For each stream count in ``--streams`` (default 16 and 64) a driver child process paces that
many streams at 120 Hz over ZeroMQ for ``--seconds`` (bench_ingest's frames and pacing: the
bandai1 clips' poses, all streams' frame i sent together) and counts the ranks it gets back,
while the daemon is profiled in one of two ways (``--mode``):

- ``cprofile``: the daemon's ``Service`` runs in this process, its loop thread under
  cProfile from bind to stop (startup and the index load excluded; idle polling shows as
  ``zmq.sugar.poll``). Deterministic, but it adds a fixed cost to every Python call, so
  many small calls look dearer than they are;
- ``sample``: ``motionwords serve`` runs as a child process, unprofiled, and py-spy samples
  its Python stacks (``--rate`` Hz, idle frames included) for the whole paced run: the
  true shares, without cProfile's inflation (needs ``py-spy`` on PATH or ``--py-spy``;
  skipped with a note when absent).

Prints, per run: frames in and ranks out, the driver's latencies, then the top ``--top``
functions by own time and by cumulative time, each as a share of the run and in us per frame
taken. Usage::

    python tests/bench/profile_live.py [--streams 16,64] [--seconds 5] [--mode cprofile,sample]
    python tests/bench/profile_live.py --quick        # 16 and 64 streams, 3 s, cProfile only
    python tests/bench/profile_live.py --quick --streams 16 --flat-out   # bench_ingest's sustained run
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import json
import os
import pstats
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_daemon  # noqa: E402
import bench_ingest  # noqa: E402
import machine  # noqa: E402

from motionwords.clients.schedule import load_sources  # noqa: E402
from motionwords.protocol import wire  # noqa: E402


def _sources(library: Path) -> list:
    return load_sources(sorted(library.glob("*.bvh"))[:16])


# --------------------------------------------------------------------------- driver (child)

def drive(library: Path, n_streams: int, seconds: float, ports: list[int], flat_out: bool = False) -> None:
    """Child process: pace n_streams x 120 Hz at the daemon on ``ports``; print one JSON line.

    ``flat_out``: instead, send bench_ingest's throughput frames (n_streams streams, frame i of
    every stream together) as fast as the daemon takes them, as its sustained-rate run does.
    """
    bench_daemon.PORTS.update(frames=ports[0], results=ports[1], control=ports[2])
    ctx = zmq.Context()
    if flat_out:
        n_frames = int(seconds * 120 * 8)
        encoded = [[wire.encode(f) for f in s]
                   for s in bench_ingest.frames_of(_sources(library), n_streams, n_frames, "tp-")]
        fps, drops, _ = bench_daemon.throughput_run(ctx, encoded, seconds, os.getppid())
        ctx.term()
        print(json.dumps({"flat_out": True, "fps": fps, "drops": drops}), flush=True)
        return
    frames = bench_ingest.frames_of(_sources(library), n_streams, int(seconds * 120) + 1, f"prof{n_streams}-")
    r = bench_ingest.latency_run(ctx, frames, seconds, pid=os.getpid())
    ctx.term()
    print(json.dumps({k: r[k] for k in ("ranks", "daemon", "e2e", "sent", "processed", "drops", "catch_up_s")}),
          flush=True)


def _run_driver(library: Path, n_streams: int, seconds: float, flat_out: bool = False) -> dict:
    ports = [bench_daemon.PORTS[k] for k in ("frames", "results", "control")]
    out = subprocess.run([sys.executable, __file__, "--drive", str(library), str(n_streams), str(seconds),
                          *map(str, ports), *(["--flat-out"] if flat_out else [])],
                         capture_output=True, text=True, timeout=seconds + 200)
    if out.returncode != 0:
        raise SystemExit(f"driver failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _config_overrides(max_streams: int) -> dict:
    p = bench_daemon.PORTS
    return {"zmq.frames": f"tcp://127.0.0.1:{p['frames']}", "zmq.results": f"tcp://127.0.0.1:{p['results']}",
            "zmq.control": f"tcp://127.0.0.1:{p['control']}", "osc.enabled": False, "osc.destinations": [],
            "limits.max_streams": max_streams, "streams.max_frame_rate_hz": 1e6,
            "streams.idle_timeout_s": 2.0, "service.log_level": "WARNING"}


# --------------------------------------------------------------------------- cProfile (in process)

def cprofile_run(index: Path, library: Path, n_streams: int, seconds: float,
                 flat_out: bool = False) -> tuple[dict, pstats.Stats, int]:
    """The daemon's Service in a thread of this process under cProfile; the driver a child."""
    from motionwords.daemon.config import load_config
    from motionwords.daemon.service import Service

    ports = bench_daemon.free_ports(3)
    bench_daemon.PORTS.update(frames=ports[0], results=ports[1], control=ports[2])
    service = Service(load_config(None, _config_overrides(4 * n_streams + 16)), index)
    profiler = cProfile.Profile()
    ready = threading.Event()
    failure: list[BaseException] = []

    def serve() -> None:
        try:
            profiler.runcall(service.run, ready)
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            failure.append(exc)
            ready.set()

    thread = threading.Thread(target=serve, name="service")
    thread.start()
    ready.wait(60)
    try:
        result = _run_driver(library, n_streams, seconds, flat_out)
    finally:
        service.request_stop()
        thread.join(30)
    if failure:
        raise failure[0]
    return result, pstats.Stats(profiler), int(service.frames_in)


def _short(filename: str) -> str:
    for marker in ("motionwords/", "site-packages/", "lib/python3"):
        if marker in filename:
            return filename.split(marker, 1)[1]
    return filename if len(filename) < 50 else "..." + filename[-47:]


def print_cprofile(stats: pstats.Stats, units: int, top: int, unit: str = "frame taken",
                   total: float | None = None, what: str = "the service loop") -> None:
    """Top functions by own and cumulative time: share of ``total`` (default: ``run``'s), us per unit."""
    raw = stats.stats  # type: ignore[attr-defined]  # {(file, line, name): (cc, nc, tt, ct, callers)}
    if total is None:
        # The service loop's busy time: run's cumulative less the time it sat in poll (idle).
        run = max((ct for (_, _, name), (_, _, _, ct, _) in raw.items() if name == "run"), default=0.0)
        idle = sum(tt for (f, _, name), (_, _, tt, _, _) in raw.items() if name == "poll" and "zmq" in f)
        total = (run - idle) or sum(tt for (_, _, tt, _, _) in raw.values())
        what = f"{what}'s busy time ({run:.2f} s in all, {idle:.2f} s of it idle in zmq poll)"
    # Not listed: zmq's poll (the idle time, said above) and what encloses the whole busy time.
    rows = [(f"{name} ({_short(f)}:{line})", nc, tt, ct) for (f, line, name), (_, nc, tt, ct, _) in raw.items()
            if not (name == "poll" and "zmq" in f) and ct < 0.995 * total]
    for title, key in (("own time (tottime)", 2), ("cumulative time", 3)):
        print(f"  top {top} by {title}; share of {what}: {total:.2f} s; us per {unit}:")
        print(f"    {'share':>6} {'us':>8} {'calls':>8}  function")
        for name, nc, tt, ct in sorted(rows, key=lambda r: -r[key])[:top]:
            v = tt if key == 2 else ct
            print(f"    {v / total:6.1%} {v / max(units, 1) * 1e6:8.1f} {nc:8d}  {name}")


# --------------------------------------------------------------------------- sampling (py-spy)

def sample_run(index: Path, library: Path, n_streams: int, seconds: float, py_spy: str, rate: int,
               work: Path, flat_out: bool = False) -> tuple[dict, list[tuple[list[str], int]], int] | None:
    ports = bench_daemon.free_ports(4)
    bench_daemon.PORTS.update(frames=ports[0], results=ports[1], control=ports[2])
    proc = bench_ingest.start_daemon(index, ports[3], max_streams=4 * n_streams + 16)
    raw = work / f"spy{n_streams}.txt"
    try:
        ctx = zmq.Context()
        before = bench_daemon.status(ctx)["frames_in"]
        # py-spy samples the whole driver run (settle, paced frames, the drain of a daemon that
        # fell behind) and is stopped with SIGINT (it then writes its file).
        spy = subprocess.Popen([py_spy, "record", "--pid", str(proc.pid), "--rate", str(rate), "--format", "raw",
                                "--output", str(raw), "--idle", "--nonblocking"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        result = _run_driver(library, n_streams, seconds, flat_out)
        frames = bench_daemon.status(ctx)["frames_in"] - before
        spy.send_signal(signal.SIGINT)
        _, err = spy.communicate(timeout=60)
        ctx.term()
    finally:
        proc.terminate()
        proc.wait(10)
    if not raw.is_file():
        print(f"  py-spy wrote nothing: {err.strip().splitlines()[-1:] if err else ''}")
        return None
    return result, read_spy(raw), frames


def read_spy(raw: Path) -> list[tuple[list[str], int]]:
    """py-spy's raw (collapsed) stacks: ([outermost .. innermost function], samples) per line."""
    stacks = []
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        # "func (file:line)" -> "func (file)": one row per function, whatever line was running.
        names = [s.rsplit(":", 1)[0] + ")" if s.endswith(")") and ":" in s else s for s in stack.split(";")]
        stacks.append((names, int(count)))
    return stacks


def print_samples(stacks: list[tuple[list[str], int]], frames: int, rate: int, top: int,
                  unit: str = "frame taken", within: str = "Service._loop (") -> None:
    """Own and cumulative tables of py-spy stacks that pass through ``within`` (the loop measured)."""
    every = sum(c for _, c in stacks)
    # Idle: the loop waiting in zmq's poll for the next frame (120 Hz pacing leaves slack).
    stacks = [(names, c) for names, c in stacks if not names[-1].startswith(("Poller.poll", "zmq_poll", "poll ("))
              and any(n.startswith(within) for n in names)]
    total = sum(c for _, c in stacks) or 1
    own: collections.Counter[str] = collections.Counter()
    cum: collections.Counter[str] = collections.Counter()
    for names, c in stacks:
        own[names[-1]] += c
        for name in set(names):
            cum[name] += c
    print(f"  {every} samples at {rate} Hz ({every / rate:.1f} s of the main thread); busy in "
          f"{within.rstrip(' (')} (not waiting in poll) {total} = {total / every:.1%}; shares below are of those")
    everywhere = [name for name, c in cum.items() if c >= 0.995 * total]
    for name in everywhere:  # the callers every sample is under tell nothing: one line for them all
        del cum[name]
    for title, counter in (("own time", own), ("cumulative time", cum)):
        print(f"  top {top} by {title}; share of the samples, us per {unit}"
              + (f" (not listed: {len(everywhere)} callers on every stack)" if counter is cum else "") + ":")
        for name, c in counter.most_common(top):
            print(f"    {c / total:6.1%} {c / rate / max(frames, 1) * 1e6:7.1f}  {_short_spy(name)}")


def _short_spy(name: str) -> str:
    func, _, rest = name.partition(" (")
    return f"{func} ({_short(rest.rstrip(')'))})" if rest else name


# --------------------------------------------------------------------------- main

def _print_result(n_streams: int, r: dict, frames: int) -> None:
    if r.get("flat_out"):
        print(f"  {frames:,} frames taken flat out, {r['fps']:,.0f} frames/s under the profiler, drops "
              f"{r['drops'] or 'none'}")
        return
    d, e = r["daemon"], r["e2e"]
    print(f"  {frames:,} frames taken, {r['ranks']} ranks received; daemon latency p50/p99/max "
          f"{d[0]:.2f}/{d[1]:.2f}/{d[2]:.2f} ms, end to end {e[0]:.2f}/{e[1]:.2f}/{e[2]:.2f} ms; "
          f"processed {r['processed']}/{r['sent']}, drops {r['drops']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--index")
    parser.add_argument("--library")
    parser.add_argument("--streams", default="16,64")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--mode", default="cprofile,sample", help="cprofile, sample or both (comma-separated)")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--rate", type=int, default=400, help="py-spy samples per second")
    parser.add_argument("--py-spy", default=shutil.which("py-spy") or "", help="py-spy executable")
    parser.add_argument("--quick", action="store_true", help="3 s runs, cProfile only")
    parser.add_argument("--flat-out", action="store_true",
                        help="send as fast as taken (bench_ingest's sustained run), not paced")
    parser.add_argument("--drive", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.drive:
        drive(Path(args.drive[0]), int(args.drive[1]), float(args.drive[2]), [int(p) for p in args.drive[3:]],
              args.flat_out)
        return 0
    if args.quick:
        args.seconds, args.mode = 3.0, "cprofile"
    print(machine.describe())
    modes = args.mode.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        index = bench_daemon.build(args, work)
        library = bench_daemon.library_dir(args, work)
        for n_streams in (int(c) for c in args.streams.split(",")):
            if "cprofile" in modes:
                pace = "flat out (as fast as taken)" if args.flat_out else "x 120 Hz"
                print(f"\n== cProfile, daemon in process, {n_streams} streams {pace} for {args.seconds:g} s "
                      f"({machine.load_note()})")
                result, stats, frames = cprofile_run(index, library, n_streams, args.seconds, args.flat_out)
                _print_result(n_streams, result, frames)
                print_cprofile(stats, frames, args.top)
            if "sample" in modes:
                pace = "flat out (as fast as taken)" if args.flat_out else "x 120 Hz"
                print(f"\n== py-spy sampling, `motionwords serve` child, {n_streams} streams {pace} for "
                      f"{args.seconds:g} s ({machine.load_note()})")
                if not args.py_spy:
                    print("  py-spy not found (pip install py-spy, or --py-spy PATH): skipped")
                    continue
                got = sample_run(index, library, n_streams, args.seconds, args.py_spy, args.rate, work,
                                 args.flat_out)
                if got is not None:
                    result, stacks, frames = got
                    _print_result(n_streams, result, frames)
                    print_samples(stacks, frames, args.rate, args.top)
            time.sleep(0.5)
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
