"""The machine a benchmark ran on, printed at the top of its output (shared by tests/bench scripts).

``describe()`` gives one block of text: cores (and the ones this process may use), the load
average (other work on a shared machine moves every wall-clock figure), Python, numpy, the
BLAS numpy calls (threadpoolctl when installed, else ``numpy.show_config``) and pyzmq/libzmq.
"""

from __future__ import annotations

import contextlib
import io
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["chunked_best_s", "describe", "load_note", "rss_mb", "start_serve"]


def _blas() -> str:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        threadpool_info = None
    if threadpool_info is not None:
        libs = [f"{i.get('internal_api')} {i.get('version')} ({i.get('num_threads')} threads)"
                for i in threadpool_info() if i.get("user_api") == "blas"]
        if libs:
            return ", ".join(libs)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        np.show_config()
    lines = [ln.strip() for ln in buf.getvalue().splitlines() if "name" in ln.lower()]
    return "; ".join(lines[:2]) or "unknown"


def load_note() -> str:
    """``load 1/5/15 min a b c on N cores`` (Unix), flagged when above the core count."""
    try:
        load = os.getloadavg()
    except OSError:
        return "load average unknown"
    cores = os.cpu_count() or 1
    flag = f"  ** LOADED: {load[0] / cores:.1f}x the cores; wall-clock figures are pessimistic **" \
        if load[0] > cores else ""
    return f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {cores} cores{flag}"


def describe() -> str:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    try:
        import zmq
        zmq_text = f"pyzmq {zmq.__version__} (libzmq {zmq.zmq_version()})"
    except ImportError:
        zmq_text = "pyzmq absent"
    return "\n".join((
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores ({usable} usable), "
        f"{platform.system()} {platform.release()}",
        f"python {sys.version.split()[0]} ({platform.python_implementation()}), numpy {np.__version__}, "
        f"BLAS {_blas()}, {zmq_text}",
        load_note(),
    ))


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of process ``pid`` in MB (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


if __name__ == "__main__":
    print(describe())


def start_serve(index: Path, ports: dict[str, int], *settings: str) -> subprocess.Popen:
    """``motionwords serve`` of ``index`` on loopback ``ports`` (frames, results, control), OSC off.

    ``settings``: more ``KEY=VALUE`` overrides (``--set``), after the defaults here (log level
    WARNING). Returns once the daemon answers ``ping``; exits the script if it never does.
    """
    from motionwords.clients.control import NoAnswer, request

    cmd = [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(index),
           "--set", f'zmq.frames="tcp://127.0.0.1:{ports["frames"]}"',
           "--set", f'zmq.results="tcp://127.0.0.1:{ports["results"]}"',
           "--set", f'zmq.control="tcp://127.0.0.1:{ports["control"]}"',
           "--set", "osc.enabled=false", "--set", "osc.destinations=[]", "--set", 'service.log_level="WARNING"']
    for setting in settings:
        cmd += ["--set", setting]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    for _ in range(300):
        try:
            if request(f"tcp://127.0.0.1:{ports['control']}", "ping", timeout_ms=200).ok:
                return proc
        except NoAnswer:
            if proc.poll() is not None:  # it exited (a bad setting, a busy port): no point waiting
                break
    proc.kill()
    raise SystemExit("daemon did not start")


def chunked_best_s(fn: Callable[[list], object], items: list, repeat: int, chunk: int = 50) -> float:
    """Sum over chunks of ``chunk`` items of the best of ``repeat`` timings of ``fn(chunk)``, seconds.

    Short chunks fit between other processes' time slices on a busy machine, whichever
    function is timed, so two functions of very different cost are compared fairly.
    """
    chunks = [items[i:i + chunk] for i in range(0, len(items), chunk)]
    best = [float("inf")] * len(chunks)
    for _ in range(repeat):
        for k, part in enumerate(chunks):
            t0 = time.perf_counter()
            fn(part)
            best[k] = min(best[k], time.perf_counter() - t0)
    return sum(best)
