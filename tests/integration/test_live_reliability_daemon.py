"""The real daemon under the reliability defects of issue 9 (items 1-6, 9-13) and the daemon-side
points of issue 10 (1, 6, 10, 11): hostile times and seqs over ZeroMQ and OSC, stream floods,
oversized messages, busy ports, broken and seamless reloads, a non-UTF-8 index path, and
control errors. Real sockets on loopback; every wait is bounded."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import msgpack
import pytest
import zmq

from motionwords.clients import synth
from motionwords.clients.control import NoAnswer, request
from motionwords.protocol import osc, wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import PROTOCOL_VERSION, ControlReply, ControlRequest, Event, Frame, Rank, Status

pytestmark = pytest.mark.integration

WAIT_S = 10.0


def motion_frames(stream: str, action: str = "wave", duration_s: float = 6.0, seq0: int = 0,
                  t0: float = 0.0, seed: int = 3) -> list[Frame]:
    motion = synth.generate(synth.ClipSpec(action, duration_s=duration_s, seed=seed))
    return [Frame(stream=stream, seq=seq0 + i, t=t0 + i * motion.frame_time_s, positions=p,
                  joints=motion.skeleton.names) for i, p in enumerate(forward_kinematics(motion))]


def publisher(daemon) -> zmq.Socket:
    """A PUB connected to the daemon, confirmed by a probe stream the daemon lists."""
    pub = daemon.context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 0)
    pub.connect(daemon.frames)
    for frame in motion_frames("probe", duration_s=2.0):
        pub.send_multipart(wire.encode(frame))
        if any(s["stream"] == "probe" for s in daemon.request("list_streams").result):
            daemon.request("reset_stream", stream="probe")
            return pub
    pub.close(linger=0)
    raise AssertionError("the daemon never saw the probe stream")


def drain(sub: zmq.Socket, until, timeout_s: float = WAIT_S) -> list:
    """Decode messages until ``until(messages)`` holds; fails on timeout."""
    messages: list = []
    deadline = time.monotonic() + timeout_s
    while not until(messages):
        remaining = deadline - time.monotonic()
        assert remaining > 0, f"timed out after {len(messages)} messages"
        if sub.poll(int(min(remaining, 0.2) * 1000)):
            messages.append(wire.decode(sub.recv_multipart()))
    return messages


def ranks_of(messages, stream):
    return [m for m in messages if isinstance(m, Rank) and m.stream == stream]


def status_now(daemon) -> dict:
    reply = daemon.request("status")
    assert reply.ok, reply.error
    return reply.result


# -- item 1: a huge frame time --------------------------------------------------------------

def test_huge_frame_times_over_zeromq_and_osc_leave_the_daemon_serving(daemon):
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    pub = publisher(daemon)
    osc_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = motion_frames("good")
        bad = motion_frames("bad", duration_s=1.0)
        n_bad = 0
        for i, frame in enumerate(good):
            pub.send_multipart(wire.encode(frame))
            if i in (30, 60, 90):  # interleaved: 1e20 stalled the daemon 7 s, 1e21 hung it
                for t in (1e20, 1e21, 1e300):
                    pub.send_multipart(wire.encode(replace(bad[i % len(bad)], t=t)))
                    osc_in.sendto(osc.frame_bundle(replace(bad[i % len(bad)], stream="bad-osc", t=t)), daemon.osc)
                    n_bad += 2
            time.sleep(0.001)
        messages = drain(sub, lambda ms: any(r.seq >= good[-1].seq - 4 for r in ranks_of(ms, "good")))
        assert len(ranks_of(messages, "good")) > 20
        assert daemon.request("ping").result == "pong"
        status = status_now(daemon)
        assert status["drops"]["time_out_of_range"] == n_bad
    finally:
        sub.close(linger=0)
        pub.close(linger=0)
        osc_in.close()


# -- item 2: seq 1 then 2^64 - 1 ----------------------------------------------------------------

def test_seq_jump_to_uint64_max_keeps_status_flowing(daemon):
    pub = publisher(daemon)
    sub = daemon.subscriber()
    try:
        frames = motion_frames("jumpy", duration_s=1.0)
        for frame, seq in zip(frames[:4], (1, 2**64 - 1, 2**64 - 2, 2**64 - 3)):
            pub.send_multipart(wire.encode(replace(frame, seq=seq)))
        deadline = time.monotonic() + WAIT_S
        while not any(s["stream"] == "jumpy" for s in daemon.request("list_streams").result):
            assert time.monotonic() < deadline, "the daemon never opened the stream"
        # The old daemon died at the next status encode (seq_gap passed 2^64).
        statuses = [m for m in drain(sub, lambda ms: sum(isinstance(m, Status) for m in ms) >= 3)
                    if isinstance(m, Status)]
        assert all(0 <= v < 2**64 for s in statuses for v in s.drops.values())
        assert statuses[-1].drops["seq_gap"] == 0
        assert status_now(daemon)["counts"]["seq_jumps"] == 1
    finally:
        sub.close(linger=0)
        pub.close(linger=0)


# -- item 3: a flood of one-frame ids -------------------------------------------------------------

def test_a_real_stream_gets_rankings_under_a_flood_of_one_frame_ids(daemon):
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    pub = publisher(daemon)
    try:
        junk = motion_frames("x", duration_s=0.2)[0]
        for i in range(300):  # every one of the 64 stream slots is taken by junk first
            pub.send_multipart(wire.encode(replace(junk, stream=f"junk-{i}")))
        real = motion_frames("performer")
        for i, frame in enumerate(real):
            pub.send_multipart(wire.encode(frame))
            for j in range(3):  # and the flood goes on
                pub.send_multipart(wire.encode(replace(junk, stream=f"junk-{1000 + 3 * i + j}")))
            time.sleep(0.002)
        messages = drain(sub, lambda ms: any(r.seq >= real[-1].seq - 4 for r in ranks_of(ms, "performer")))
        assert len(ranks_of(messages, "performer")) > 20
        listed = {s["stream"]: s for s in daemon.request("list_streams").result}
        assert listed["performer"]["established"]
    finally:
        sub.close(linger=0)
        pub.close(linger=0)


# -- item 10: MAXMSGSIZE applies -------------------------------------------------------------------

def test_an_oversized_message_is_dropped_by_libzmq_before_python(daemon):
    pub = publisher(daemon)
    other = daemon.context.socket(zmq.PUB)
    other.setsockopt(zmq.LINGER, 0)
    other.connect(daemon.frames)
    try:
        before = status_now(daemon)
        cap = 16 * daemon.service.limits.max_message_bytes
        assert daemon.service.frames.getsockopt(zmq.MAXMSGSIZE) == cap
        # The same bytes arriving whole would be refused in Python as too_large (and first
        # cost their 20 MB there); libzmq drops the sender's connection instead.
        big = [wire.FRAME_TOPIC_PREFIX + b"big", b"\x00" * (20 * 1_048_576)]
        marker = motion_frames("after-big", duration_s=1.0)
        deadline = time.monotonic() + WAIT_S
        other.send_multipart(big)
        i = 0
        while not any(s["stream"] == "after-big" for s in daemon.request("list_streams").result):
            assert time.monotonic() < deadline, "the sender never got through again after its big message"
            other.send_multipart(wire.encode(marker[i % len(marker)]))  # it reconnects by itself
            i += 1
            time.sleep(0.01)
        after = status_now(daemon)
        assert after["drops"]["too_large"] == before["drops"]["too_large"]
        # the daemon goes on serving the other sender
        pub.send_multipart(wire.encode(motion_frames("still-good", duration_s=0.2)[0]))
        deadline = time.monotonic() + WAIT_S
        while not any(s["stream"] == "still-good" for s in daemon.request("list_streams").result):
            assert time.monotonic() < deadline
    finally:
        other.close(linger=0)
        pub.close(linger=0)


# -- item 11 / issue 10.6: frames_in counts refused OSC datagrams -------------------------------------

def test_frames_in_counts_refused_osc_datagrams_like_zeromq_messages(daemon):
    osc_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pub = publisher(daemon)
    try:
        before = status_now(daemon)
        frames = motion_frames("osc-count", duration_s=0.5)
        for datagram in (b"not osc", b"#bundle\x00 truncated", b"/mw/nope\x00\x00\x00\x00,\x00\x00\x00"):
            osc_in.sendto(datagram, daemon.osc)
        for frame in frames:
            osc_in.sendto(osc.frame_bundle(frame), daemon.osc)
        pub.send_multipart([wire.FRAME_TOPIC_PREFIX + b"z", b"garbage"])
        deadline = time.monotonic() + WAIT_S
        while status_now(daemon)["frames_in"] < before["frames_in"] + 3 + len(frames) + 1:
            assert time.monotonic() < deadline, (status_now(daemon)["frames_in"], before["frames_in"])
        time.sleep(0.2)  # nothing else may arrive late and be counted
        assert status_now(daemon)["frames_in"] == before["frames_in"] + 3 + len(frames) + 1
    finally:
        osc_in.close()
        pub.close(linger=0)


# -- item 13, issue 10.10/10.11: control errors ---------------------------------------------------------

def raw_request(daemon, payload: bytes) -> ControlReply:
    sock = daemon.context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    try:
        sock.connect(daemon.control)
        sock.send_multipart([payload])
        assert sock.poll(int(WAIT_S * 1000)), "no reply"
        reply = wire.decode(sock.recv_multipart())
    finally:
        sock.close(linger=0)
    assert isinstance(reply, ControlReply)
    return reply


def test_control_errors_are_sentences_with_a_reason_code_and_echo_the_id(daemon):
    for args in ({"top_k": float("inf")}, {"window_s": float("nan")}, {"hop_s": float("nan")},
                 {"top_k": float("nan")}, {"min_fill": float("nan")}, {"top_k": 1000}):
        reply = daemon.request("set_params", **args)
        assert not reply.ok and reply.reason == "bad_args", (args, reply)
        assert "Error" not in reply.error and "internal" not in reply.error, reply.error
    assert daemon.request("get_params").result["top_k"] == 5  # nothing changed
    reply = daemon.request("reload", path="")
    assert not reply.ok and reply.reason == "bad_args" and "non-empty" in reply.error
    reply = daemon.request("no_such_command")
    assert not reply.ok and reply.reason == "unknown_command" and "ValueError" not in reply.error
    # A request the decoder refuses still gets its id back when the id could be read.
    bad = msgpack.packb({"v": PROTOCOL_VERSION, "type": "request", "cmd": 5, "id": 4242})
    reply = raw_request(daemon, bad)
    assert not reply.ok and reply.id == 4242 and reply.reason == "bad_schema"
    assert status_now(daemon)["drops"]["internal"] == 0


def test_declare_skeleton_is_validated_as_frames_are_and_can_be_forgotten(daemon):
    for skeleton, joints, reason in (("rig", ["hips", "hips"], "bad_joints"), ("rig", ["hi\x00ps"], "bad_joints"),
                                     ("r" * 129, ["hips"], "too_long"), ("", ["hips"], "bad_value"),
                                     ("rig\n", ["hips"], "bad_value")):
        reply = daemon.request("declare_skeleton", skeleton=skeleton, joints=joints)
        assert not reply.ok and reply.reason == reason, (skeleton, joints, reply)
    limit = 4 * daemon.service.limits.max_streams
    for i in range(limit):
        assert daemon.request("declare_skeleton", skeleton=f"rig-{i}", joints=["a", "b"]).ok
    reply = daemon.request("declare_skeleton", skeleton="one-more", joints=["a", "b"])
    assert not reply.ok and "forget_skeleton" in reply.error
    assert daemon.request("forget_skeleton", skeleton="rig-0").result == {"skeleton": "rig-0", "forgotten": True}
    assert daemon.request("declare_skeleton", skeleton="one-more", joints=["a", "b"]).ok


# -- item 6: seamless reload ---------------------------------------------------------------------------

def test_reload_under_a_running_stream_leaves_no_hole_and_keeps_event_ids(daemon, demo_library):
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX)
    pub = publisher(daemon)
    dealer = daemon.context.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(daemon.control)
    try:
        frames = []
        for k, action in enumerate(("kick", "wave", "squat", "kick")):
            part = motion_frames("live", action=action, duration_s=4.0, seed=k)
            t0 = frames[-1].t + part[1].t if frames else 0.0
            frames += [replace(f, seq=len(frames) + i, t=t0 + f.t) for i, f in enumerate(part)]
        reload_at = {len(frames) // 4, len(frames) // 2, 3 * len(frames) // 4}
        for i, frame in enumerate(frames):
            pub.send_multipart(wire.encode(frame))
            if i in reload_at:  # ctl reload of the same index, and a SIGHUP-style one
                dealer.send_multipart(wire.encode(ControlRequest(cmd="reload", id=i)))
                daemon.service.request_reload()
            time.sleep(0.002)
        messages = drain(sub, lambda ms: any(r.seq >= frames[-1].seq - 4 for r in ranks_of(ms, "live")))
        replies = []
        deadline = time.monotonic() + WAIT_S
        while len(replies) < len(reload_at):
            assert time.monotonic() < deadline, replies
            if dealer.poll(200):
                replies.append(wire.decode(dealer.recv_multipart()))
        assert all(r.ok for r in replies), replies
        assert status_now(daemon)["reload"]["ok"] is True
        reset = daemon.request("reset_stream", stream="live").result
        if reset["events"]:  # the match still active ends now
            messages += drain(sub, lambda ms: any(isinstance(m, Event) and m.kind == "end" for m in ms))

        ranks = ranks_of(messages, "live")
        hop_s = daemon.request("get_params").result["hop_s"]
        gaps = [b.t - a.t for a, b in zip(ranks, ranks[1:])]
        assert max(gaps) <= 2 * hop_s + 0.05, max(gaps)  # the old reload left 0.8-0.9 s holes
        events = [m for m in messages if isinstance(m, Event) and m.stream == "live"]
        starts = [e.event_id for e in events if e.kind == "start"]
        ends = [e.event_id for e in events if e.kind == "end"]
        assert len(starts) >= 2 and starts == sorted(set(starts)), starts
        assert sorted(ends) == starts  # every start has its end, and ids never restart at 1
    finally:
        for s in (sub, pub, dealer):
            s.close(linger=0)


# -- item 9: a non-UTF-8 index path ----------------------------------------------------------------------

def test_an_index_at_a_non_utf8_path_is_served_and_reported(demo_index, tmp_path, daemon_tools):
    odd = os.fsdecode(os.fsencode(str(tmp_path)) + b"/index-\xff")
    try:
        shutil.copytree(demo_index, odd)
    except (OSError, UnicodeError) as exc:
        pytest.skip(f"this file system does not take non-UTF-8 names: {exc}")
    context = zmq.Context()
    port = daemon_tools.free_udp_port()
    service, thread = daemon_tools.start(Path(odd), daemon_tools.config(port), context)
    try:
        sub = context.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, wire.STATUS_TOPIC)
        sub.connect(service.endpoints["results"])
        statuses = []
        deadline = time.monotonic() + WAIT_S
        while len(statuses) < 3:  # the old daemon died at its first status send
            assert time.monotonic() < deadline and thread.is_alive(), "no status from the daemon"
            if sub.poll(200):
                statuses.append(wire.decode(sub.recv_multipart()))
        assert statuses[-1].index_path.endswith("index-\ufffd")
        sub.close(linger=0)
    finally:
        service.request_stop()
        thread.join(10)
        context.destroy(linger=0)
    assert not thread.is_alive()


# -- items 4 and 5: the process -------------------------------------------------------------------------

def serve_command(index: Path, tmp_path: Path, *sets: str) -> list[str]:
    return [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(index),
            "--set", f'zmq.frames="ipc://{tmp_path}/frames.sock"',
            "--set", f'zmq.results="ipc://{tmp_path}/results.sock"',
            "--set", f'zmq.control="ipc://{tmp_path}/control.sock"',
            "--set", "osc.destinations=[]", *sets]


def wait_for_ping(proc: subprocess.Popen, control: str) -> None:
    for _ in range(100):
        try:
            if request(control, "ping", timeout_ms=200).ok:
                return
        except NoAnswer:
            assert proc.poll() is None, proc.communicate()[1]
    pytest.fail("the daemon never answered ping")


@pytest.mark.parametrize("busy", ["zmq.frames", "osc.listen"])
def test_serve_on_a_busy_port_fails_at_once_naming_the_endpoint_and_key(demo_index, tmp_path, busy):
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM if busy == "zmq.frames" else socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    if busy == "zmq.frames":
        holder.listen(1)
    port = holder.getsockname()[1]
    sets = (["--set", f'zmq.frames="tcp://127.0.0.1:{port}"', "--set", "osc.enabled=false"] if busy == "zmq.frames"
            else ["--set", f'osc.listen="127.0.0.1:{port}"'])
    proc = subprocess.Popen(serve_command(demo_index, tmp_path, *sets), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        code = proc.wait(30)  # the old daemon hung here until SIGTERM
        log = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        holder.close()
    assert code == 1, log
    errors = [line for line in log.splitlines() if " ERROR " in line]
    assert len(errors) == 1 and busy in errors[0] and str(port) in errors[0], log
    assert "Traceback" not in log


def test_sighup_with_a_broken_index_on_disk_keeps_the_old_one(demo_index, tmp_path):
    index = tmp_path / "index"
    shutil.copytree(demo_index, index)
    control = f"ipc://{tmp_path}/control.sock"
    proc = subprocess.Popen(serve_command(index, tmp_path, "--set", "osc.enabled=false"), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_ping(proc, control)
        (index / "manifest.json").write_text('{"format": "motionwords-ind')  # truncated
        proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + WAIT_S
        while True:  # the reload is done (and failed) once status reports it
            assert proc.poll() is None, proc.communicate()[1]  # the old daemon exited 2 here
            reload = request(control, "status", timeout_ms=2000).result["reload"]
            if reload is not None:
                break
            assert time.monotonic() < deadline, "the reload never finished"
            time.sleep(0.05)
        assert reload["ok"] is False and "manifest" in reload["error"]
        assert request(control, "list_clips", timeout_ms=2000).ok  # the old index serves
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(15)
        log = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert code == 0, log
    assert "reload of" in log and "failed, keeping" in log


def test_a_loop_that_dies_ends_the_process_with_status_1(demo_index, tmp_path):
    # Anything raised outside the per-message handling (here: the status encode, made to
    # fail) must end the process non-zero with the error logged, never leave it up.
    script = (
        "import sys\n"
        "from motionwords.daemon import service\n"
        "from motionwords.daemon.config import load_config\n"
        "def broken(self):\n"
        "    raise RuntimeError('status encode failed (injected)')\n"
        "service.Service.status = broken\n"
        f"cfg = load_config(None, {{'zmq.frames': 'ipc://{tmp_path}/f.sock', 'zmq.results': 'ipc://{tmp_path}/r.sock',"
        f" 'zmq.control': 'ipc://{tmp_path}/c.sock', 'osc.enabled': False, 'osc.destinations': []}})\n"
        f"sys.exit(service.run_forever(cfg, {str(demo_index)!r}))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert "the service loop died" in proc.stderr and "injected" in proc.stderr


# -- item 8 (daemon side): serve and reload refuse the same hostile index settings ------------------------

@pytest.mark.parametrize("key, value", [("soft_words", 0), ("soft_words", -3), ("soft_words", "three"),
                                        ("soft_words", 1_000_000), ("rate_hz", 1e9)])
def test_serve_and_reload_refuse_an_index_with_hostile_build_settings(daemon, demo_index, tmp_path, key, value):
    import json

    from motionwords.daemon.service import Service
    from motionwords.protocol.errors import IndexFormatError

    bad = tmp_path / "bad.index"
    shutil.copytree(demo_index, bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["config"][key] = value
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(IndexFormatError):  # serve: at start (the CLI prints it in one line, exit 2)
        Service(daemon.service.config, bad, context=daemon.context)
    reply = daemon.request("reload", path=str(bad))  # and on reload, the same rule
    assert not reply.ok and reply.reason == "reload_failed" and "keeps serving" in reply.error
    assert daemon.request("status").result["index_path"] == str(demo_index)
