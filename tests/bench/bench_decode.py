"""Benchmark: ``wire.decode_frame`` alone, frames/s, against this tree's bare msgpack unpack.

``python tests/bench/bench_decode.py [--joints N] [--frames N] [--rounds N] [--base DIR]``
encodes ``--frames`` frames of one stream (``--joints`` named joints, float32 ``pos`` as
bin, as senders send them) and times, single-threaded, ``wire.decode_frame`` over all of
them, the floor no decoder can skip (``msgpack.unpackb`` of the same payloads), and the
OSC input's ``OscFrameAssembler.feed`` on a quarter of them as bundles. With
``--base DIR`` (a frozen tree with its own ``.venv``, e.g. ``/tmp/base``) the same timing
runs in a subprocess of that tree's interpreter, alternating with this tree's, round
after round; the minimum per tree over rounds is kept, so bursts from other processes on
a shared machine cancel out and the before/after ratio is taken in one run (each tree's
time is the sum over 50-frame chunks of the best timing of each). Prints
us/frame, frames/s and the ratios; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import machine


def _payloads(n_joints: int, n_frames: int) -> list[list[bytes]]:
    import numpy as np

    from motionwords.protocol import wire
    from motionwords.protocol.messages import Frame

    names = tuple(f"joint_{i:02d}" for i in range(n_joints))
    rng = np.random.default_rng(0)
    return [wire.encode(Frame("stage-1", i, i / 120.0, rng.normal(size=(n_joints, 3)), joints=names))
            for i in range(n_frames)]


def _worker(n_joints: int, n_frames: int, repeat: int) -> dict[str, float]:
    """Seconds per frame of decode_frame, of the bare unpack and of OSC assembly, in this interpreter's tree."""
    import msgpack

    from motionwords.protocol import osc, wire
    from motionwords.protocol.limits import DEFAULT_LIMITS

    parts = _payloads(n_joints, n_frames)
    bundles = [osc.frame_bundle(wire.decode(p)) for p in parts[: max(1, n_frames // 4)]]  # type: ignore[arg-type]
    assembler = osc.OscFrameAssembler(DEFAULT_LIMITS)
    payloads = [p[1] for p in parts]
    decode = wire.decode_frame

    def run_decode(chunk: list[list[bytes]]) -> None:
        for p in chunk:
            decode(p, DEFAULT_LIMITS)

    def run_unpack(chunk: list[bytes]) -> None:
        for p in chunk:
            msgpack.unpackb(p, raw=False, strict_map_key=True)

    def run_osc(chunk: list[bytes]) -> None:
        for datagram in chunk:
            assembler.feed(datagram)

    run_decode(parts)  # warm the caches (names, unpacker options)
    return {"decode_s": machine.chunked_best_s(run_decode, parts, repeat) / n_frames,
            "unpack_s": machine.chunked_best_s(run_unpack, payloads, repeat) / n_frames,
            "osc_s": machine.chunked_best_s(run_osc, bundles, repeat, chunk=10) / len(bundles),
            "tree": str(Path(wire.__file__).resolve().parents[1])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--joints", type=int, default=24)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7, help="alternations of base and this tree")
    parser.add_argument("--repeat", type=int, default=5,
                        help="timings of each 50-frame chunk per round; the minimum is kept")
    parser.add_argument("--base", type=Path, help="a frozen tree with its own .venv, timed the same way")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.joints, args.frames, args.repeat)))
        return 0
    worker = [str(Path(__file__).resolve()), "--worker", "--joints", str(args.joints), "--frames",
              str(args.frames), "--repeat", str(args.repeat)]
    trees = {"this": sys.executable}
    if args.base is not None:
        trees = {"base": str(args.base / ".venv" / "bin" / "python"), **trees}
    best: dict[str, dict[str, float]] = {}
    for _ in range(args.rounds):
        for name, python in trees.items():
            out = json.loads(subprocess.run([python, *worker], check=True, capture_output=True, text=True,
                                            cwd=Path(__file__).resolve().parents[2]).stdout)
            old = best.setdefault(name, out)
            for key in ("decode_s", "unpack_s", "osc_s"):
                old[key] = min(old[key], out[key])
    import numpy as np

    print(f"decode_frame, {args.joints} named joints, {args.frames} frames x {args.repeat} x {args.rounds} rounds; "
          f"Python {sys.version.split()[0]}, numpy {np.__version__}")
    for name, r in best.items():
        print(f"  {name:5s} {r['tree']}: decode {r['decode_s'] * 1e6:6.2f} us/frame = "
              f"{1 / r['decode_s']:8.0f} frames/s; "
              f"bare msgpack.unpackb {r['unpack_s'] * 1e6:5.2f} us ({r['unpack_s'] / r['decode_s']:.0%} of decode); "
              f"OSC bundle -> Frame (OscFrameAssembler.feed) {r['osc_s'] * 1e6:6.1f} us = "
              f"{1 / r['osc_s']:6.0f} frames/s")
    if "base" in best:
        ratio = best["base"]["decode_s"] / best["this"]["decode_s"]
        osc_ratio = best["base"]["osc_s"] / best["this"]["osc_s"]
        print(f"  this tree decodes {ratio:.2f}x the frames/s of base over ZeroMQ, "
              f"{osc_ratio:.2f}x over OSC (same run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
