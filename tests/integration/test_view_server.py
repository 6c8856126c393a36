"""The stage view's server over real sockets: HTTP routes, the WebSocket JSON feed, a stalled page.

``ViewServer`` runs in its own thread (its asyncio loop), subscribed either to the real daemon
of the integration fixtures or to a bare ZeroMQ PUB this test drives; the pages are
``websockets`` clients, and one raw TCP client that completes the handshake and never reads.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import zmq

from motionwords.protocol import wire
from motionwords.protocol.messages import Rank, RankEntry, Status

pytestmark = pytest.mark.integration
websockets = pytest.importorskip("websockets", reason="the view needs the websockets package (the view extra)")

TIMEOUT_S = 10.0


def _get(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=TIMEOUT_S) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers.get("Content-Type", ""), exc.read()


async def _collect(url: str, want, timeout_s: float = TIMEOUT_S) -> list[dict]:
    """Messages of the feed until ``want(messages)`` is true (or the timeout: then fail)."""
    got: list[dict] = []
    async with websockets.connect(url, max_size=None) as ws:
        deadline = time.monotonic() + timeout_s
        while not want(got):
            left = deadline - time.monotonic()
            assert left > 0, f"feed never satisfied the test; last types: {[m['type'] for m in got[-10:]]}"
            got.append(json.loads(await asyncio.wait_for(ws.recv(), left)))
    return got


@pytest.fixture
def view_factory():
    from motionwords.clients.view import ViewServer

    servers: list[ViewServer] = []

    def factory(results: str, control: str, **kwargs) -> ViewServer:
        server = ViewServer(results, control, "127.0.0.1:0", **kwargs)
        server.start()
        servers.append(server)
        return server

    yield factory
    for server in servers:
        server.stop()


def test_routes_and_feed_with_a_real_daemon(daemon, demo_index, demo_library, view_factory):
    from motionwords.clients.replay import Replayer
    from motionwords.clients.schedule import load_sources

    view = view_factory(daemon.results, daemon.control, index=demo_index)
    status, ctype, body = _get(view.url)
    assert status == 200 and ctype.startswith("text/html") and b'<script src="app.js">' in body
    assert b"http" not in body.replace(b"http-equiv", b"")  # nothing fetched from elsewhere (no CDN)
    status, ctype, js = _get(view.url + "app.js")
    assert status == 200 and "javascript" in ctype and b"new WebSocket" in js
    status, _, body = _get(view.url + "api/library")
    library = json.loads(body)["library"]
    assert library["has_poses"] and library["n_clips"] == daemon.service.engine.n_clips
    assert library["version"] == daemon.service.engine.version
    status, _, body = _get(view.url + "api/clip/0")
    clip = json.loads(body)
    assert status == 200 and clip["name"] == library["clips"][0]["name"] and clip["rate_hz"] == 15.0
    assert len(clip["pos"]) == clip["n_poses"] * 45 and clip["n_poses"] >= 15 * 3  # a 4 s clip at 15 Hz
    assert _get(view.url + f"api/clip/{library['n_clips']}")[0] == 404
    assert _get(view.url + "nothing-here")[0] == 404

    stop = threading.Event()
    source = load_sources([demo_library / "walk_0.bvh"], stream="walker")
    replay = threading.Thread(target=lambda: Replayer(daemon.frames, context=daemon.context).run(
        source, loop=True, speed=2.0, stop=stop), daemon=True)
    replay.start()
    ws_url = view.url.replace("http", "ws") + "ws"
    try:
        got = asyncio.run(_collect(ws_url, lambda ms: {"rank", "skeleton", "status"} <= {m["type"] for m in ms}
                                   and any(m["type"] == "link" and m["daemon"] == "up" for m in ms)))
    finally:
        stop.set()
        replay.join(5)
    assert got[0]["type"] == "hello" and got[0]["library"]["has_poses"] is True
    rank = next(m for m in got if m["type"] == "rank")
    assert set(rank) == {"v", "type", "stream", "seq", "t", "latency_ms", "window_s", "results"}
    assert rank["stream"] == "walker" and rank["results"][0]["label"] == "walk"
    skeleton = next(m for m in got if m["type"] == "skeleton")
    assert set(skeleton) >= {"v", "type", "stream", "seq", "t", "pos"}
    pos = np.array(skeleton["pos"])
    assert pos.shape == (15, 3) and np.isfinite(pos).all()
    # Body-size units: the upper arms (shoulder -> elbow) are one unit long on average.
    arms = np.linalg.norm(pos[[9, 12]] - pos[[10, 13]], axis=1)
    assert abs(arms.mean() - 1.0) < 1e-3
    link = next(m for m in got if m["type"] == "link" and m["daemon"] == "up")
    assert link["results"] == daemon.results and link["ping_ok"] is True


def _fat_rank(seq: int) -> Rank:
    entries = tuple(RankEntry(clip=i, name=f"clip_{i:03d}_with_a_long_name", label=f"label_{i}",
                              score=1.0 - i / 40, start_s=0.0, end_s=2.0, clip_duration_s=4.0) for i in range(20))
    return Rank(stream="s", seq=seq, t=seq / 10, latency_ms=0.5, results=entries, window_s=2.5)


def _publish(pub: zmq.Socket, n: int, received: list[int], stop: threading.Event) -> None:
    """Publish n ranks, never more than 100 ahead of what the reading page has received."""
    for seq in range(n):
        while seq - len(received) > 100 and not stop.is_set():
            time.sleep(0.001)
        if stop.is_set():
            return
        pub.send_multipart(wire.encode(_fat_rank(seq)))


def _stalled_client(port: int) -> socket.socket:
    """A page that completes the WebSocket handshake and then never reads (a tiny receive window)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return sock


