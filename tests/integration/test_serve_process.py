"""`motionwords serve` as a process: SIGHUP reloads the index, SIGTERM stops it cleanly (exit 0)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from motionwords.clients.control import NoAnswer, request

pytestmark = pytest.mark.integration


def test_sighup_reloads_and_sigterm_exits_zero(demo_index, tmp_path):
    control = f"ipc://{tmp_path}/control.sock"
    cmd = [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(demo_index),
           "--set", f'zmq.frames="ipc://{tmp_path}/frames.sock"', "--set", f'zmq.results="ipc://{tmp_path}/results.sock"',
           "--set", f'zmq.control="{control}"', "--set", "osc.enabled=false", "--set", "osc.destinations=[]"]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(100):
            try:
                if request(control, "ping", timeout_ms=200).ok:
                    break
            except NoAnswer:
                assert proc.poll() is None, proc.stderr.read()
        else:
            pytest.fail("the daemon never answered ping")
        proc.send_signal(signal.SIGHUP)
        # The index loads off the loop and is swapped in between two messages; the control
        # status reports the last reload's outcome once it is done.
        for _ in range(100):
            if request(control, "status", timeout_ms=1000).result.get("reload") is not None:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(15)
        log = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert code == 0, log
    assert "reloaded index" in log and "stopped:" in log
