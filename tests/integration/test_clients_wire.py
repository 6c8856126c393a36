"""The wire clients on real loopback sockets, without a daemon: replay into a SUB bound like the
daemon's (ZeroMQ) or a UDP socket (OSC), and monitor against a test PUB and a fake control REP.
Every receive polls with a timeout; PUB/SUB is synchronised by publishing until confirmed."""

from __future__ import annotations

import argparse
import json
import re
import select
import socket
import sys
import threading
import time
from collections import defaultdict

import numpy as np
import pytest
import zmq

from motionwords.clients import monitor, replay, schedule
from motionwords.protocol import wire
from motionwords.protocol.bvh import Motion, Skeleton, read_bvh, write_bvh
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import ControlReply, ControlRequest, Event, Rank, RankEntry
from motionwords.protocol.osc import OscFrameAssembler

pytestmark = pytest.mark.integration

TIMEOUT_S = 10.0


@pytest.fixture
def ctx():
    """A context whose sockets all close at linger 0; terminated under a timeout."""
    context = zmq.Context()
    yield context
    context.destroy(linger=0)  # closes any socket a failed test left open
    done = threading.Thread(target=context.term, daemon=True)
    done.start()
    done.join(5)
    assert not done.is_alive(), "zmq context did not terminate within 5 s"


def _socket(context: zmq.Context, kind: int) -> zmq.Socket:
    sock = context.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    return sock


def _bound(context: zmq.Context, kind: int) -> tuple[zmq.Socket, str]:
    sock = _socket(context, kind)
    sock.bind("tcp://127.0.0.1:*")
    return sock, sock.getsockopt_string(zmq.LAST_ENDPOINT)


def _write_chain(path, n_joints: int, n_frames: int, frame_time_s: float) -> Motion:
    """A vertical chain 1.7 m tall whose root slides 0.01 m along x per frame."""
    sk = Skeleton(names=tuple(f"j{i}" for i in range(n_joints)),
                  parents=np.arange(-1, n_joints - 1, dtype=np.int32),
                  offsets=np.array([[0.0, 0.0 if i == 0 else 1.7 / (n_joints - 1), 0.0] for i in range(n_joints)]),
                  channels=(("Xposition", "Yposition", "Zposition", "Zrotation"),) + ((),) * (n_joints - 1))
    values = np.zeros((n_frames, 4))
    values[:, 0] = 0.01 * np.arange(n_frames)
    motion = Motion(sk, frame_time_s, values)
    write_bvh(path, motion)
    return motion


@pytest.fixture
def two_files(tmp_path):
    """walk.bvh: 3 joints, 6 frames of 20 ms; run.bvh: 2 joints, 4 frames of 30 ms."""
    _write_chain(tmp_path / "walk.bvh", 3, 6, 0.02)
    _write_chain(tmp_path / "run.bvh", 2, 4, 0.03)
    return [tmp_path / "walk.bvh", tmp_path / "run.bvh"]


def _in_thread(target, *args, **kwargs) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def run() -> None:
        try:
            out["result"] = target(*args, **kwargs)
        except BaseException as exc:  # re-raised by the test through out["error"]
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def _finish(thread: threading.Thread, out: dict):
    thread.join(TIMEOUT_S)
    assert not thread.is_alive(), "client thread did not finish"
    if "error" in out:
        raise out["error"]
    return out["result"]


def _check_frames(frames, files) -> None:
    """Per stream: seq 0..n-1, t = seq * frame_time_s, joints and positions of the file."""
    by_stream = defaultdict(list)
    for f in frames:
        by_stream[f.stream].append(f)
    assert sorted(by_stream) == ["run", "walk"]
    for path in files:
        motion = read_bvh(path)
        fk = forward_kinematics(motion)
        got = by_stream[path.stem]
        assert [f.seq for f in got] == list(range(motion.n_frames))
        assert [f.t for f in got] == [k * motion.frame_time_s for k in range(motion.n_frames)]
        assert all(f.joints == motion.skeleton.names and f.n_joints == motion.skeleton.n_joints for f in got)
        assert all(f.units == "m" and f.up is None for f in got)
        np.testing.assert_allclose(np.stack([f.positions for f in got]), fk, atol=1e-6)


# --------------------------------------------------------------------------- replay


def test_replay_two_files_over_zeromq_in_real_time(ctx, two_files):
    sub, endpoint = _bound(ctx, zmq.SUB)  # as the daemon does: bind, subscribe to frame/
    sub.setsockopt(zmq.SUBSCRIBE, wire.FRAME_TOPIC_PREFIX)
    sources = schedule.load_sources(two_files)
    # No shared context: the replayer terminates its own, which must flush queued frames first.
    thread, out = _in_thread(replay.Replayer(endpoint, connect_wait_s=TIMEOUT_S).run, sources)
    frames, deadline = [], time.monotonic() + TIMEOUT_S
    while len(frames) < 10 and time.monotonic() < deadline:
        if sub.poll(100):
            frames.append(wire.decode(sub.recv_multipart()))
    stats = _finish(thread, out)
    assert (stats.n_sent, stats.n_dropped, stats.n_lost, stats.subscribed) == (10, 0, 0, True)
    _check_frames(frames, two_files)
    sub.close()


