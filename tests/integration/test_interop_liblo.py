"""liblo's command-line tools (Debian ``liblo-tools``) as an independent OSC peer of the daemon.

* ``oscsendfile`` (one socket, messages sharing a time tag sent as one bundle) sends a
  generated clip as SPEC section 7's bundle form: the daemon counts the frames, tracks
  the stream and ranks the clip's label first.
* ``oscsend`` sends one message per process, each from a new source port, so SPEC's plain
  form (assembled per sender address) cannot be built from separate ``oscsend`` calls: a
  ``/mw/joint`` from a second ``oscsend`` finds no open frame (``osc_no_header``), which the
  test checks as the documented limitation; the ``/mw/frame`` before it parsed.
* ``oscdump`` receives the daemon's OSC output (section 8): addresses, type tags and values
  agree with the rankings and events published on ZeroMQ.
"""

from __future__ import annotations

import queue
import re
import shutil
import socket
import subprocess
import threading
import time
from collections import Counter

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.protocol import osc, wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Event, Frame, Rank

pytestmark = pytest.mark.integration

HELD_OUT = synth.ClipSpec("squat", speed=1.05, size=0.95, style=0.95, heading_deg=-40.0, seed=55)


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found on PATH (Debian package liblo-tools)")
    return path


def _osc_file_lines(stream: str, spec: synth.ClipSpec, rate_scale: float = 1.0) -> list[str]:
    """The clip in oscsendfile's text format: one time tag per frame, shared by its messages."""
    motion = synth.generate(spec)
    positions = forward_kinematics(motion)
    lines = []
    for i, frame in enumerate(positions):
        tag = i * motion.frame_time_s * rate_scale
        timetag = f"{int(tag) + 1:08x}.{int((tag % 1) * 2**32):08x}"
        lines.append(f'{timetag} {osc.ADDR_FRAME} sidss "{stream}" {i} {i * motion.frame_time_s:.9f} "cm" "y"')
        lines += [f'{timetag} {osc.ADDR_JOINT} sfff "{name}" {x:.6f} {y:.6f} {z:.6f}'
                  for name, (x, y, z) in zip(motion.skeleton.names, frame.tolist())]
    return lines


def test_oscsendfile_bundles_are_frames_and_oscsend_cannot_do_the_plain_form(daemon, tmp_path):
    oscsendfile, oscsend = _tool("oscsendfile"), _tool("oscsend")
    host, port = daemon.osc
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    frames_file = tmp_path / "clip.osc.txt"
    lines = _osc_file_lines("liblo", HELD_OUT)
    frames_file.write_text("\n".join(lines) + "\n")
    n_frames = sum(f" {osc.ADDR_FRAME} " in line for line in lines)
    try:
        before = daemon.request("status").result["frames_in"]
        # Speed 4: the 4 s clip goes out in about 1 s, paced by its time tags.
        subprocess.run([oscsendfile, host, str(port), str(frames_file), "4"], check=True, timeout=60)
        ranks: list[Rank] = []
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not any(r.seq >= n_frames - 5 for r in ranks):
            if sub.poll(200):
                msg = wire.decode(sub.recv_multipart())
                if isinstance(msg, Rank) and msg.stream == "liblo":
                    ranks.append(msg)
        status = daemon.request("status").result
        assert status["frames_in"] - before == n_frames, (status["frames_in"], before, n_frames)
        assert status["drops"]["osc_parse"] == status["drops"]["osc_args"] == 0
        stream = next(s for s in daemon.request("list_streams").result if s["stream"] == "liblo")
        assert stream["rig"] == "unity_humanoid" and stream["joints"] == len(synth.JOINT_NAMES)
        labels = Counter(r.results[0].label for r in ranks if r.results)
        assert labels.most_common(1)[0][0] == HELD_OUT.action, labels

        # Plain form from separate oscsend processes: each has its own source port.
        subprocess.run([oscsend, host, str(port), osc.ADDR_FRAME, "sif", "plain", "0", "0.0"], check=True, timeout=10)
        subprocess.run([oscsend, host, str(port), osc.ADDR_JOINT, "sfff", "Hips", "0", "1", "0"], check=True,
                       timeout=10)
        deadline = time.monotonic() + 5.0
        while daemon.request("status").result["drops"]["osc_no_header"] == 0:
            assert time.monotonic() < deadline, "the second oscsend's /mw/joint was not refused"
        assert daemon.service._assembler.n_open == 1  # the first oscsend's /mw/frame is open, never committed
    finally:
        sub.close(linger=0)


_DUMP_LINE = re.compile(r"^(?:[0-9a-f]{8}\.[0-9a-f]{8} )?(\S+) (\S*) ?(.*)$")


def _values(types: str, text: str) -> list:
    """oscdump's value column: strings quoted, numbers as printed."""
    tokens = re.findall(r'"((?:[^"\\]|\\.)*)"|(\S+)', text)
    values = []
    for tag, (quoted, bare) in zip(types, tokens):
        values.append(quoted if tag == "s" else int(bare) if tag in "ih" else float(bare))
    assert len(values) == len(types), (types, text)
    return values


