"""Security on real sockets: CURVE refuses clients without an allowed key and serves those with
one (control, results and frames), OSC datagrams from senders outside ``osc.allow_senders``
are dropped and counted, and a read-only control channel refuses the commands that change
the daemon while still answering the others."""

from __future__ import annotations

import socket
import stat
import time

import pytest
import zmq

from motionwords.clients import synth
from motionwords.clients.control import NoAnswer, request
from motionwords.clients.curve import CurveClient
from motionwords.clients.monitor import Monitor
from motionwords.daemon import cli, security
from motionwords.protocol import osc, wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame, Status

pytestmark = pytest.mark.integration

NO_ANSWER_MS = 1500


def _frames(stream: str, n: int = 30) -> list[Frame]:
    motion = synth.generate(synth.ClipSpec("wave", duration_s=2.0))
    positions = forward_kinematics(motion)
    return [Frame(stream=stream, seq=i, t=i * motion.frame_time_s, positions=p, joints=motion.skeleton.names)
            for i, p in enumerate(positions[:n])]


@pytest.fixture
def curve_daemon(daemon_factory, tmp_path):
    keys = tmp_path / "keys"
    daemon = daemon_factory(**{"security.curve": True, "security.key_dir": str(keys), "osc.enabled": False,
                               "osc.destinations": []})
    allowed_pub, allowed_secret = security.write_key_pair(tmp_path / "alice", "alice")
    (keys / "clients" / "alice.key").write_text(allowed_pub.read_text())
    _, stranger_secret = security.write_key_pair(tmp_path / "mallory", "mallory")
    server_key = keys / "server.key"
    return (daemon, CurveClient.from_files(server_key, allowed_secret),
            CurveClient.from_files(server_key, stranger_secret))


def test_curve_daemon_made_its_key_pair_owner_only(curve_daemon, tmp_path):
    keys = tmp_path / "keys"
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    for name in ("server.key", "server.key_secret"):
        assert stat.S_IMODE((keys / name).stat().st_mode) == 0o600, name
    public, secret = security.load_key_pair(keys / "server.key_secret")
    assert len(public) == len(secret) == 40 and public != secret


def test_curve_control_refuses_clients_without_an_allowed_key(curve_daemon):
    daemon, alice, mallory = curve_daemon
    ctx = daemon.context
    with pytest.raises(NoAnswer):  # no CURVE at all: the handshake never completes
        request(daemon.control, "ping", timeout_ms=NO_ANSWER_MS, context=ctx)
    with pytest.raises(NoAnswer):  # CURVE with a key the daemon does not know: ZAP refuses it
        request(daemon.control, "ping", timeout_ms=NO_ANSWER_MS, context=ctx, curve=mallory)
    assert request(daemon.control, "ping", context=ctx, curve=alice).result == "pong"
    drops = request(daemon.control, "status", context=ctx, curve=alice).result["drops"]
    assert drops["curve_client_refused"] >= 1, drops


def test_curve_results_and_frames_reach_only_allowed_clients(curve_daemon):
    daemon, alice, mallory = curve_daemon
    ctx = daemon.context
    with Monitor(daemon.results, status=True, context=ctx, curve=alice) as good, \
            Monitor(daemon.results, status=True, context=ctx) as plain, \
            Monitor(daemon.results, status=True, context=ctx, curve=mallory) as stranger:
        assert isinstance(good.recv(5.0), Status)
        assert plain.recv(NO_ANSWER_MS / 1000) is None
        assert stranger.recv(0.1) is None  # it waited as long as the others above
    seen = {}
    for name, keys in (("stranger", mallory), ("plain", None), ("alice", alice)):
        pub = ctx.socket(zmq.PUB)
        pub.setsockopt(zmq.LINGER, 0)
        if keys is not None:
            keys.apply(pub)
        pub.connect(daemon.frames)
        try:
            deadline = time.monotonic() + NO_ANSWER_MS / 1000
            frames = _frames(f"from-{name}")
            while time.monotonic() < deadline and not seen.get(name):
                for frame in frames[:3]:
                    pub.send_multipart(wire.encode(frame))
                frames = [Frame(stream=f.stream, seq=f.seq + 3, t=f.t + 0.1, positions=f.positions, joints=f.joints)
                          for f in frames]
                streams = request(daemon.control, "list_streams", context=ctx, curve=alice).result
                seen[name] = any(s["stream"] == f"from-{name}" for s in streams)
        finally:
            pub.close(linger=0)
    assert seen == {"stranger": False, "plain": False, "alice": True}


