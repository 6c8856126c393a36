"""daemon/security.py without sockets: key files (modes, never overwritten, readable by
zmq.auth), the OSC sender allow-list, the read-only command set, and `motionwords keys`."""

from __future__ import annotations

import stat

import pytest
import zmq.auth

from motionwords.daemon import cli, security
from motionwords.daemon.config import SecurityConfig, load_config
from motionwords.protocol.errors import ConfigError, MotionwordsError, ProtocolError


def test_key_pair_files_are_owner_only_and_zmq_reads_them(tmp_path):
    public_path, secret_path = security.write_key_pair(tmp_path / "k", "alice")
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o700
    assert stat.S_IMODE(public_path.stat().st_mode) == stat.S_IMODE(secret_path.stat().st_mode) == 0o600
    public, secret = zmq.auth.load_certificate(secret_path)
    assert zmq.auth.load_certificate(public_path) == (public, None)
    assert security.load_key_pair(secret_path) == (public, secret)
    assert zmq.curve_public(secret) == public
    assert list(zmq.auth.load_certificates(tmp_path / "k")) == [public]
    assert sorted(p.name for p in (tmp_path / "k").iterdir()) == ["alice.key", "alice.key_secret"]  # no temp left


def test_keys_are_never_overwritten_and_names_are_plain(tmp_path):
    _, secret_path = security.write_key_pair(tmp_path, "alice")
    before = secret_path.read_bytes()
    with pytest.raises(MotionwordsError, match="never overwritten"):
        security.write_key_pair(tmp_path, "alice")
    assert secret_path.read_bytes() == before
    for bad in ("", "../x", "a/b", ".hidden", "tab\t"):
        with pytest.raises(MotionwordsError, match="plain file name"):
            security.write_key_pair(tmp_path, bad)


def test_server_keys_made_once_then_reused(tmp_path):
    cfg = SecurityConfig(key_dir=str(tmp_path / "keys"))
    first = security.ensure_server_keys(cfg)
    assert security.ensure_server_keys(cfg) == first
    assert security.allowed_clients_dir(cfg) == tmp_path / "keys" / "clients"
    (tmp_path / "keys" / "server.key_secret").chmod(0o640)
    with pytest.raises(ConfigError, match="chmod 600"):
        security.ensure_server_keys(cfg)


def test_sender_allow_list():
    allow = security.SenderAllowList(["127.0.0.1", "10.1.0.0/16", "fd00::/8"])
    assert allow.allows(("127.0.0.1", 1)) and allow.allows(("10.1.200.3", 1))
    assert not allow.allows(("127.0.0.2", 1)) and not allow.allows(("10.2.0.1", 1))
    assert allow.allows(("::ffff:10.1.0.9", 1, 0, 0))  # an IPv4 sender on a dual-stack socket
    assert allow.allows(("fd12::1", 1, 0, 0)) and not allow.allows(("fe80::1%lo", 1, 0, 0))
    assert not allow.allows(("not-an-address", 1))
    assert security.SenderAllowList([]).allows(("203.0.113.9", 1))  # empty: everyone


def test_allow_senders_are_validated_by_config():
    with pytest.raises(ConfigError, match=r"osc\.allow_senders\[1\]"):
        load_config(None, {"osc.allow_senders": ["10.0.0.1", "ten.zero"]})


def test_read_only_refuses_exactly_the_mutating_commands():
    for cmd in security.MUTATING_COMMANDS:
        with pytest.raises(ProtocolError, match="read-only") as info:
            security.check_command(cmd, read_only=True)
        assert info.value.reason == "control_read_only"
        security.check_command(cmd, read_only=False)
    for cmd in security.READ_ONLY_COMMANDS:
        security.check_command(cmd, read_only=True)
    assert security.MUTATING_COMMANDS == {"reload", "set_params", "reset_stream", "declare_skeleton",
                                          "forget_skeleton"}


def test_keys_command_makes_allows_and_lists(tmp_path, capsys):
    keys = tmp_path / "keys"
    common = ["--set", f'security.key_dir="{keys}"']
    assert cli.main(["keys", "server", *common]) == 0
    assert cli.main(["keys", "client", "stage-pc", "-o", str(tmp_path / "mine"), "--allow", *common]) == 0
    assert (keys / "clients" / "stage-pc.key").is_file() and (tmp_path / "mine" / "stage-pc.key_secret").is_file()
    capsys.readouterr()
    assert cli.main(["keys", "list", *common]) == 0
    out = capsys.readouterr().out
    public, _ = zmq.auth.load_certificate(tmp_path / "mine" / "stage-pc.key")
    assert "server" in out and "stage-pc" in out and public.decode() in out
    assert cli.main(["keys", "client", "stage-pc", "-o", str(tmp_path / "mine"), *common]) == 1  # exists: the job fails
