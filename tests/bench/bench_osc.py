"""Benchmark (not a test): the OSC and VMC inputs, datagram parse cost, UDP receive and send, receive buffer.

``python tests/bench/bench_osc.py [--joints 22] [--streams 16] [--rounds 5] [--base DIR] [--quick]``

1. **Parse, in process** (one thread; per datagram, the sum over 10-datagram chunks of each
   chunk's best timing, so bursts of other processes drop out): ``OscFrameAssembler.feed``
   on the daemon's own bundles (``osc.frame_bundle``) of ``--streams`` streams in turn, as a
   sender sends them (steady state: each stream's layout known after its first bundle); the
   same bundles as ``bytearray`` (the general element walk alone, which every first bundle of
   a stream and every other layout takes); the plain form per datagram; ``wire.decode_frame``
   of the same frames as ZeroMQ sends them, for scale; ``VmcReceiver.feed`` on a VMC bundle
   (root, every ``HumanBodyBones`` bone, time), per bundle and per message it holds, and on
   the same messages sent one per datagram. With ``--base DIR`` (a frozen tree with its own
   ``.venv``) the same runs in that tree's interpreter, alternating round by round with this
   one's, and the ratios are printed: the before/after of one run.
2. **UDP on loopback**: a child process takes ``--datagrams`` bundles with ``recvfrom`` alone,
   then with ``recvfrom`` + ``feed``, while this process sends them as fast as it can; the
   datagrams/s of each side, this sender's CPU per ``sendto`` (what a Python sender of 64 x
   120 Hz pays: 7,680 times that per second), and the datagrams the kernel dropped on the
   receiving socket (``/proc/net/udp``, Linux); then 64 x 120 Hz paced for 2 s, parsed.
3. **Receive buffer**: what the kernel grants a socket asking for ``osc.receive_buffer_bytes``
   (``net.core.rmem_max`` caps it) and how many of these bundles fit in it (filled, counted),
   i.e. how long 64 x 120 Hz may go unread before datagrams are lost.

Figures are printed, never asserted; the machine is shared and noisy (the load is printed).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("osc_steady_s", "osc_general_s", "osc_plain_s", "zmq_decode_s", "vmc_bundle_s", "vmc_message_s",
        "vmc_plain_s")


def _frames(n_streams: int, n_joints: int, n_frames: int):
    import numpy as np

    from motionwords.protocol.messages import Frame

    names = tuple(f"joint_{i:02d}" for i in range(n_joints))
    rng = np.random.default_rng(0)
    return [Frame(f"stage-{k}", i, i / 120.0, rng.normal(size=(n_joints, 3)).astype(np.float32), joints=names)
            for i in range(n_frames) for k in range(n_streams)]


def vmc_bundle(t: float, seed: int = 0) -> tuple[bytes, list[bytes]]:
    """A VMC frame as a performer sends it: one bundle (root, every bone, time), and its messages."""
    import numpy as np

    from motionwords.protocol import vmc
    from motionwords.protocol.osc_codec import build_bundle, build_message

    rng = np.random.default_rng(seed)
    messages = [build_message(vmc.ADDR_ROOT, ("root", "s"), *((float(v), "f") for v in (0.0, 0.9, 0.0, 0, 0, 0, 1)))]
    for bone in vmc.BONES:
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        values = [*rng.normal(scale=0.1, size=3), *q]
        messages.append(build_message(vmc.ADDR_BONE, (bone, "s"), *((float(v), "f") for v in values)))
    messages.append(build_message(vmc.ADDR_TIME, (t, "f")))
    return build_bundle(messages), [m.dgram for m in messages]


def _per_item(fn, items: list, repeat: int, chunk: int = 10) -> float:
    """Seconds per item: :func:`machine.chunked_best_s` over chunks of ``chunk``, divided by the items."""
    return machine.chunked_best_s(fn, items, repeat, chunk) / len(items)


def worker(n_streams: int, n_joints: int, n_frames: int, repeat: int) -> dict[str, object]:
    """Seconds per datagram of every parse, in this interpreter's tree (its own package on sys.path)."""
    from motionwords.protocol import osc, vmc, wire
    from motionwords.protocol.limits import DEFAULT_LIMITS

    frames = _frames(n_streams, n_joints, n_frames)
    bundles = [osc.frame_bundle(f) for f in frames]
    general = [bytearray(b) for b in bundles]
    plain = [d for f in frames[: max(8, len(frames) // 8)] for d in osc.frame_messages(f)]
    payloads = [wire.encode(f) for f in frames]
    assembler = osc.OscFrameAssembler(DEFAULT_LIMITS)
    for b in bundles[:n_streams]:  # each stream's first bundle: its layout is learnt (where the tree does)
        assembler.feed(b)

    def feed(chunk) -> None:
        for d in chunk:
            assembler.feed(d)

    plain_assembler = osc.OscFrameAssembler(DEFAULT_LIMITS)

    def feed_plain(chunk) -> None:
        for d in chunk:
            plain_assembler.feed(d, source=("127.0.0.1", 9))

    def decode(chunk) -> None:
        for p in chunk:
            wire.decode_frame(p, DEFAULT_LIMITS)

    receiver = vmc.VmcReceiver(DEFAULT_LIMITS)
    vmc_frames = [vmc_bundle(i / 60.0, seed=i) for i in range(max(20, n_frames // 4))]
    n_messages = len(vmc_frames[0][1])

    def feed_vmc(chunk) -> None:
        for d in chunk:
            receiver.feed(d, source=("127.0.0.1", 39540), received_s=0.0)

    out: dict[str, object] = {
        "osc_steady_s": _per_item(feed, bundles, repeat),
        "osc_general_s": _per_item(feed, general, repeat),
        "osc_plain_s": _per_item(feed_plain, plain, repeat),
        "zmq_decode_s": _per_item(decode, payloads, repeat),
        "vmc_bundle_s": _per_item(feed_vmc, [b for b, _ in vmc_frames], repeat, chunk=2),
        "vmc_plain_s": _per_item(feed_vmc, [m for _, ms in vmc_frames[:4] for m in ms], repeat),
        "bundle_bytes": len(bundles[0]), "vmc_bundle_bytes": len(vmc_frames[0][0]), "vmc_messages": n_messages,
        "tree": str(Path(osc.__file__).resolve().parents[1]),
    }
    out["vmc_message_s"] = float(out["vmc_bundle_s"]) / n_messages  # type: ignore[arg-type]
    return out


# --------------------------------------------------------------------------- UDP


def udp_drops(port: int) -> int | None:
    """Datagrams the kernel dropped on the UDP socket bound to ``port`` (``/proc/net/udp``), None if unknown."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) >= 13 and int(fields[1].rsplit(":", 1)[1], 16) == port:
                return int(fields[12])
    return None


def receiver(port_file: str, n: int, parse: bool, timeout_s: float) -> None:
    """Child process: bind UDP, take up to n datagrams (stop after ``timeout_s`` of silence), print JSON."""
    from motionwords.protocol import osc
    from motionwords.protocol.limits import DEFAULT_LIMITS

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4_194_304)  # the daemon's default ask
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(timeout_s)
    Path(port_file).write_text(str(sock.getsockname()[1]))
    assembler = osc.OscFrameAssembler(DEFAULT_LIMITS)
    got, frames = 0, 0
    cpu0 = wall0 = wall1 = 0.0
    while got < n:
        try:
            data, sender = sock.recvfrom(65_536)
        except TimeoutError:
            break
        if got == 0:
            cpu0, wall0 = time.process_time(), time.perf_counter()
        got += 1
        wall1 = time.perf_counter()
        if parse:
            frames += len(assembler.feed(data, source=sender))
    print(json.dumps({"got": got, "frames": frames, "cpu_s": time.process_time() - cpu0, "wall_s": wall1 - wall0,
                      "drops": udp_drops(sock.getsockname()[1])}), flush=True)
    sock.close()


def udp_run(bundles: list[bytes], parse: bool, tmp: Path, n_streams: int = 64, rate_hz: float | None = None) -> dict:
    port_file = tmp / f"port-{int(parse)}"
    port_file.unlink(missing_ok=True)
    child = subprocess.Popen([sys.executable, __file__, "--receiver", str(port_file), str(len(bundles)),
                              "1" if parse else "0"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 30.0
        while not port_file.exists() or not port_file.read_text():
            if time.monotonic() > deadline or child.poll() is not None:
                raise SystemExit("the UDP receiver did not start")
            time.sleep(0.01)  # bench only: wait for the child's port
        address = ("127.0.0.1", int(port_file.read_text()))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        if rate_hz is None:
            for b in bundles:
                sock.sendto(b, address)
        else:  # one bundle of every stream per tick, ticks at rate_hz (a sleep paces a sender, nothing else)
            for tick, i in enumerate(range(0, len(bundles), n_streams)):
                time.sleep(max(0.0, wall0 + tick / rate_hz - time.perf_counter()))
                for b in bundles[i:i + n_streams]:
                    sock.sendto(b, address)
        sent_cpu, sent_wall = time.process_time() - cpu0, time.perf_counter() - wall0
        sock.close()
        assert child.stdout is not None
        result = json.loads(child.stdout.readline())
    finally:
        child.wait(60)
    result.update(send_cpu_s=sent_cpu / len(bundles), send_rate=len(bundles) / sent_wall, sent=len(bundles))
    return result


def buffer_fill(bundle: bytes, asked: int) -> tuple[int, int]:
    """(bytes the kernel granted for ``asked``, bundles that fit before it drops)."""
    recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    recv.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, asked)
    recv.bind(("127.0.0.1", 0))
    recv.setblocking(False)
    granted = recv.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    send = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(4 * granted // len(bundle) + 100):
        send.sendto(bundle, recv.getsockname())
    n = 0
    while True:
        try:
            recv.recv(65_536)
        except BlockingIOError:
            break
        n += 1
    send.close()
    recv.close()
    return granted, n


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--joints", type=int, default=22, help="joints per frame (bandai1's rig has 22)")
    parser.add_argument("--streams", type=int, default=16, help="streams whose bundles alternate")
    parser.add_argument("--frames", type=int, default=100, help="frames per stream in process")
    parser.add_argument("--rounds", type=int, default=5, help="alternations of base and this tree")
    parser.add_argument("--repeat", type=int, default=5, help="timings of each chunk per round; the best is kept")
    parser.add_argument("--datagrams", type=int, default=40_000, help="bundles of each UDP run")
    parser.add_argument("--base", type=Path, help="a frozen tree with its own .venv, timed the same way")
    parser.add_argument("--quick", action="store_true", help="3 rounds, 40 frames per stream, 15,000 datagrams")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--receiver", nargs=3, metavar=("PORT_FILE", "N", "PARSE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.frames, args.datagrams = 3, 40, 15_000
    if args.worker:
        print(json.dumps(worker(args.streams, args.joints, args.frames, args.repeat)))
        return 0
    if args.receiver:
        receiver(args.receiver[0], int(args.receiver[1]), args.receiver[2] == "1", timeout_s=2.0)
        return 0
    print(machine.describe())
    cmd = [str(Path(__file__).resolve()), "--worker", "--joints", str(args.joints), "--streams", str(args.streams),
           "--frames", str(args.frames), "--repeat", str(args.repeat)]
    trees = {"this": sys.executable}
    if args.base is not None:
        trees = {"base": str(args.base / ".venv" / "bin" / "python"), **trees}
    best: dict[str, dict] = {}
    for _ in range(args.rounds):
        for name, python in trees.items():
            out = json.loads(subprocess.run([python, *cmd], check=True, capture_output=True, text=True,
                                            cwd=ROOT).stdout)
            old = best.setdefault(name, out)
            for key in KEYS:
                old[key] = min(old[key], out[key])
    r = best["this"]
    print(f"\nparse, in process, one thread, best of {args.rounds} rounds x {args.repeat} ({args.streams} streams of "
          f"{args.joints} joints in turn; OSC bundle {r['bundle_bytes']} bytes, VMC bundle {r['vmc_bundle_bytes']} "
          f"bytes = {r['vmc_messages']} messages):")
    rows = [("OSC bundle -> Frame, steady (feed)", "osc_steady_s", "bundle"),
            ("OSC bundle, general walk (bytearray)", "osc_general_s", "bundle"),
            ("OSC plain form (feed, per datagram)", "osc_plain_s", "datagram"),
            ("ZeroMQ frame (wire.decode_frame)", "zmq_decode_s", "frame"),
            ("VMC bundle -> Frame (VmcReceiver.feed)", "vmc_bundle_s", "bundle"),
            ("  the same per message it holds", "vmc_message_s", "message"),
            ("VMC plain form (feed, per message)", "vmc_plain_s", "message")]
    for label, key, unit in rows:
        line = f"  {label:<40} " + "  ".join(f"{name} {b[key] * 1e6:7.2f}" for name, b in best.items())
        if "base" in best:
            line += f"  us/{unit}; base / this = {best['base'][key] / r[key]:.2f}x"
        else:
            line += f" us/{unit}"
        print(line)
    print(f"  at 64 x 120 Hz (7,680 bundles/s) OSC parsing takes {7680 * r['osc_steady_s']:.0%} of a core "
          f"(general walk: {7680 * r['osc_general_s']:.0%})")

    from motionwords.protocol import osc

    bundles = [osc.frame_bundle(f) for f in _frames(64, args.joints, max(1, args.datagrams // 64))]
    tmp = Path(subprocess.check_output(["mktemp", "-d"], text=True).strip())
    print(f"\nUDP on loopback, {len(bundles):,} bundles of {len(bundles[0])} bytes (64 streams in turn), sent as fast "
          "as this process can; a child receives:")
    paced = bundles[: 64 * 120 * 2]
    for parse, rate_hz in ((False, None), (True, None), (True, 120.0)):
        u = udp_run(paced if rate_hz else bundles, parse, tmp, rate_hz=rate_hz)
        what = ("recvfrom + OscFrameAssembler.feed" if parse else "recvfrom alone") + \
            (f", paced 64 x {rate_hz:g} Hz" if rate_hz else "")
        rate = u["got"] / u["wall_s"] if u["wall_s"] else float("nan")
        print(f"  {what:<34} took {u['got']:,}/{u['sent']:,} at {rate:,.0f} datagrams/s "
              f"({u['cpu_s'] / max(u['got'], 1) * 1e6:.1f} us CPU each); kernel drops {u['drops']}; "
              f"sender {u['send_rate']:,.0f} datagrams/s, {u['send_cpu_s'] * 1e6:.1f} us CPU per sendto "
              f"(64 x 120 Hz: {7680 * u['send_cpu_s']:.0%} of a core)")
    cap = Path("/proc/sys/net/core/rmem_max")
    print(f"\nreceive buffer (net.core.rmem_max {cap.read_text().strip() if cap.exists() else 'unknown'}):")
    for asked in (212_992, 1_048_576, 4_194_304):
        granted, n = buffer_fill(bundles[0], asked)
        print(f"  asked {asked:>9,}: granted {granted:>9,} bytes, {n:,} bundles fit = {n / 7680 * 1e3:.0f} ms "
              f"of 64 x 120 Hz unread ({granted / max(n, 1):.0f} bytes each)")
    print(machine.load_note() + " (at the end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
