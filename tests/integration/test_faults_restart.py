"""Fault: the daemon process is killed (SIGKILL) in the middle of a replay and started again on
the same ports. The replay and the subscriber are left alone: their sockets reconnect by
themselves, and recognition of the ongoing replay resumes within 1 s of stream time.

(test_restart.py covers a clean stop and restart of an in-thread daemon; this one is a real
process that gets no chance to clean up.)
"""

from __future__ import annotations

import threading
import time

import pytest
import zmq
from faults_support import DaemonProcess, hop_gaps, top_label

from motionwords.clients.monitor import Monitor
from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.protocol.messages import Rank

pytestmark = pytest.mark.integration

HOP_S = 0.1
FRAME_TIME_S = 1 / 30


class _Subscriber(threading.Thread):
    """The project's own subscriber (Monitor), read in a thread; it is never re-created."""

    def __init__(self, monitor: Monitor) -> None:
        super().__init__(daemon=True)
        self.monitor = monitor
        self.ranks: list[tuple[float, Rank]] = []
        self.stop_event = threading.Event()

    def run(self) -> None:
        for msg in self.monitor.messages(stop=self.stop_event):
            if isinstance(msg, Rank):
                self.ranks.append((time.monotonic(), msg))

    def after(self, t_s: float) -> list[Rank]:
        return [r for at, r in list(self.ranks) if at >= t_s]

    def wait(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.02)


def test_sigkill_mid_replay_resumes_within_a_second_of_stream_time(demo_index, demo_library, tmp_path, capsys):
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    ctx = zmq.Context()
    stop = threading.Event()
    source = load_sources([demo_library / "walk_0.bvh"], stream="performer")
    replay = threading.Thread(target=lambda: Replayer(daemon.endpoint("frames"), context=ctx).run(
        source, loop=True, speed=1.0, stop=stop), daemon=True)
    sub = _Subscriber(Monitor(daemon.endpoint("results"), ["performer"], context=ctx))
    try:
        sub.start()
        replay.start()
        sub.wait(lambda: any(top_label(r) == "walk" for r in sub.after(0)), 10.0, "the first daemon's walk rankings")
        before = max(r.seq for r in sub.after(0))

        daemon.kill()
        t_killed = time.monotonic()
        daemon.start()  # same ports; the replay and the subscriber are not touched
        t_ready = time.monotonic()
        # The first frame the new process took: the stream's first state it reports.
        first = None
        while first is None:
            assert time.monotonic() < t_ready + 10.0, "the new daemon never saw the replay"
            first = next((s for s in daemon.ctl("list_streams").result if s["stream"] == "performer"), None)
        t_first = first["last_t"] - (first["frames"] - 1) * FRAME_TIME_S
        sub.wait(lambda: sub.after(t_killed), 10.0, "a ranking from the restarted daemon")
        t_resumed = time.monotonic()
        resumed = sub.after(t_killed)[0]
        sub.wait(lambda: max((r.t for r in sub.after(t_killed)), default=0) >= resumed.t + 2.0, 10.0,
                 "two seconds of rankings after the restart")
        # Rankings the new daemon published before the subscriber had reconnected never reach
        # it (PUB/SUB): count them from the daemon's own total, with the replay stopped.
        stop.set()
        replay.join(5)
        time.sleep(0.5)  # the last rankings in flight
        n_published = daemon.ctl("status").result["frames_out"]
        after = sub.after(t_killed)
    finally:
        stop.set()
        replay.join(5)
        sub.stop_event.set()
        sub.join(5)
        sub.monitor.close()
        daemon.stop()
        ctx.destroy(linger=0)

    assert resumed.seq > before
    assert not hop_gaps(after, HOP_S, FRAME_TIME_S)  # from the first one received on, every hop is ranked
    n_missed = n_published - len(after)
    assert 0 <= n_missed
    stream_delay_s = resumed.t - n_missed * HOP_S - t_first  # the daemon's first ranking, seen or not
    assert stream_delay_s <= 1.0, (resumed.t, n_missed, t_first)
    window = [r for r in after if r.t <= resumed.t + 2.0]
    labels = [top_label(r) for r in window]
    assert labels.count("walk") > len(labels) / 2, labels
    with capsys.disabled():
        print(f"\n[faults/restart] SIGKILL -> ready {t_ready - t_killed:.2f} s wall; first ranking "
              f"{stream_delay_s:.2f} s of stream time after the first frame the new process took; the subscriber "
              f"had its first {t_resumed - t_ready:.2f} s wall after ready ({n_missed} published before it was back); "
              f"{labels.count('walk')}/{len(labels)} walk")