def test_ctl_command_line_takes_the_curve_keys(curve_daemon, tmp_path, capsys):
    daemon, _, _ = curve_daemon
    argv = ["ctl", "ping", "--endpoint", daemon.control, "--server-key", str(tmp_path / "keys" / "server.key"),
            "--client-key", str(tmp_path / "alice" / "alice.key_secret")]
    assert cli.main(argv) == 0
    assert "pong" in capsys.readouterr().out
    assert cli.main(argv[:-2]) == 2  # one key without the other is a usage error
    assert "both --server-key" in capsys.readouterr().err


def test_secret_key_readable_by_others_is_refused(tmp_path):
    _, secret = security.write_key_pair(tmp_path, "leaky")
    secret.chmod(0o644)
    with pytest.raises(Exception, match="chmod 600"):
        security.load_key_pair(secret)
    with pytest.raises(Exception, match="chmod 600"):
        CurveClient.from_files(tmp_path / "leaky.key", secret)


def test_osc_from_a_sender_outside_the_allow_list_is_dropped_and_counted(daemon_factory):
    daemon = daemon_factory(**{"osc.allow_senders": ["127.0.0.1"]})
    outsider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    insider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        outsider.bind(("127.0.0.2", 0))  # Linux routes all of 127/8 to lo: a second source address
        insider.bind(("127.0.0.1", 0))
        for frame in _frames("outsider", 10):
            outsider.sendto(osc.frame_bundle(frame), daemon.osc)
        for frame in _frames("insider", 10):
            insider.sendto(osc.frame_bundle(frame), daemon.osc)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # UDP: poll until both senders' datagrams were read
            status = daemon.request("status").result
            streams = {s["stream"] for s in daemon.request("list_streams").result}
            if status["drops"]["osc_sender_refused"] >= 10 and "insider" in streams:
                break
            time.sleep(0.05)
        assert status["drops"]["osc_sender_refused"] == 10, status["drops"]
        assert streams == {"insider"}
    finally:
        outsider.close()
        insider.close()


@pytest.mark.parametrize("cmd, args", [("reload", {}), ("set_params", {"top_k": 3}),
                                       ("reset_stream", {"stream": "x"}),
                                       ("declare_skeleton", {"skeleton": "s", "joints": ["a"]}),
                                       ("forget_skeleton", {"skeleton": "s"})])
def test_read_only_control_refuses_changes_and_answers_the_rest(daemon_factory, cmd, args):
    daemon = daemon_factory(**{"security.control_read_only": True})
    refused = daemon.request(cmd, **args)
    assert not refused.ok and "read-only" in refused.error and cmd in refused.error
    assert daemon.request("ping").result == "pong"
    status = daemon.request("status")
    assert status.ok and status.result["drops"]["control_read_only"] == 1
    assert daemon.request("get_params").result["top_k"] == 5  # set_params changed nothing
    assert daemon.request("list_clips").ok and daemon.request("list_streams").ok


def test_off_host_settings_warn_at_start(caplog):
    from motionwords.daemon.config import load_config

    config = load_config(None, {"service.allow_remote": True, "zmq.control": "tcp://0.0.0.0:5772",
                                "osc.listen": "0.0.0.0:5773"})
    with caplog.at_level("WARNING", logger="motionwords.daemon.security"):
        security.warn_exposure(config)
    text = caplog.text
    assert "zmq.control off loopback without CURVE" in text and "osc.allow_senders" in text
    caplog.clear()
    safe = load_config(None, {"service.allow_remote": True, "zmq.control": "tcp://0.0.0.0:5772",
                              "security.curve": True, "osc.allow_senders": ["10.0.0.0/8"],
                              "osc.listen": "0.0.0.0:5773"})
    with caplog.at_level("WARNING", logger="motionwords.daemon.security"):
        security.warn_exposure(safe)
    assert caplog.text == ""
