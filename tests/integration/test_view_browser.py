"""The stage view in a real headless browser: Debian's chromium driven by Playwright for Python.

A daemon (in a thread, on fixed loopback ports so it can be restarted in place), the view
(``ViewServer``) and a replay of two generated clips that are not in the library; the page
must show both performers with the right top-1 label, at least one start event each, skeleton
joints that move (two screenshots of the live canvas differ), the banner once the daemon is
stopped and the live page again once it is back. The rank-to-page latency (the daemon's
publish time against the page's receive time, one machine clock) is printed, never asserted.
The screenshot goes to ``out/view-screenshot.png`` (``MW_VIEW_SCREENSHOT`` overrides), the
path the README names; CI keeps it as an artefact.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from motionwords.clients import synth
from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.protocol.bvh import write_bvh

pytestmark = pytest.mark.integration

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
SCREENSHOT = Path(os.environ.get("MW_VIEW_SCREENSHOT") or Path(__file__).resolve().parents[2] / "out" /
                  "view-screenshot.png")
PERFORMERS = ("walk", "jump")
WAIT_MS = 20_000


def _playwright():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("Playwright for Python is not installed (pip install playwright; the test extra has it)")
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no chromium at {CHROMIUM} (apt-get install -y chromium; .ci/run does)")
    pytest.importorskip("websockets", reason="the view needs the websockets package (the view extra)")
    return sync_playwright


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PublishClock:
    """Wraps a Service's ``_send``: the wall-clock time each rank was handed to the PUB socket."""

    def __init__(self) -> None:
        self.ranks: dict[tuple[str, int], float] = {}

    def wrap(self, service) -> None:
        send = service._send

        def timed(parts: list[bytes]) -> None:
            t = time.time()
            send(parts)
            if parts[0].startswith(b"rank/"):
                from motionwords.protocol import wire

                msg = wire.decode(parts)
                self.ranks[(msg.stream, msg.seq)] = t

        service._send = timed


def _wait_label(page, stream: str, label: str) -> None:
    page.wait_for_function(
        "([s, l]) => { const e = document.querySelector(`[data-stream=\"${s}\"] .top1-label`);"
        " return e && e.textContent === l; }", arg=[stream, label], timeout=WAIT_MS)


def test_stage_view_in_chromium(demo_index, daemon_tools, tmp_path, capsys):
    sync_playwright = _playwright()
    from motionwords.clients.view import ViewServer

    queries = tmp_path / "queries"
    queries.mkdir()
    for spec in synth.query_specs(seed=1):
        if spec.action in PERFORMERS:
            write_bvh(queries / f"performer-{spec.action}.bvh", synth.generate(spec))
    sources = load_sources(sorted(queries.glob("*.bvh")))
    ports = [_free_tcp_port() for _ in range(3)]
    endpoints = {k: f"tcp://127.0.0.1:{p}" for k, p in zip(("zmq.frames", "zmq.results", "zmq.control"), ports)}
    osc_port = daemon_tools.free_udp_port()
    config = daemon_tools.config(osc_port, **endpoints, **{"osc.enabled": False})
    ctx = zmq.Context()
    clock = PublishClock()
    stop_replay = threading.Event()
    service = thread = view = browser = None
    user_data = tempfile.mkdtemp(prefix="mw-chromium-")
    try:
        service, thread = daemon_tools.start(demo_index, config, ctx)
        clock.wrap(service)
        view = ViewServer(endpoints["zmq.results"], endpoints["zmq.control"], "127.0.0.1:0", demo_index,
                          stale_status_s=1.5)
        url = view.start()
        replay = threading.Thread(target=lambda: Replayer(endpoints["zmq.frames"], context=ctx).run(
            sources, loop=True, speed=1.0, stop=stop_replay), daemon=True)
        replay.start()
        with sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                user_data, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                viewport={"width": 1360, "height": 820})
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            t_open = time.time()
            page.goto(url)

            # Both performers, each with its right top-1 label and at least one start event.
            for action in PERFORMERS:
                _wait_label(page, f"performer-{action}", action)
            for action in PERFORMERS:
                page.wait_for_selector(f'[data-stream="performer-{action}"] .event.start', timeout=WAIT_MS)
                assert action in page.inner_text(f'[data-stream="performer-{action}"] .events')
            assert page.is_hidden("#banner")
            # The library clips' poses came from the index: the top clip of each is drawn.
            page.wait_for_function("() => window.mwState.clips.size > 0 && "
                                   "[...window.mwState.clips.values()].some((c) => c.data)", timeout=WAIT_MS)

            # Joints are drawn and move: two screenshots of the live canvas differ.
            live = page.locator('[data-stream="performer-walk"] canvas.live-canvas')
            first = live.screenshot()
            page.wait_for_timeout(300)
            second = live.screenshot()
            assert first != second
            SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SCREENSHOT))

            # Rank-to-page latency: the daemon's publish time against the page's receive time,
            # over 2 s after the screenshots (a screenshot stalls the page's renderer for
            # ~100 ms, which no stage does; ranks published before the page opened came in
            # its snapshot and are left out too).
            t_measure = max(t_open, time.time())
            page.wait_for_timeout(2000)
            log = page.evaluate("window.mwRankLog")
            delays = [t_ms - 1000.0 * clock.ranks[(s, q)] for s, q, t_ms in log
                      if clock.ranks.get((s, q), 0.0) > t_measure]
            assert delays, "no rank of the page was matched to a publish time"

            # The daemon goes away: the banner says so; it comes back: the page recovers, with
            # new rankings and new match events.
            starts = page.locator('[data-stream="performer-walk"] .event.start').count()
            service.request_stop()
            thread.join(10)
            page.wait_for_selector("#banner", state="visible", timeout=WAIT_MS)
            assert "Daemon unreachable" in page.inner_text("#banner")
            service, thread = daemon_tools.start(demo_index, config, ctx)
            page.wait_for_selector("#banner", state="hidden", timeout=WAIT_MS)
            for action in PERFORMERS:
                _wait_label(page, f"performer-{action}", action)
            page.wait_for_function(
                "(n) => document.querySelectorAll('[data-stream=\"performer-walk\"] .event.start').length > n",
                arg=starts, timeout=WAIT_MS)
            assert not errors, errors
            browser.close()
            browser = None
        ms = np.array(delays)
        with capsys.disabled():
            print(f"\n[view] rank-to-page latency over {ms.size} ranks: p50 {np.percentile(ms, 50):.1f} ms, "
                  f"p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms; screenshot {SCREENSHOT}")
    finally:
        stop_replay.set()
        if view is not None:
            view.stop()
        if service is not None:
            service.request_stop()
            thread.join(10)
        ctx.destroy(linger=0)
        shutil.rmtree(user_data, ignore_errors=True)