def test_a_page_that_stops_reading_does_not_hold_back_the_others(view_factory):
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    stalled = publisher = None
    stop = threading.Event()
    try:
        view = view_factory(f"tcp://127.0.0.1:{port}", "tcp://127.0.0.1:1", max_pending=500)
        status = Status(uptime_s=1.0, n_streams=1, frames_in=0, frames_out=0, drops={}, index_version="x",
                        index_path="", n_clips=20)
        deadline = time.monotonic() + TIMEOUT_S
        while view.bridge.counts["in"] == 0:  # publish until the view's SUB is connected
            assert time.monotonic() < deadline, "the view never received the PUB's messages"
            pub.send_multipart(wire.encode(status))
            time.sleep(0.02)
        stalled = _stalled_client(int(view.url.rsplit(":", 1)[1].strip("/")))
        n = 3000

        seqs: list[int] = []

        async def run() -> list[int]:
            nonlocal publisher
            async with websockets.connect(view.url.replace("http", "ws") + "ws", max_size=None) as ws:
                deadline = time.monotonic() + TIMEOUT_S
                while len(view.bridge.clients) < 2:
                    assert time.monotonic() < deadline, "the stalled client never registered"
                    await asyncio.sleep(0.01)
                # Published from another thread, as fast as the reading page takes them (at most
                # 100 in flight, far below max_pending): that page keeps up, the stalled one cannot.
                publisher = threading.Thread(target=_publish, args=(pub, n, seqs, stop), daemon=True)
                publisher.start()
                while len(seqs) < n:
                    m = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))
                    if m["type"] == "rank":
                        seqs.append(m["seq"])
            publisher.join(TIMEOUT_S)
            return seqs

        seqs = asyncio.run(run())
        assert seqs == list(range(n))  # every rank, in order, for the page that reads
        assert view.bridge.counts["overflowed"] == 1  # the stalled page was cut off
    finally:
        stop.set()
        if publisher is not None:
            publisher.join(TIMEOUT_S)
        if stalled is not None:
            stalled.close()
        pub.close(linger=0)
        ctx.term()


def test_without_a_daemon_the_feed_says_why(view_factory):
    view = view_factory("tcp://127.0.0.1:1", "tcp://127.0.0.1:1", stale_status_s=0.5)
    got = asyncio.run(_collect(view.url.replace("http", "ws") + "ws",
                               lambda ms: any(m["type"] == "link" and m["ping_ok"] is False for m in ms)))
    link = [m for m in got if m["type"] == "link"][-1]
    assert link["daemon"] == "down"
    assert "no status message has arrived from tcp://127.0.0.1:1" in link["reason"]
    assert "ping on tcp://127.0.0.1:1 got no answer" in link["reason"]


def test_cli_refuses_a_bad_or_busy_listen_address(capsys):
    from motionwords.daemon.cli import main

    assert main(["view", "--listen", "nowhere"]) == 2  # a usage error
    assert "--listen must be HOST:PORT with a port in 0..65535, got 'nowhere'" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["view", "--listen", f"127.0.0.1:{port}", "--results", "tcp://127.0.0.1:1",
                     "--control", "tcp://127.0.0.1:1"]) == 1  # the job failed, as serve's busy port
    err = capsys.readouterr().err
    assert f"cannot serve the page on 127.0.0.1:{port}" in err and "pick another with --listen" in err