def test_replay_cli_fast_loop_drop_keeps_seq_gaps(ctx, two_files, capsys):
    sub, endpoint = _bound(ctx, zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, wire.FRAME_TOPIC_PREFIX)
    parser = argparse.ArgumentParser()
    replay.add_arguments(parser)
    # 0.6 s of stream time per stream: walk (20 ms) sends k = 0..29, run (30 ms) k = 0..19.
    args = parser.parse_args([str(p) for p in two_files] + [
        "--endpoint", endpoint, "--fast", "--loop", "--duration-s", "0.6", "--drop", "0.3", "--seed", "2",
        "--stream", "perf", "--connect-wait-s", str(TIMEOUT_S)])
    thread, out = _in_thread(replay.run, args)
    seqs, deadline = defaultdict(list), time.monotonic() + TIMEOUT_S

    def receive(poll_ms: int) -> None:
        if sub.poll(poll_ms):
            f = wire.decode(sub.recv_multipart())
            seqs[f.stream].append((f.seq, f.t, f.n_joints))

    while thread.is_alive() and time.monotonic() < deadline:
        receive(100)
    assert _finish(thread, out) == 0
    summary = capsys.readouterr().out
    match = re.search(r"(\d+) frames sent, (\d+) dropped on purpose, 0 lost", summary)
    assert match, summary
    n_sent, n_dropped = int(match[1]), int(match[2])
    while sum(map(len, seqs.values())) < n_sent and time.monotonic() < deadline:
        receive(100)  # frames still in flight when main returned
    assert sorted(seqs) == ["perf-1", "perf-2"]  # --stream with two files: a prefix
    n_frames = {"perf-1": (30, 0.02, 3), "perf-2": (20, 0.03, 2)}
    for stream, rows in seqs.items():
        n, ft, n_joints = n_frames[stream]
        got = [seq for seq, _, _ in rows]
        assert got == sorted(set(got)) and set(got) <= set(range(n))  # gaps, never repeats
        assert all(t == seq * ft and j == n_joints for seq, t, j in rows)  # t continues across loops
    # Every scheduled frame was either received or dropped on purpose: nothing lost in --fast.
    assert sum(map(len, seqs.values())) == n_sent and n_sent + n_dropped == 50 and 0 < n_dropped < 50
    sub.close()


def test_replay_over_osc_to_a_udp_socket(two_files):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        port = udp.getsockname()[1]
        sources = schedule.load_sources(two_files)
        thread, out = _in_thread(replay.Replayer(osc=f"127.0.0.1:{port}").run, sources)
        assembler, frames = OscFrameAssembler(), []
        deadline = time.monotonic() + TIMEOUT_S
        while len(frames) < 10 and time.monotonic() < deadline:
            if select.select([udp], [], [], 0.1)[0]:
                data, sender = udp.recvfrom(65_536)
                frames += assembler.feed(data, sender)
        stats = _finish(thread, out)
    assert (stats.n_sent, stats.subscribed) == (10, None)
    _check_frames(frames, two_files)


# --------------------------------------------------------------------------- monitor


class _Lines:
    """A stdout stand-in collecting whole lines written from another thread."""

    def __init__(self) -> None:
        self.text = ""
        self.changed = threading.Condition()

    def write(self, s: str) -> int:
        with self.changed:
            self.text += s
            self.changed.notify_all()
        return len(s)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False

    @property
    def lines(self) -> list[str]:
        with self.changed:
            return self.text.splitlines()


@pytest.fixture
def fake_control():
    """A REP socket on its own thread answering every request with ok (``ping`` -> pong)."""
    context = zmq.Context()
    rep, endpoint = _bound(context, zmq.REP)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            if rep.poll(50):
                request = wire.decode(rep.recv_multipart())
                assert isinstance(request, ControlRequest)
                rep.send_multipart(wire.encode(ControlReply(ok=True, result={"pong": True}, id=request.id)))
        rep.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield endpoint
    stop.set()
    thread.join(5)
    context.term()


RANK = Rank("s1", seq=41, t=1.5, latency_ms=2.25, window_s=2.0, results=(
    RankEntry(3, "walk_3", "walk", 0.123456789, 0.5, 2.5, clip_duration_s=4.0),
    RankEntry(1, "run_1", None, 0.1, 0.0, 1.0)))
EVENT = Event("s1", "start", event_id=7, clip=3, name="walk_3", label="walk", score=0.987654321, t=12.34)
OTHER = Event("s2", "start", event_id=8, clip=1, name="run_1", label=None, score=0.5, t=1.0)


