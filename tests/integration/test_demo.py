"""The README's main job: `motionwords demo` builds, serves, replays and recognises (a faster run)."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from motionwords.clients.demo import run_demo

pytestmark = pytest.mark.integration


def test_demo_recognises_every_held_out_performer(tmp_path):
    out = io.StringIO()
    code = run_demo(workdir=str(tmp_path / "demo"), n_variations=2, n_performers=4, speed=3.0, out=out)
    text = out.getvalue()
    assert code == 0, text
    assert "4/4 performers recognised" in text and "daemon stopped (exit 0)" in text
    assert text.count(" START ") >= 4 and text.count(" END ") >= 4


def test_sigterm_ends_the_demo_and_its_daemon(tmp_path):
    # SIGTERM's default action used to end the demo and leave its daemon running.
    proc = subprocess.Popen([sys.executable, "-m", "motionwords.daemon.cli", "demo", "--workdir", str(tmp_path / "d"),
                             "--variations", "2", "--performers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        pid = None
        for line in proc.stdout:  # the demo prints its daemon's pid once it is ready
            match = re.search(r"daemon running \(pid (\d+)\)", line)
            if match:
                pid = int(match.group(1))
                break
        assert pid is not None, "the demo never said its daemon was running"
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
        deadline = time.monotonic() + 15
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)  # polling a pid: no event to wait on
        assert not _alive(pid), f"the demo's daemon (pid {pid}) outlived the demo"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
