"""``motionwords view``: the stage view, a browser page of every performer beside the clips it matches.

A client of the daemon like ``monitor``: one process subscribes to the results PUB (``rank/``,
``event/``, ``status``, ``skeleton/``), pings the control channel, and serves one page over
HTTP plus a WebSocket feed of JSON (``SPEC.md`` section 13) on one port (``--listen``,
127.0.0.1:8765 by default). The fan-out itself, with its per-client outboxes and stale-pose
dropping, is :mod:`motionwords.clients.view_bridge`, the index's clips and poses
:mod:`motionwords.clients.view_library`; the page (``web/index.html``, ``app.js``,
``style.css``) ships inside the package, with no CDN. Library clips are drawn from the poses
stored in the index (``daemon/engine/poses.py``): ``--index INDEX``, or else the index the
daemon reports in its status, when that path is readable here. Routes: ``/`` (the page),
``/app.js``, ``/style.css``, ``/api/library`` (clips and whether poses exist), ``/api/clip/<n>``
(one clip's poses), ``/ws`` (the feed). The daemon never serves HTTP; this module never
imports the daemon's service.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import importlib.resources
import logging
import sys
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import zmq
import zmq.asyncio

from motionwords.clients import command
from motionwords.clients.control import DEFAULT_CONTROL_ENDPOINT
from motionwords.clients.curve import CurveClient
from motionwords.clients.curve import add_arguments as add_curve_arguments
from motionwords.clients.curve import from_args as curve_from_args
from motionwords.clients.monitor import DEFAULT_RESULTS_ENDPOINT
from motionwords.clients.view_bridge import FEED_VERSION, STALE_STATUS_S, ViewBridge, dumps
from motionwords.clients.view_library import Library, load_library
from motionwords.protocol import wire
from motionwords.protocol.endpoints import is_loopback_endpoint, parse_host_port
from motionwords.protocol.errors import MotionwordsError, ProtocolError, UsageError
from motionwords.protocol.limits import DEFAULT_LIMITS
from motionwords.protocol.messages import ControlReply, ControlRequest, Status

__all__ = ["DEFAULT_LISTEN", "ViewServer", "add_arguments", "run", "main", "require_websockets"]

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "127.0.0.1:8765"
WEB_FILES = {"index.html": "text/html; charset=utf-8", "app.js": "text/javascript; charset=utf-8",
             "style.css": "text/css; charset=utf-8"}
#: Link state sent to the pages this often (s); the control ping runs every PING_EVERY ticks.
TICK_S = 0.5
PING_EVERY = 2
PING_TIMEOUT_MS = 1000
#: Messages taken off the SUB socket per loop turn before the loop yields to the senders.
MAX_DRAIN = 2000
SKELETON_TOPIC = b"skeleton/"


class ViewServer:
    """The view's one asyncio loop: SUB socket, control ping, HTTP and WebSocket server.

    Parameters
    ----------
    results, control : str
        The daemon's results and control endpoints.
    listen : str
        ``HOST:PORT`` to serve the page on (port 0 picks a free one; see :attr:`url`).
    index : path, optional
        Index whose poses the page draws; by default the one the daemon's status names.
    max_pending : int
        Reliable messages queued per page before it is cut off (it then reconnects).
    stale_status_s : float
        Seconds without a status message after which the page shows the daemon unreachable.
    curve : CurveClient, optional
        Keys for a daemon with CURVE on (``security.curve``), set on the SUB and ping sockets.
    """

    def __init__(self, results: str = DEFAULT_RESULTS_ENDPOINT, control: str = DEFAULT_CONTROL_ENDPOINT,
                 listen: str = DEFAULT_LISTEN, index: str | Path | None = None, *, max_pending: int = 5000,
                 stale_status_s: float = STALE_STATUS_S, curve: CurveClient | None = None) -> None:
        self.host, self.port = parse_host_port(listen, key="--listen", error=UsageError)
        self.results = results
        self.control = control
        self.index = str(index) if index else None
        self.curve = curve
        self.bridge = ViewBridge(results, control, max_pending=max_pending, stale_status_s=stale_status_s)
        self.library: Library | None = None
        self.url = ""
        self.n_refused = 0
        self._library_tried: str | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        # websockets logs every HTTP request at INFO: only its warnings are worth a line here.
        self._ws_logger = logging.getLogger(f"{__name__}.ws")
        self._ws_logger.setLevel(logging.WARNING)

    # -- lifecycle ----------------------------------------------------------------
    async def serve(self, stop: asyncio.Event, ready: Callable[[str], None] | None = None) -> None:
        """Serve until ``stop`` is set; ``ready(url)`` is called once the port is bound."""
        require_websockets()
        from websockets.asyncio.server import serve

        if self.index:
            self._set_library(load_library(self.index))
        ctx = zmq.asyncio.Context()
        try:
            try:
                server = await serve(self._ws, self.host, self.port, process_request=self._http, compression=None,
                                     max_size=65_536, close_timeout=2, logger=self._ws_logger)
            except OSError as exc:
                raise MotionwordsError(f"cannot serve the page on {self.host}:{self.port}: {exc.strerror or exc} "
                                       "(pick another with --listen HOST:PORT)") from exc
            async with server:
                port = server.sockets[0].getsockname()[1]
                host = f"[{self.host}]" if ":" in self.host else self.host
                self.url = f"http://{host}:{port}/"
                tasks = [asyncio.create_task(self._subscribe(ctx), name="subscriber"),
                         asyncio.create_task(self._watch(ctx), name="watcher")]
                if ready is not None:
                    ready(self.url)
                waiter: asyncio.Task[Any] = asyncio.create_task(stop.wait())
                try:
                    # A view whose subscriber or watcher died would show a stale page: it stops,
                    # with the error, instead.
                    await asyncio.wait([waiter, *tasks], return_when=asyncio.FIRST_COMPLETED)
                    for task in tasks:
                        if task.done() and task.exception() is not None:
                            log.error("the view's %s failed", task.get_name(), exc_info=task.exception())
                            raise MotionwordsError(f"the view stopped: {task.exception()!r}")
                finally:
                    for task in (waiter, *tasks):
                        task.cancel()
                    await asyncio.gather(waiter, *tasks, return_exceptions=True)
        finally:
            ctx.destroy(linger=0)

    def start(self, timeout_s: float = 10.0) -> str:
        """Serve in a background thread (tests, ``demo --view``); returns the page's URL."""
        started = threading.Event()
        errors: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            self._stop = asyncio.Event()
            try:
                loop.run_until_complete(self.serve(self._stop, lambda _url: started.set()))
            except BaseException as exc:  # surfaced by start()
                errors.append(exc)
                started.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="motionwords-view", daemon=True)
        self._thread.start()
        if not started.wait(timeout_s):
            raise MotionwordsError(f"the view did not start within {timeout_s:.0f} s")
        if errors:
            raise errors[0]
        return self.url

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop a server started with :meth:`start`."""
        if self._loop is not None and self._stop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout_s)

    # -- daemon side --------------------------------------------------------------------
    async def _subscribe(self, ctx: zmq.asyncio.Context) -> None:
        sock = ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVHWM, 100_000)
        for topic in (wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX, wire.STATUS_TOPIC, SKELETON_TOPIC):
            sock.setsockopt(zmq.SUBSCRIBE, topic)
        if self.curve is not None:
            self.curve.apply(sock)
        sock.connect(self.results)
        # The asyncio socket's recv returns futures even with NOBLOCK: drain through a
        # plain shadow of the same socket once poll says something is there.
        plain: zmq.Socket = zmq.Socket.shadow(sock.underlying)
        try:
            while True:
                if not await sock.poll(200, zmq.POLLIN):  # type: ignore[call-arg]  # pyzmq's stub lacks flags
                    continue
                for _ in range(MAX_DRAIN):
                    try:
                        parts = plain.recv_multipart(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self._handle(parts)
                await asyncio.sleep(0)  # let the senders run between two drains
        finally:
            sock.close(linger=0)

    def _handle(self, parts: list[bytes]) -> None:
        try:
            msg = wire.decode(parts, DEFAULT_LIMITS)
        except ProtocolError as exc:
            self.n_refused += 1
            if self.n_refused == 1 or self.n_refused % 1000 == 0:
                log.warning("refused a results message (%d so far): %s", self.n_refused, exc)
            return
        self.bridge.publish(msg)
        if isinstance(msg, Status):
            self._follow_index(msg)

    def _follow_index(self, status: Status) -> None:
        """Without ``--index``, draw the daemon's own index when its path is readable here."""
        if self.index or not status.index_path:
            return
        if self.library is not None and self.library.version == status.index_version:
            return
        key = f"{status.index_path}@{status.index_version}"
        if key == self._library_tried:
            return
        self._library_tried = key
        if not (Path(status.index_path) / "manifest.json").is_file():
            log.info("the daemon's index %s is not readable here: the page shows names and scores only",
                     status.index_path)
            return
        asyncio.get_running_loop().create_task(self._load_library(status.index_path))

    async def _load_library(self, path: str) -> None:
        try:
            library = await asyncio.get_running_loop().run_in_executor(None, load_library, path)
        except MotionwordsError as exc:
            log.warning("cannot draw the daemon's index %s: %s", path, exc)
            return
        self._set_library(library)

    def _set_library(self, library: Library) -> None:
        self.library = library
        self.bridge.set_library(library.summary())
        log.info("library %s: %d clips, %s", library.path, len(library.clips),
                 "poses drawn" if library.poses is not None else "no poses (names and scores only)")

    async def _watch(self, ctx: zmq.asyncio.Context) -> None:
        n = 0
        while True:
            if n % PING_EVERY == 0:
                self.bridge.ping_result(await self._ping(ctx, n))
            self.bridge.tick()
            n += 1
            await asyncio.sleep(TICK_S)

    async def _ping(self, ctx: zmq.asyncio.Context, n: int) -> bool:
        sock = ctx.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        try:
            if self.curve is not None:
                self.curve.apply(sock)
            sock.connect(self.control)
            zmq.Socket.shadow(sock.underlying).send_multipart(wire.encode(ControlRequest(cmd="ping", id=n)),
                                                              zmq.NOBLOCK)
            if not await sock.poll(PING_TIMEOUT_MS, zmq.POLLIN):  # type: ignore[call-arg]
                return False
            reply = wire.decode(zmq.Socket.shadow(sock.underlying).recv_multipart(zmq.NOBLOCK))
            return isinstance(reply, ControlReply) and reply.ok
        except (zmq.ZMQError, ProtocolError):
            return False
        finally:
            sock.close(linger=0)

    # -- page side ------------------------------------------------------------------------
    def _http(self, connection: Any, request: Any) -> Any:
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = urlsplit(request.path).path
        if path == "/ws":
            return None  # the WebSocket handshake goes on
        status, ctype, body = HTTPStatus.OK, "application/json", b""
        if path in ("/", "/index.html"):
            ctype, body = WEB_FILES["index.html"], _web_file("index.html")
        elif path.lstrip("/") in WEB_FILES:
            ctype, body = WEB_FILES[path.lstrip("/")], _web_file(path.lstrip("/"))
        elif path == "/favicon.ico":
            status, body = HTTPStatus.NO_CONTENT, b""
        elif path == "/api/library":
            body = dumps({"v": FEED_VERSION, "library": None if self.library is None
                          else self.library.clips_json()}).encode("utf-8")
        elif path.startswith("/api/clip/") and path[len("/api/clip/"):].isdigit():
            try:
                if self.library is None:
                    raise KeyError(path)
                body = self.library.clip_json(int(path[len("/api/clip/"):]))
            except KeyError:
                status, body = HTTPStatus.NOT_FOUND, b'{"error":"no such clip"}'
        else:
            status, ctype, body = HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", b"not found\n"
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                           ("Cache-Control", "no-cache"), ("Connection", "close")])
        return Response(status.value, status.phrase, headers, body)

    async def _ws(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        wake = asyncio.Event()
        loop = asyncio.get_running_loop()
        cut: list[asyncio.Task] = []
        boxes: list[Any] = []

        def notify() -> None:
            wake.set()
            if boxes and boxes[0].overflowed and not cut:
                # A page that stopped reading: cut it off from outside its (blocked) sender.
                cut.append(loop.create_task(ws.close(1013, "too far behind; reconnect")))

        box = self.bridge.add_client(notify)
        boxes.append(box)
        sender = asyncio.create_task(self._send_loop(ws, box, wake))
        try:
            async for _ in ws:  # the page sends nothing the view needs; this ends when it closes
                pass
        except ConnectionClosed:
            pass
        finally:
            self.bridge.remove_client(box)
            sender.cancel()
            await asyncio.gather(sender, *cut, return_exceptions=True)

    @staticmethod
    async def _send_loop(ws: Any, box: Any, wake: asyncio.Event) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            while not box.overflowed:
                await wake.wait()
                wake.clear()
                while not box.overflowed:
                    texts = box.take()
                    if not texts:
                        break
                    for text in texts:
                        await ws.send(text)
        except ConnectionClosed:
            pass


def require_websockets() -> None:
    """Raise a one-line MotionwordsError when the optional ``websockets`` package is missing."""
    try:
        import websockets  # noqa: F401
    except ImportError as exc:
        raise MotionwordsError("the stage view needs the 'websockets' package: "
                               "pip install 'motionwords[view]'") from exc


@functools.cache
def _web_file(name: str) -> bytes:
    return (importlib.resources.files("motionwords.clients") / "web" / name).read_bytes()


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``motionwords view`` flags."""
    parser.add_argument("--index", metavar="INDEX",
                        help="index whose clip poses the page draws (default: the daemon's, when readable here)")
    parser.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                        help=f"where the page is served (default {DEFAULT_LISTEN})")
    parser.add_argument("--results", type=command.zmq_endpoints, default=DEFAULT_RESULTS_ENDPOINT, metavar="ENDPOINT",
                        help=f"daemon results endpoint (default {DEFAULT_RESULTS_ENDPOINT})")
    parser.add_argument("--control", type=command.zmq_endpoints, default=DEFAULT_CONTROL_ENDPOINT, metavar="ENDPOINT",
                        help=f"daemon control endpoint, pinged (default {DEFAULT_CONTROL_ENDPOINT})")
    parser.add_argument("--open", action="store_true", help="open the page in the default browser")
    add_curve_arguments(parser)


def main(argv: list[str] | None = None) -> int:
    """``motionwords view`` on its own; exit 0 (stopped), 1 (the page cannot be served) or 2 (usage)."""
    return command.run_main("motionwords view", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Serve the page until SIGINT/SIGTERM (0); raise when it cannot be served."""
    require_websockets()
    server = ViewServer(args.results, args.control, args.listen, args.index, curve=curve_from_args(args))
    if not is_loopback_endpoint(server.host):
        log.warning("the view listens on %s: anyone who reaches it can watch the results (read-only)",
                    server.host)
    return asyncio.run(_run(server, args.open))


async def _run(server: ViewServer, open_browser: bool) -> int:
    import signal

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def ready(url: str) -> None:
        print(f"motionwords view: {url}  (results {server.results}, control {server.control}; Ctrl-C stops)",
              file=sys.stderr, flush=True)
        if open_browser:
            import webbrowser

            webbrowser.open(url)
        loop.create_task(_first_look(server))

    await server.serve(stop, ready)
    return 0


async def _first_look(server: ViewServer) -> None:
    """Say on the terminal what the page says when no daemon answers at first."""
    deadline = time.monotonic() + 3.5
    while time.monotonic() < deadline:
        await asyncio.sleep(0.5)
        if server.bridge.link().up:
            return
    print(f"motionwords view: no daemon answers yet ({server.bridge.link().reason}); the page shows a "
          "banner until one does: start one with `motionwords serve --index INDEX`", file=sys.stderr, flush=True)
