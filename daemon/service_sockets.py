"""The daemon's sockets: every ZeroMQ and UDP socket, options set before bind, closed at once.

:class:`ServiceSockets` binds the frames SUB, the results PUB and the control ROUTER (CURVE
servers when ``security.curve``), the OSC and VMC UDP inputs when enabled, and the OSC output
socket, and records the bound addresses in ``endpoints``. A socket that cannot be bound raises
:class:`BindError` naming its config key. The poll loop that reads them is the service's.
"""

from __future__ import annotations

import logging
import socket
import sys
from collections import Counter
from typing import Any

import zmq

from motionwords.daemon import security
from motionwords.daemon.config import Config, is_loopback_endpoint
from motionwords.protocol import wire
from motionwords.protocol.endpoints import parse_host_port
from motionwords.protocol.errors import MotionwordsError

__all__ = ["ServiceSockets", "BindError", "FRAMES_RCVHWM"]

log = logging.getLogger("motionwords.daemon")

#: Frames queued in libzmq before it drops (about 10 s of 16 streams at 120 Hz).
FRAMES_RCVHWM = 20_000


class BindError(MotionwordsError):
    """A socket the daemon cannot bind (port in use, bad address): names the config key."""

    def __init__(self, key: str, endpoint: str, cause: Exception) -> None:
        self.key, self.endpoint = key, endpoint
        super().__init__(f"cannot bind {key} = {endpoint!r}: {cause}")