def test_oscdump_receives_rank_bundles_and_events(daemon_factory, daemon_tools):
    oscdump = _tool("oscdump")
    dump_port = daemon_tools.free_udp_port()
    proc = subprocess.Popen([oscdump, "-L", str(dump_port)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, bufsize=1)
    reader = _start_reader(proc)
    try:
        lines = _read_until_probe(proc, dump_port)
        daemon = daemon_factory(**{"osc.destinations": [f"127.0.0.1:{dump_port}"]})
        sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        motion = synth.generate(HELD_OUT)
        frames = [Frame(stream="dump me", seq=i, t=i * motion.frame_time_s, positions=p, joints=motion.skeleton.names)
                  for i, p in enumerate(forward_kinematics(motion))]
        messages: list = []
        try:
            for frame in frames:
                sender.sendto(osc.frame_bundle(frame), daemon.osc)
            assert daemon.request("reset_stream", stream="dump me").ok  # ends the match: an "end" event
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not any(isinstance(m, Event) and m.kind == "end" for m in messages):
                if sub.poll(200):
                    messages.append(wire.decode(sub.recv_multipart()))
        finally:
            sender.close()
            sub.close(linger=0)
        ranks = [m for m in messages if isinstance(m, Rank) and m.stream == "dump me"]
        events = [m for m in messages if isinstance(m, Event) and m.stream == "dump me"]
        assert ranks and [e.kind for e in events] == ["start", "end"], Counter(type(m).__name__ for m in messages)
        top_k = daemon.request("get_params").result["top_k"]
        # Everything the daemon sent: one /mw/event per event, 3 * top_k numeric channels per rank.
        want_events = len(events)
        deadline = time.monotonic() + 10.0
        while sum(" /mw/event " in f" {line}" for line in lines) < want_events:
            assert time.monotonic() < deadline, "oscdump did not print every /mw/event"
            lines += _read_lines(proc, 0.2)
        lines += _read_lines(proc, 0.3)
    finally:
        proc.terminate()
        proc.wait(5)
        reader.join(5)
        proc.stdout.close()

    parsed = []
    for line in lines:
        m = _DUMP_LINE.match(line)
        assert m, line
        parsed.append((m.group(1), m.group(2), m.group(3)))
    by_address = Counter(a for a, _, _ in parsed)
    prefix = f"/mw/{osc.osc_name('dump me')}/rank/"  # "dump_me": the OSC-safe stream name
    for i in range(top_k):
        for field, tag in (("score", "f"), ("clip", "i"), ("phase", "f")):
            address = f"{prefix}{i}/{field}"
            assert by_address[address] >= len(ranks) * 0.9, (address, by_address[address], len(ranks))
            assert {t for a, t, _ in parsed if a == address} == {tag}
    # Scores on the numeric channel equal the ZeroMQ rankings' (float32, printed with 6 decimals).
    score0 = [_values("f", v)[0] for a, _, v in parsed if a == f"{prefix}0/score"]
    zmq_score0 = [r.results[0].score if r.results else 0.0 for r in ranks]
    assert len(score0) == len(ranks)
    assert score0 == pytest.approx(zmq_score0, abs=1e-5)
    assert all(0.0 <= s <= 1.0 for s in score0)
    matches = [_values(t, v) for a, t, v in parsed if a == osc.ADDR_MATCH]
    assert {t for a, t, _ in parsed if a == osc.ADDR_MATCH} == {"sissfff"}
    assert all(m[0] == "dump me" and 0 <= m[1] < top_k and 0.0 <= m[5] <= m[6] for m in matches)
    names = {r.name: r.label for rank in ranks for r in rank.results}
    assert all(names.get(m[2], "?") == (m[3] or None) for m in matches)
    dumped_events = [_values(t, v) for a, t, v in parsed if a == osc.ADDR_EVENT]
    assert {t for a, t, _ in parsed if a == osc.ADDR_EVENT} == {"ssissff"}
    assert [(e[0], e[1], e[2], e[3], e[4]) for e in dumped_events] == \
        [(e.stream, e.kind, e.event_id, e.name, e.label or "") for e in events]
    assert [e[5] for e in dumped_events] == pytest.approx([e.score for e in events], abs=1e-5)
    assert [e[6] for e in dumped_events] == pytest.approx([e.t for e in events], abs=1e-4)


def _read_lines(proc: subprocess.Popen, timeout_s: float) -> list[str]:
    """Lines oscdump printed, waiting up to ``timeout_s`` for the first (a reader thread feeds them)."""
    lines: queue.Queue[str] = proc.lines  # type: ignore[attr-defined]
    out = []
    try:
        out.append(lines.get(timeout=timeout_s))
        while True:
            out.append(lines.get_nowait())
    except queue.Empty:
        return out


def _start_reader(proc: subprocess.Popen) -> threading.Thread:
    proc.lines = queue.Queue()  # type: ignore[attr-defined]

    def pump() -> None:
        for line in proc.stdout:
            proc.lines.put(line.rstrip("\n"))  # type: ignore[attr-defined]

    thread = threading.Thread(target=pump, name="oscdump-reader", daemon=True)
    thread.start()
    return thread


def _read_until_probe(proc: subprocess.Popen, port: int) -> list[str]:
    """Send a probe until oscdump prints it: then it is listening. Returns nothing it printed."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            probe.sendto(osc.frame_messages(_probe_frame())[-1], ("127.0.0.1", port))
            if any(osc.ADDR_COMMIT in line for line in _read_lines(proc, 0.2)):
                _read_lines(proc, 0.1)
                return []
    raise AssertionError(f"oscdump never printed a probe on port {port} (exit status {proc.poll()})")


def _probe_frame() -> Frame:
    return Frame(stream="probe", seq=0, t=0.0, positions=np.zeros((1, 3)), joints=("x",))
