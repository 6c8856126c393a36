"""``motionwords proxy``: merge the results of several daemons into one endpoint.

An XSUB socket connects to every daemon's results PUB (``--frontend``, repeatable or a comma
list) and an XPUB binds the merged endpoint (``--backend``) that monitors, taggers and apps
subscribe to. The forwarding is pyzmq's own ``zmq.proxy_steerable`` (libzmq's proxy, in C): no
loop of ours touches a message, and subscriptions travel upstream, so each daemon still only
sends the topics somebody asked for. Messages are forwarded unchanged (this module never
decodes them); ``status`` messages of every daemon pass through, interleaved. Stopping:
SIGTERM/SIGINT set an Event, and a ``TERMINATE`` on the proxy's inproc control socket ends it.
Only pyzmq and ``motionwords.protocol``: clients never import the daemon.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import sys
import threading
from collections.abc import Sequence

import zmq

from motionwords.clients import command
from motionwords.clients.signals import stop_on_signals
from motionwords.protocol.endpoints import is_loopback_endpoint
from motionwords.protocol.errors import MotionwordsError, UsageError

__all__ = ["DEFAULT_BACKEND", "Proxy", "split_endpoints", "add_arguments", "run", "main"]

log = logging.getLogger(__name__)

DEFAULT_BACKEND = "tcp://127.0.0.1:5781"
#: Messages the XPUB queues per subscriber before it drops (as the daemon's own results PUB).
BACKEND_SNDHWM = 10_000
_control_ids = itertools.count()


def split_endpoints(values: str | Sequence[str] | None) -> list[str]:
    """Endpoints from repeated flags and/or comma lists, in order, without blanks or repeats.

    >>> split_endpoints(["tcp://a:1,tcp://b:1", "tcp://c:1", "tcp://a:1"])
    ['tcp://a:1', 'tcp://b:1', 'tcp://c:1']
    """
    if values is None:
        return []
    items = [values] if isinstance(values, str) else list(values)
    out: list[str] = []
    for item in items:
        for endpoint in item.split(","):
            endpoint = endpoint.strip()
            if endpoint and endpoint not in out:
                out.append(endpoint)
    return out


class Proxy:
    """XSUB (connected to every daemon) -> XPUB (bound), run by ``zmq.proxy_steerable`` in a thread.

    Parameters
    ----------
    frontends : sequence of str
        The daemons' results endpoints (their PUBs bind; we connect).
    backend : str
        Where the merged feed is bound (``tcp://127.0.0.1:*`` picks a free port; see
        :attr:`backend_endpoint`).
    allow_remote : bool
        Binding off loopback must be asked for (nothing on the feed is authenticated).
    context : zmq.Context, optional

    Attributes
    ----------
    backend_endpoint : str
        The bound address (after :meth:`start`).
    """

    def __init__(self, frontends: Sequence[str], backend: str = DEFAULT_BACKEND, *, allow_remote: bool = False,
                 context: zmq.Context | None = None) -> None:
        self.frontends = split_endpoints(frontends)
        if not self.frontends:
            raise UsageError("no --frontend given (the daemons' results endpoints)")
        if not allow_remote and not is_loopback_endpoint(backend):
            raise UsageError(f"--backend {backend!r} is not loopback; pass --allow-remote to "
                             "serve the merged results to other machines (they are not authenticated)")
        self.backend = backend
        self.backend_endpoint = ""
        self._own_context = context is None
        self._context = context or zmq.Context()
        self._control_endpoint = f"inproc://motionwords-proxy-{id(self)}-{next(_control_ids)}"
        self._thread: threading.Thread | None = None
        self._sockets: list[zmq.Socket] = []
        self.error: BaseException | None = None

    def _socket(self, kind: int) -> zmq.Socket:
        sock = self._context.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        self._sockets.append(sock)
        return sock

    def start(self) -> Proxy:
        """Connect the frontends, bind the backend and start forwarding (returns at once)."""
        xsub, xpub = self._socket(zmq.XSUB), self._socket(zmq.XPUB)
        control = self._socket(zmq.PAIR)
        xpub.setsockopt(zmq.SNDHWM, BACKEND_SNDHWM)
        try:
            for endpoint in self.frontends:
                xsub.connect(endpoint)
            xpub.bind(self.backend)
        except zmq.ZMQError as exc:
            self.close()
            raise MotionwordsError(f"cannot set up the proxy {self.frontends} -> {self.backend}: {exc}") from exc
        self.backend_endpoint = xpub.getsockopt_string(zmq.LAST_ENDPOINT)
        control.bind(self._control_endpoint)

        def run() -> None:
            try:
                zmq.proxy_steerable(xsub, xpub, None, control)
            except zmq.ZMQError as exc:  # the context terminated under it: a stop, not a failure
                if exc.errno != zmq.ETERM:
                    self.error = exc
                    log.error("proxy stopped: %s", exc)

        self._thread = threading.Thread(target=run, name="motionwords-proxy", daemon=True)
        self._thread.start()
        log.info("proxy: %s -> %s", ", ".join(self.frontends), self.backend_endpoint)
        return self

    def is_alive(self) -> bool:
        """Whether the proxy thread is forwarding."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the proxy (TERMINATE on its control socket), then close every socket."""
        if self._thread is not None and self._thread.is_alive():
            ctl = self._context.socket(zmq.PAIR)
            ctl.setsockopt(zmq.LINGER, 0)
            try:
                ctl.connect(self._control_endpoint)
                ctl.send(b"TERMINATE")
                self._thread.join(timeout_s)
            finally:
                ctl.close(linger=0)
        self.close()

    def close(self) -> None:
        for sock in self._sockets:
            sock.close(linger=0)
        self._sockets.clear()
        if self._own_context:
            self._context.term()
            self._own_context = False

    def __enter__(self) -> Proxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``motionwords proxy`` flags."""
    parser.add_argument("--frontend", type=command.zmq_endpoints, action="append", required=True, metavar="ENDPOINT",
                        help="a daemon's results endpoint, e.g. tcp://10.0.0.5:5771 (repeatable, or a comma list)")
    parser.add_argument("--backend", type=command.zmq_endpoints, default=DEFAULT_BACKEND, metavar="ENDPOINT",
                        help=f"where subscribers connect for the merged results (default {DEFAULT_BACKEND})")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a --backend that is not loopback (the feed is not authenticated)")


def main(argv: list[str] | None = None) -> int:
    """``motionwords proxy`` on its own; exit 0 (clean stop), 1 (the proxy failed) or 2 (usage)."""
    return command.run_main("motionwords proxy", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Forward until SIGTERM/SIGINT; 0 on a clean stop, 1 if the proxy failed."""
    stop = threading.Event()
    with stop_on_signals(stop):
        proxy = Proxy(args.frontend, args.backend, allow_remote=args.allow_remote).start()
        print(f"motionwords proxy: {', '.join(proxy.frontends)} -> {proxy.backend_endpoint}", file=sys.stderr)
        try:
            while not stop.wait(0.5) and proxy.is_alive():
                pass
        finally:
            proxy.stop()
    if proxy.error is not None:
        raise MotionwordsError(str(proxy.error))
    return 0
