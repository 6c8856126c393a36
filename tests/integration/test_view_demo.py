"""``motionwords demo --view``: the demo serves the stage view, prints its URL, and lasts until stopped."""

from __future__ import annotations

import asyncio
import io
import json
import re
import threading
import time
import urllib.request

import pytest

from motionwords.clients.demo import run_demo

pytestmark = pytest.mark.integration
websockets = pytest.importorskip("websockets", reason="the view needs the websockets package (the view extra)")

TIMEOUT_S = 90.0


class Lines(io.TextIOBase):
    """A thread-safe text sink the test can wait on."""

    def __init__(self) -> None:
        self.text = ""
        self.changed = threading.Condition()

    def write(self, s: str) -> int:
        with self.changed:
            self.text += s
            self.changed.notify_all()
        return len(s)

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while (m := re.search(pattern, self.text)) is None:
                left = deadline - time.monotonic()
                assert left > 0, f"no {pattern!r} in the demo's output:\n{self.text}"
                self.changed.wait(left)
        return m


async def _ranks_for(url: str, seconds: float) -> list[tuple[float, dict]]:
    """Every rank of the feed for ``seconds`` after the first one, with its arrival time."""
    got: list[tuple[float, dict]] = []
    async with websockets.connect(url) as ws:
        while not got or got[-1][0] - got[0][0] < seconds:
            m = json.loads(await asyncio.wait_for(ws.recv(), 20))
            if m["type"] == "rank" and m["results"]:
                got.append((time.monotonic(), m))
    return got


def test_demo_view_serves_the_page_until_stopped(tmp_path):
    out, stop, result = Lines(), threading.Event(), []
    demo = threading.Thread(target=lambda: result.append(run_demo(
        workdir=str(tmp_path / "demo"), n_variations=1, n_performers=2, speed=2.0, out=out,
        view="127.0.0.1:0", stop=stop)), daemon=True)
    demo.start()
    try:
        url = out.wait_for(r"stage view: open (http://127\.0\.0\.1:\d+/)", TIMEOUT_S).group(1)
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"motionwords stage view" in r.read()
        # The performers loop while someone watches: ranks still come 5 s after the first, where
        # one pass of the held-out clips (at most 6 s long, at speed 2) takes 3 s.
        ranks = asyncio.run(_ranks_for(url.replace("http", "ws") + "ws", 5.0))
        assert all(m["stream"].startswith("performer-") for _, m in ranks)
        assert ranks[-1][0] - ranks[0][0] >= 5.0 and demo.is_alive()
    finally:
        stop.set()
        demo.join(TIMEOUT_S)
    assert not demo.is_alive() and result, out.text
    assert "daemon stopped (exit 0)" in out.text
