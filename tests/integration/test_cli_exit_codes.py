"""A daemon that does not answer: every client says so in one line naming the endpoint and the
timeout, and exits 1 (the job failed), never 2 (usage) and never with a traceback."""

from __future__ import annotations

import socket

import pytest

from motionwords.clients import command
from motionwords.daemon import cli

pytestmark = pytest.mark.integration


def _nothing_listens() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def _one_error_line(capsys, name: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"motionwords {name}: error: ") and "Traceback" not in err[0]
    return err[0]


def test_ctl_without_a_daemon_names_the_endpoint_and_the_timeout(capsys):
    control = _nothing_listens()
    assert cli.main(["ctl", "ping", "--endpoint", control, "--timeout-ms", "150"]) == command.EXIT_FAILED
    line = _one_error_line(capsys, "ctl")
    assert f"no daemon answered on {control} within 150 ms" in line


def test_ctl_status_all_names_every_daemon_that_did_not_answer(capsys):
    a, b = _nothing_listens(), _nothing_listens()
    assert cli.main(["ctl", "status", "--all", f"{a},{b}", "--timeout-ms", "150"]) == command.EXIT_FAILED
    err = capsys.readouterr().err
    assert a in err and b in err and "Traceback" not in err


def test_tag_through_an_absent_daemon_fails_in_one_line(tmp_path, capsys, demo_library):
    control = _nothing_listens()
    out = tmp_path / "tags.csv"
    code = cli.main(["tag", str(demo_library / "walk_0.bvh"), "--daemon", "--control", control,
                     "-o", str(out), "--quiet"])
    assert code == command.EXIT_FAILED
    assert f"no daemon answered on {control}" in _one_error_line(capsys, "tag")
    assert not out.exists()


def test_request_turns_an_endpoint_zeromq_refuses_into_a_motionwords_error():
    from motionwords.clients.control import request
    from motionwords.protocol.errors import MotionwordsError

    with pytest.raises(MotionwordsError, match="cannot connect to '5772'"):
        request("5772", "ping", timeout_ms=100)