def _run_monitor(ctx, monkeypatch, control: str, flags: list[str], messages, until_lines: int):
    """Run monitor.run in a thread against a test PUB, publishing ``messages`` round-robin
    until the monitor has printed ``until_lines`` lines and returned."""
    pub, endpoint = _bound(ctx, zmq.PUB)
    stdout = _Lines()
    monkeypatch.setattr(sys, "stdout", stdout)
    parser = argparse.ArgumentParser()
    monitor.add_arguments(parser)
    base = ["--endpoint", endpoint, "--control", control, "--duration-s", str(TIMEOUT_S)]
    args = parser.parse_args(base + flags)
    thread, out = _in_thread(monitor.run, args)
    deadline, i = time.monotonic() + TIMEOUT_S, 0
    while thread.is_alive() and time.monotonic() < deadline:
        pub.send_multipart(wire.encode(messages[i % len(messages)]))
        i += 1
        with stdout.changed:
            stdout.changed.wait(0.02)  # woken by the monitor's output; not a synchronising sleep
    code = _finish(thread, out)
    pub.close()
    assert len(stdout.lines) == until_lines
    return code, stdout.lines


def test_monitor_json_lines_filter_streams_and_round_scores(ctx, monkeypatch, fake_control):
    code, lines = _run_monitor(ctx, monkeypatch, fake_control, ["--json", "--count", "4", "--stream", "s1"],
                               [RANK, OTHER, EVENT], until_lines=4)
    assert code == 0
    rows = [json.loads(line) for line in lines]
    assert {r["stream"] for r in rows} == {"s1"}  # s2 was published too, and filtered out
    assert {r["type"] for r in rows} == {"rank", "event"}
    for r in rows:
        assert "pos" not in r and "v" not in r
        if r["type"] == "rank":
            assert (r["seq"], r["t"], r["latency_ms"], r["window_s"]) == (41, 1.5, 2.25, 2.0)
            assert [e["score"] for e in r["results"]] == [0.1235, 0.1]  # 0.123456789 -> 4 decimals
            assert r["results"][0] == {"clip": 3, "name": "walk_3", "label": "walk", "score": 0.1235,
                                       "start_s": 0.5, "end_s": 2.5, "clip_duration_s": 4.0}
        else:
            assert r == {"type": "event", "stream": "s1", "kind": "start", "event_id": 7, "clip": 3,
                         "name": "walk_3", "label": "walk", "score": 0.9877, "t": 12.34, "duration_s": None}


def test_monitor_plain_lines_when_stdout_is_not_a_tty(ctx, monkeypatch, fake_control):
    # Plain mode prints every event and a ranking only when its leader changes. 4 alternating
    # messages (E R E R or R E R E) are 2 events + 1 "top" line whichever arrives first.
    code, lines = _run_monitor(ctx, monkeypatch, fake_control, ["--count", "4"], [EVENT, RANK], until_lines=3)
    assert code == 0
    assert "12.3s s1 START walk (walk_3) 0.99" in lines
    assert "1.5s s1 top walk (walk_3) 0.12" in lines


def test_monitor_api_skips_undecodable_messages_and_matches_stream_ids_exactly(ctx):
    pub, endpoint = _bound(ctx, zmq.PUB)
    prefixed = Rank("s10", seq=1, t=0.0, latency_ms=0.0, window_s=2.0, results=())  # "rank/s1" prefix-matches it
    got = []
    with monitor.Monitor(endpoint, streams=["s1"], context=ctx) as mon:
        deadline = time.monotonic() + TIMEOUT_S
        while not (got and mon.n_refused) and time.monotonic() < deadline:
            pub.send_multipart([wire.RANK_TOPIC_PREFIX + b"s1", b"\xc1 not msgpack"])
            pub.send_multipart(wire.encode(prefixed))
            pub.send_multipart(wire.encode(RANK))
            msg = mon.recv(0.05)
            if msg is not None:
                got.append(msg)
        assert got and mon.n_refused["not_msgpack"] >= 1
        assert {(type(m).__name__, m.stream) for m in got} == {("Rank", "s1")}
    pub.close()


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_monitor_without_daemon_says_so_in_one_line_and_exits_1(capsys):
    control = f"tcp://127.0.0.1:{_free_tcp_port()}"  # nothing listens there
    code = monitor.main(["--control", control, "--ping-timeout-ms", "200", "--json"])
    err = capsys.readouterr()
    assert code == 1 and err.out == ""  # the job failed (exit 1), not a usage error (2)
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("motionwords monitor: error: ")
    assert control in lines[0] and "no daemon answered" in lines[0] and "200 ms" in lines[0]


def test_replay_with_control_and_no_daemon_exits_1(two_files, capsys):
    control = f"tcp://127.0.0.1:{_free_tcp_port()}"
    code = replay.main([str(two_files[0]), "--control", control, "--ping-timeout-ms", "200"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and control in err[0] and "Traceback" not in err[0]