class ServiceSockets:
    """Every socket of one daemon.

    Parameters
    ----------
    config : Config
    context : zmq.Context
    drops : Counter
        The service's drop counters (CURVE refusals are counted there).
    vmc : bool
        Whether to bind the VMC input (``vmc.enabled``).
    """

    def __init__(self, config: Config, context: zmq.Context, drops: Counter[str], vmc: bool) -> None:
        self.config = config
        self.context = context
        self._drops = drops
        self._vmc = vmc
        self.frames: zmq.Socket | None = None
        self.results: zmq.Socket | None = None
        self.control: zmq.Socket | None = None
        self.osc_in: socket.socket | None = None
        self.vmc_in: socket.socket | None = None
        self.osc_out: socket.socket | None = None
        self.osc_destinations: list[tuple[str, int]] = []
        self.curve: security.CurveServer | None = None
        self.endpoints: dict[str, str] = {}
        #: Receive buffer bytes the kernel granted each UDP input (osc, vmc), once bound.
        self.receive_buffer_bytes: dict[str, int] = {}
        self._sockets: list[zmq.Socket] = []
        self._udp_sockets: list[socket.socket] = []

    def bind(self) -> None:
        """Bind every socket the configuration asks for (BindError names the key that failed)."""
        cfg = self.config
        security.warn_exposure(cfg)
        if cfg.security.curve:  # before any socket: each is made a CURVE server before it binds
            self.curve = security.CurveServer(self.context, cfg.security, self._drops)
        for key, endpoint in cfg.listen_endpoints():
            if (key == "vmc.listen" and not self._vmc) or (key == "osc.listen" and not cfg.osc.enabled):
                continue
            if not is_loopback_endpoint(endpoint):
                log.warning("%s binds %s: reachable from other machines (service.allow_remote)", key, endpoint)
        # Options go before bind(): libzmq copies them into the listener when it binds, so
        # one set afterwards (MAXMSGSIZE once was) never reaches the connections it accepts.
        # MAXMSGSIZE is a hard cap far above the limit: libzmq drops the *connection* of a
        # peer that exceeds it (losing its good frames too) before a byte reaches Python, so
        # messages merely over the limit are let through and refused, counted, by the decoder.
        cap = 16 * cfg.limits.max_message_bytes
        # Room for bursts (a capture network hiccup, many streams at once) before libzmq drops.
        self.frames = self._socket(zmq.SUB, cfg.zmq.frames, "frames", "zmq.frames",
                                   ((zmq.RCVHWM, FRAMES_RCVHWM), (zmq.MAXMSGSIZE, cap),
                                    # streams.prefixes: this daemon's share of the streams,
                                    # filtered by ZeroMQ (other frames are never decoded here).
                                    *((zmq.SUBSCRIBE, wire.FRAME_TOPIC_PREFIX + p.encode("utf-8"))
                                      for p in cfg.streams.prefixes or [""])))
        self.results = self._socket(zmq.PUB, cfg.zmq.results, "results", "zmq.results")
        self.control = self._socket(zmq.ROUTER, cfg.zmq.control, "control", "zmq.control",
                                    ((zmq.MAXMSGSIZE, cap),))
        if cfg.osc.enabled:
            self.osc_in = self._udp("osc.listen", cfg.osc.listen, "osc")
        if self._vmc:
            self.vmc_in = self._udp("vmc.listen", cfg.vmc.listen, "vmc")
        self.osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.osc_destinations = [parse_host_port(d) for d in cfg.osc.destinations]

    def _udp(self, key: str, endpoint: str, name: str) -> socket.socket:
        """A non-blocking UDP input bound to ``endpoint`` (BindError names ``key``), its receive buffer logged.

        Linux grants twice what is asked (its own bookkeeping: a 1 kB datagram takes about
        2.3 kB of the buffer), capped at twice ``net.core.rmem_max``, which on a stock machine
        (212,992) is far below ``osc.receive_buffer_bytes``. Datagrams beyond the buffer are
        lost, uncounted, whenever the loop falls behind, so the grant is logged once, as a
        warning when the cap cut it.
        """
        host, port = parse_host_port(endpoint)
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        self._udp_sockets.append(sock)  # closed by close() even if bind fails
        asked = self.config.osc.receive_buffer_bytes
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, asked)
        granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.receive_buffer_bytes[name] = granted
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise BindError(key, endpoint, exc) from exc
        sock.setblocking(False)
        self.endpoints[name] = "{}:{}".format(*sock.getsockname()[:2])
        if granted < (2 * asked if sys.platform.startswith("linux") else asked):
            log.warning("%s %s: the kernel granted a receive buffer of %d bytes for the %d asked "
                        "(osc.receive_buffer_bytes); net.core.rmem_max caps it", key, self.endpoints[name],
                        granted, asked)
        else:
            log.info("%s %s: receive buffer %d bytes (asked %d)", key, self.endpoints[name], granted, asked)
        return sock

    def _socket(self, kind: int, endpoint: str, name: str, key: str,
                options: tuple[tuple[int, Any], ...] = ()) -> zmq.Socket:
        """A socket with every option set, then bound (BindError names ``key``)."""
        sock = self.context.socket(kind)
        self._sockets.append(sock)  # closed by close() even if bind fails (else term() waits)
        sock.setsockopt(zmq.LINGER, 0)
        if kind == zmq.PUB:  # a subscriber that stops reading costs at most this many messages
            sock.setsockopt(zmq.SNDHWM, self.config.service.results_sndhwm)
        for option, value in options:
            sock.setsockopt(option, value)
        if self.curve is not None:
            self.curve.apply(sock)
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:
            raise BindError(key, endpoint, exc) from exc
        self.endpoints[name] = sock.getsockopt_string(zmq.LAST_ENDPOINT)
        return sock

    def close(self) -> None:
        """Close every socket (linger 0), bound or not; the context stays (its owner terminates it)."""
        for sock in self._sockets:
            sock.close(linger=0)
        self._sockets.clear()
        for s in (*self._udp_sockets, self.osc_out):
            if s is not None:
                s.close()
        self._udp_sockets.clear()
        self.osc_in = self.osc_out = self.vmc_in = None
        if self.curve is not None:  # its ZAP socket lives in the context: stop it before term()
            self.curve.stop()
            self.curve = None
