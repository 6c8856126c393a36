"""The daemon's service loop: sockets, one poller, per-message error handling, counters, shutdown.

One thread does everything: a ``zmq.Poller`` watches the frames SUB socket, the control ROUTER
and the OSC UDP socket (a plain datagram socket, read here and parsed by
``motionwords.protocol.osc``, so python-osc's sleeping dispatcher and 8 KiB buffer are never
involved). Each turn drains up to ``service.max_batch`` messages per socket, hands the decoded
frames to :class:`StreamTable` in small groups (one feature batch each), and publishes rankings
and events on the results PUB and to the OSC destinations. Every message gets its own ``try``
(a frame's is in ``StreamTable.handle_many``, which hands its error back): a ``ProtocolError``
is counted by reason (rate-limited warning) and dropped; anything else is logged with its
traceback, counted as ``internal`` and dropped. One stream's garbage never stops the others.
Anything raised outside that per-message handling (a bind, the status encode) ends the loop,
and :func:`run_forever` exits 1 with the error logged. The one other thread loads and checks
an index for a reload (``SIGHUP``, control ``reload``); the loop swaps it in between two
messages.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import msgpack
import zmq

from motionwords.daemon import security
from motionwords.daemon.config import Config, is_loopback_endpoint
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import Engine, LiveParams, Outputs
from motionwords.protocol import osc, vmc, wire
from motionwords.protocol.errors import DROP_REASONS, ConfigError, ControlError, MotionwordsError, ProtocolError
from motionwords.protocol.fields import validate_skeleton
from motionwords.protocol.messages import ControlReply, Frame, Status

__all__ = ["Service", "BindError", "run_forever"]

log = logging.getLogger("motionwords.daemon")

#: Seconds between two warnings of the same drop reason (the counter keeps every one).
WARN_INTERVAL_S = 5.0
POLL_TIMEOUT_MS = 50
#: Frames queued in libzmq before it drops (about 10 s of 16 streams at 120 Hz).
FRAMES_RCVHWM = 20_000
#: Most frames handed to the stream table at once (StreamTable.handle_many). A group shares
#: the fixed cost of one feature batch; 16 (one frame of each of 16 streams) already takes
#: most of the saving, and bounds what a ranking frame waits for when frames queue up.
FRAMES_PER_GROUP = 16
#: Frames taken in one turn past which the loop counts as behind its senders (16 frames of
#: each of 16 streams, ~0.13 s of them at 120 Hz): ranking frames then stop closing their
#: group early. Far above a normal turn, so that a short stall of the machine does not
#: lengthen the latency of the rankings that follow it.
BEHIND_FRAMES = 256
#: Largest value a counter reports (msgpack's uint64): counters saturate, never overflow.
MAX_COUNT = 2**64 - 1
#: Reloads waiting behind the one in progress; more are refused (reason reload_failed).
MAX_QUEUED_RELOADS = 4


class BindError(MotionwordsError):
    """A socket the daemon cannot bind (port in use, bad address): names the config key."""

    def __init__(self, key: str, endpoint: str, cause: Exception) -> None:
        self.key, self.endpoint = key, endpoint
        super().__init__(f"cannot bind {key} = {endpoint!r}: {cause}")


@dataclass(slots=True)
class _ReloadJob:
    """One reload: loaded off the loop (a thread that only reads and validates files),
    swapped in on the loop thread between two messages."""

    path: str
    envelope: list[bytes] | None  # the control request to answer, None for SIGHUP
    request_id: int | None
    done: threading.Event = field(default_factory=threading.Event)
    engine: Engine | None = None
    error: BaseException | None = None

    def run(self) -> None:
        try:
            self.engine = Engine.load(self.path)
        except BaseException as exc:  # noqa: BLE001 - handed to the loop, which reports it
            self.error = exc
        finally:
            self.done.set()


class Service:
    """The live recognition daemon.

    Parameters
    ----------
    config : Config
    index_path : path
        Index directory to serve (reloadable).
    context : zmq.Context or None
        Shared context (tests); the service creates and terminates its own otherwise.
    """

    def __init__(self, config: Config, index_path: str | Path, context: zmq.Context | None = None) -> None:
        self.config = config
        self.index_path = str(index_path)
        self.engine = Engine.load(self.index_path)
        self.table = StreamTable(self.engine, config)
        self.limits = config.limits
        self._own_context = context is None
        self.context = context or zmq.Context()
        # Every reason (decoders, the daemon, what is lost on the way) starts at 0, so
        # `status` always lists them all.
        self.drops: Counter[str] = Counter(dict.fromkeys((*DROP_REASONS, *wire.REASONS, *osc.REASONS), 0))
        self.drops.update(dict.fromkeys(security.REASONS, 0))  # H8: security refusals, listed from 0
        self._osc_senders = security.SenderAllowList(config.osc.allow_senders)
        self._curve: security.CurveServer | None = None
        self.frames_in = 0
        self.ranks_out = 0
        self.events_out = 0
        self.started_s = time.monotonic()
        self._stop = threading.Event()
        self._reload_requested = False
        self._reload_job: _ReloadJob | None = None
        self._reload_queue: list[_ReloadJob] = []
        #: The last reload's outcome for the control `status` ({ok, error, path}), None before any.
        self._last_reload: dict[str, Any] | None = None
        self._commands: dict[str, Callable[[dict[str, Any]], Any]] = {
            "ping": self._cmd_ping, "status": self._cmd_status, "list_streams": self._cmd_list_streams,
            "list_clips": self._cmd_list_clips, "get_params": self._cmd_get_params,
            "set_params": self._cmd_set_params, "reset_stream": self._cmd_reset_stream,
            "reload": self._cmd_reload, "declare_skeleton": self._cmd_declare_skeleton,
            "forget_skeleton": self._cmd_forget_skeleton,
        }
        self._last_warn: dict[str, float] = {}
        self._last_drops: dict[str, str] = {}
        self._osc_in: socket.socket | None = None
        self._osc_out: socket.socket | None = None
        self._osc_destinations: list[tuple[str, int]] = []
        self._assembler = osc.OscFrameAssembler(self.limits) if config.osc.enabled else None
        # VMC input (protocol/vmc.py): a second UDP socket when vmc.enabled; its frames take the OSC path.
        self._vmc = (vmc.VmcReceiver(self.limits, config.vmc.stream_id, config.vmc.max_senders)
                     if config.vmc.enabled else None)
        self._vmc_in: socket.socket | None = None
        self.drops.update(dict.fromkeys(vmc.REASONS, 0))
        self._sockets: list[zmq.Socket] = []
        self.endpoints: dict[str, str] = {}

    # -- lifecycle ---------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the loop to stop (thread- and signal-safe)."""
        self._stop.set()

    def request_reload(self) -> None:
        """Ask the loop to reload the index at its next turn (SIGHUP)."""
        self._reload_requested = True

    def _bind(self) -> None:
        cfg = self.config
        security.warn_exposure(cfg)
        if cfg.security.curve:  # before any socket: each is made a CURVE server before it binds
            self._curve = security.CurveServer(self.context, cfg.security, self.drops)
        for key, endpoint in (("zmq.frames", cfg.zmq.frames), ("zmq.results", cfg.zmq.results),
                              ("zmq.control", cfg.zmq.control), ("osc.listen", cfg.osc.listen)):
            if not is_loopback_endpoint(endpoint):
                log.warning("%s binds %s: reachable from other machines (service.allow_remote)", key, endpoint)
        # Options go before bind(): libzmq copies them into the listener when it binds, so
        # one set afterwards (MAXMSGSIZE once was) never reaches the connections it accepts.
        # MAXMSGSIZE is a hard cap far above the limit: libzmq drops the *connection* of a
        # peer that exceeds it (losing its good frames too) before a byte reaches Python, so
        # messages merely over the limit are let through and refused, counted, by the decoder.
        cap = 16 * self.limits.max_message_bytes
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
            host, port = _host_port(cfg.osc.listen)
            sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
            self._osc_in = sock  # closed by close() even if bind fails
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.osc.receive_buffer_bytes)
            try:
                sock.bind((host, port))
            except OSError as exc:
                raise BindError("osc.listen", cfg.osc.listen, exc) from exc
            sock.setblocking(False)
            self.endpoints["osc"] = "{}:{}".format(*sock.getsockname()[:2])
        if self._vmc is not None:
            host, port = _host_port(cfg.vmc.listen)
            vmc_sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
            vmc_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.osc.receive_buffer_bytes)
            self._vmc_in = vmc_sock  # closed by close() even if bind fails
            try:
                vmc_sock.bind((host, port))
            except OSError as exc:
                raise BindError("vmc.listen", cfg.vmc.listen, exc) from exc
            vmc_sock.setblocking(False)
            self.endpoints["vmc"] = "{}:{}".format(*vmc_sock.getsockname()[:2])
        self._osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._osc_destinations = [_host_port(d) for d in cfg.osc.destinations]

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
        if self._curve is not None:
            self._curve.apply(sock)
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:
            raise BindError(key, endpoint, exc) from exc
        self.endpoints[name] = sock.getsockopt_string(zmq.LAST_ENDPOINT)
        return sock

    def close(self) -> None:
        for sock in self._sockets:
            sock.close(linger=0)
        self._sockets.clear()
        for s in (self._osc_in, self._osc_out, self._vmc_in):
            if s is not None:
                s.close()
        self._osc_in = self._osc_out = self._vmc_in = None
        if self._curve is not None:  # its ZAP socket lives in the context: stop it before term()
            self._curve.stop()
            self._curve = None
        if self._own_context:
            self.context.term()

    def run(self, ready: threading.Event | None = None) -> None:
        """Bind, then serve until :meth:`request_stop`; always closes its sockets."""
        try:
            self._bind()
            log.info("serving %s (%d clips, index %s): frames %s, results %s, control %s, osc %s",
                     self.index_path, self.engine.n_clips, self.engine.version, self.endpoints.get("frames"),
                     self.endpoints.get("results"), self.endpoints.get("control"), self.endpoints.get("osc", "off"))
            if ready is not None:
                ready.set()
            self._loop()
            self._publish(Outputs(events=self.table.close_all()))
        finally:
            self.close()

    def _loop(self) -> None:
        poller = zmq.Poller()
        poller.register(self.frames, zmq.POLLIN)
        poller.register(self.control, zmq.POLLIN)
        if self._osc_in is not None:
            poller.register(self._osc_in, zmq.POLLIN)
        if self._vmc_in is not None:
            poller.register(self._vmc_in, zmq.POLLIN)
        next_status = time.monotonic()
        next_evict = time.monotonic() + 1.0
        while not self._stop.is_set():
            ready = dict(poller.poll(POLL_TIMEOUT_MS))
            if self.frames in ready:
                self._drain_frames()
            if self._osc_in is not None and self._osc_in.fileno() in ready:
                self._drain_osc()
            if self._vmc_in is not None and self._vmc_in.fileno() in ready:
                self._drain_vmc()
            if self.control in ready:
                self._drain_control()
            self._service_reloads()
            now = time.monotonic()
            if now >= next_status:
                next_status = now + self.config.service.status_interval_s
                self._send(wire.encode(self.status()))
            if now >= next_evict:
                next_evict = now + 1.0
                self._publish(Outputs(events=self.table.evict_idle(now)))

    # -- frames -------------------------------------------------------------------
    def _drain_frames(self) -> None:
        # Decoded frames go to the table in groups, whose feature rows are computed as one
        # batch (StreamTable.handle_many). A group goes as soon as the socket is empty, it
        # is full, or its last frame will rank: latency_ms counts from a frame's receipt,
        # so a ranking frame waits for no later frame (the frames between two hops rank
        # nothing, and they are what gets batched). Once a turn has taken more than
        # BEHIND_FRAMES the loop is behind, frames wait in the socket anyway, and full
        # groups are what catches up.
        group: list[tuple[Frame, float]] = []
        for n_taken in range(self.config.service.max_batch):
            try:
                parts = self.frames.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            received = time.monotonic()
            self.frames_in += 1
            try:
                frame = self._decode_frame(parts)
                ranks = n_taken < BEHIND_FRAMES and self.table.ranks_due(frame)
            except Exception as exc:  # noqa: BLE001 - counted and dropped, as _guard does
                self._count_error(exc)
                continue
            group.append((frame, received))
            if ranks or len(group) >= FRAMES_PER_GROUP:
                self._handle_frames(group)
                group = []
        if group:
            self._handle_frames(group)

    def _decode_frame(self, parts: list[bytes]) -> Frame:
        return wire.decode_frame(parts, self.limits)  # wrong_message_type for anything but a frame

    def _handle_frames(self, group: list[tuple[Frame, float]]) -> None:
        try:
            out, errors = self.table.handle_many(group)
        except Exception as exc:  # noqa: BLE001 - handle_many hands frame errors back; this is a bug
            self.drops["internal"] += len(group) - 1  # every frame of the group is lost
            self._count_error(exc)
            return
        for error in errors:
            self._count_error(error)
        self._publish(out, (f.stream for f, _ in group))

    def _drain_osc(self) -> None:
        assert self._osc_in is not None and self._assembler is not None
        self._drain_udp(self._osc_in, "OSC", self._handle_osc)

    def _drain_udp(self, sock: socket.socket, kind: str, handle: Callable[[bytes, tuple, float], None]) -> None:
        """Up to ``service.max_batch`` datagrams of an OSC or VMC socket, each in its own ``try``."""
        for _ in range(self.config.service.max_batch):
            try:
                data, sender = sock.recvfrom(65_536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("%s receive failed: %s", kind, exc)
                return
            received = time.monotonic()
            if not self._osc_senders.allows(sender):
                self.frames_in += 1  # a refused datagram counts as one message, as on ZeroMQ
                self._drop("osc_sender_refused", f"{kind} datagram from {sender[0]}, which osc.allow_senders lacks")
                continue
            self._guard(handle, data, sender, received)

    def _handle_osc(self, data: bytes, sender: tuple, received: float) -> None:
        assert self._assembler is not None
        # Plain-form frames are assembled per sender address (a /mw/joint names no stream).
        # frames_in: every frame a datagram delivers, or 1 for a datagram refused (SPEC 6).
        try:
            frames = self._assembler.feed(data, source=sender)
        except Exception:
            self.frames_in += 1
            raise
        for frame in frames:
            self.frames_in += 1
            self._guard(lambda f: self._publish(self.table.handle(f, received), (f.stream,)), frame)

    def _drain_vmc(self) -> None:
        # VMC datagrams become frames in protocol/vmc.py, then go the OSC frames' way.
        assert self._vmc_in is not None and self._vmc is not None
        self._drain_udp(self._vmc_in, "VMC", self._handle_vmc)

    def _handle_vmc(self, data: bytes, sender: tuple, received: float) -> None:
        assert self._vmc is not None
        try:  # frames_in as for OSC: every frame a datagram delivers, or 1 for a refused datagram
            frames = self._vmc.feed(data, source=sender, received_s=received)
        except Exception:
            self.frames_in += 1
            raise
        for frame in frames:
            self.frames_in += 1
            self._guard(lambda f: self._publish(self.table.handle(f, received), (f.stream,)), frame)

    def _guard(self, fn: Any, *args: Any) -> None:
        """Run one message's handling; count and drop whatever it raises."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - one bad message must never stop the loop
            self._count_error(exc)

    def _count_error(self, exc: Exception) -> None:
        """Count a dropped message: by reason for a ProtocolError, as ``internal`` otherwise."""
        if isinstance(exc, ProtocolError):
            self._drop(exc.reason, str(exc))
        else:
            self.drops["internal"] += 1
            # The traceback once per interval: a bug hit by every frame must not flood the log.
            now = time.monotonic()
            if now - self._last_warn.get("internal", -1e9) >= WARN_INTERVAL_S:
                self._last_warn["internal"] = now
                log.error("internal error while handling a message (dropped, %d so far)",
                          self.drops["internal"], exc_info=exc)

    def _drop(self, reason: str, message: str) -> None:
        self.drops[reason] += 1
        # SPEC 4.6 `last_drops`: why the latest message of each reason was dropped (e.g. which
        # canonical joints a rig_unmapped stream lacks), for `ctl status`, not only the log.
        self._last_drops[reason] = message[:400]
        now = time.monotonic()
        if now - self._last_warn.get(reason, -1e9) >= WARN_INTERVAL_S:
            self._last_warn[reason] = now
            log.warning("dropped (%s, %d so far): %s", reason, self.drops[reason], message)

    # -- results ------------------------------------------------------------------
    def _publish(self, out: Outputs, streams: Iterable[str] = ()) -> None:
        # One try per message: a result that fails to encode (a bug) costs only itself.
        # ``streams``: those whose frames made ``out``; each one's newest canonical pose goes
        # out on skeleton/<stream> (service.skeleton_topic), at most one per stream and call.
        for rank in out.ranks:
            try:
                self._send(wire.encode(rank))
                self.ranks_out += 1
                if self._osc_destinations:
                    # SPEC 8: the slot count is the configured top_k for the life of the process,
                    # so set_params top_k never changes the channel set.
                    self._osc_send(osc.rank_bundle(rank, self.engine.n_clips, n_slots=self.config.window.top_k))
            except Exception as exc:  # noqa: BLE001
                self._count_error(exc)
        for event in out.events:
            try:
                self._send(wire.encode(event))
                self.events_out += 1
                if self._osc_destinations:
                    self._osc_send(osc.event_message(event))
            except Exception as exc:  # noqa: BLE001
                self._count_error(exc)
        if self.config.service.skeleton_topic:
            for stream in dict.fromkeys(streams):
                slot = self.table.streams.get(stream)
                try:
                    skeleton = slot.pipeline.take_skeleton() if slot is not None else None
                    if skeleton is not None:
                        self._send(wire.encode(skeleton))
                except Exception as exc:  # noqa: BLE001
                    self._count_error(exc)

    def _send(self, parts: list[bytes]) -> None:
        try:
            self.results.send_multipart(parts, zmq.NOBLOCK)
        except zmq.Again:
            self.drops["results_backpressure"] += 1

    def _osc_send(self, datagram: bytes) -> None:
        assert self._osc_out is not None
        for dest in self._osc_destinations:
            try:
                self._osc_out.sendto(datagram, dest)
            except OSError:
                # Nobody listening on a UDP destination is normal (ICMP refused); count it.
                self.drops["osc_send_failed"] += 1

    def status(self) -> Status:
        drops = dict(self.drops)
        # Frames a sender numbered but that never arrived (seq gaps): lost before the daemon.
        drops["seq_gap"] = self.table.counts["frames_lost"]
        return Status(uptime_s=time.monotonic() - self.started_s, n_streams=len(self.table.streams),
                      frames_in=min(self.frames_in, MAX_COUNT), frames_out=min(self.ranks_out, MAX_COUNT),
                      drops={k: min(v, MAX_COUNT) for k, v in drops.items()},
                      index_version=self.engine.version, index_path=_display_path(self.engine.path),
                      n_clips=self.engine.n_clips)

    # -- control ------------------------------------------------------------------
    def _drain_control(self) -> None:
        for _ in range(64):
            try:
                parts = self.control.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            # ROUTER prepends the peer identity; REQ adds an empty delimiter frame.
            idx = parts.index(b"") + 1 if b"" in parts[:-1] else 1
            envelope, body = parts[:idx], parts[idx:]
            reply = self._control_reply(body, envelope)
            if reply is not None:  # None: answered later (a reload, once loaded)
                self._send_reply(envelope, reply)

    def _send_reply(self, envelope: list[bytes], reply: ControlReply) -> None:
        try:
            payload = wire.encode(reply)
        except Exception as exc:  # noqa: BLE001 - a result we cannot encode is our bug: say so, go on
            self._count_error(exc)
            payload = wire.encode(ControlReply(ok=False, error="the daemon could not encode its answer "
                                               "(a bug, logged); nothing was changed by encoding it",
                                               id=reply.id, reason="internal"))
        try:
            self.control.send_multipart(envelope + payload, zmq.NOBLOCK)
        except zmq.ZMQError:
            self.drops["control_reply_failed"] += 1

    def _control_reply(self, body: list[bytes], envelope: list[bytes]) -> ControlReply | None:
        """The reply to one request (None when it comes later); errors as sentences, codes in ``reason``."""
        request_id = None
        try:
            msg = wire.decode_control(body, self.limits)
            request_id = msg.id
            cmd, args = msg.cmd, dict(msg.args or {})
            security.check_command(cmd, self.config.security.control_read_only)
            if cmd == "reload":
                self._queue_reload(self._reload_target(args), envelope, request_id)
                return None
            handler = self._commands.get(cmd)
            if handler is None:
                raise ControlError(f"there is no command {cmd!r}; the daemon knows "
                                   f"{', '.join(sorted(self._commands))}", reason="unknown_command")
            return ControlReply(ok=True, result=handler(args), error=None, id=request_id)
        except ProtocolError as exc:
            self._drop(exc.reason, str(exc))
            if request_id is None:
                request_id = _peek_id(body, self.limits)
            return ControlReply(ok=False, result=None, error=str(exc), id=request_id, reason=exc.reason)
        except ControlError as exc:
            return ControlReply(ok=False, result=None, error=str(exc), id=request_id, reason=exc.reason)
        except ConfigError as exc:  # a parameter out of its range (set_params)
            return ControlReply(ok=False, result=None, error=f"refused: {exc}", id=request_id, reason="bad_args")
        except Exception as exc:  # noqa: BLE001
            log.exception("internal error in a control command")
            self.drops["internal"] += 1
            return ControlReply(ok=False, result=None, id=request_id, reason="internal",
                                error=f"the daemon failed on this request (a bug, logged): {exc}")

    # One method per command, in the dispatch table built in __init__; each takes the
    # request's args and returns its result, or raises ControlError (a sentence and a code).
    def _cmd_ping(self, args: dict[str, Any]) -> Any:
        return "pong"

    def _cmd_status(self, args: dict[str, Any]) -> Any:
        s = self.status()
        return {"uptime_s": s.uptime_s, "n_streams": s.n_streams, "frames_in": s.frames_in,
                "frames_out": s.frames_out, "drops": s.drops, "index_version": s.index_version,
                "index_path": s.index_path, "n_clips": s.n_clips,
                "counts": {k: min(v, MAX_COUNT) for k, v in self.table.counts.items()},
                "reload": self._last_reload, "last_drops": dict(self._last_drops)}

    def _cmd_list_streams(self, args: dict[str, Any]) -> Any:
        return self.table.describe()

    def _cmd_list_clips(self, args: dict[str, Any]) -> Any:
        return [{"clip": i, "name": n, "label": lab} for i, (n, lab)
                in enumerate(zip(self.engine.clip_names, self.engine.clip_labels))]

    def _cmd_get_params(self, args: dict[str, Any]) -> Any:
        return _params_dict(self.table.params)

    def _cmd_set_params(self, args: dict[str, Any]) -> Any:
        params = _params_from(self.table.params, args)
        events = self.table.set_params(params)
        if events:
            self._publish(Outputs(events=events))
        return _params_dict(params)

    def _cmd_reset_stream(self, args: dict[str, Any]) -> Any:
        stream = args.get("stream")
        if not isinstance(stream, str):
            raise ControlError(f"reset_stream needs args.stream, a stream id (str); got {stream!r:.60}")
        events = self.table.reset_stream(stream)
        if events:
            self._publish(Outputs(events=events))
        return {"reset": events is not None, "events": len(events or [])}

    def _cmd_reload(self, args: dict[str, Any]) -> Any:
        raise AssertionError("reload is answered by _queue_reload")  # an invariant: never dispatched

    def _cmd_declare_skeleton(self, args: dict[str, Any]) -> Any:
        # The very rules (and reasons) a frame carrying these names would be refused with.
        sk = args.get("skeleton")
        joints = validate_skeleton(sk, args.get("joints"), self.limits)
        assert isinstance(sk, str)  # validate_skeleton refused anything else
        limit = 4 * self.limits.max_streams
        if sk not in self.table.skeletons and len(self.table.skeletons) >= limit:
            raise ControlError(f"{limit} skeletons are declared already (4 x limits.max_streams); "
                               "forget one first (forget_skeleton)")
        self.table.skeletons[sk] = joints
        return {"skeleton": sk, "n_joints": len(joints)}

    def _cmd_forget_skeleton(self, args: dict[str, Any]) -> Any:
        sk = args.get("skeleton")
        if not isinstance(sk, str):
            raise ControlError(f"forget_skeleton needs args.skeleton, a skeleton id (str); got {sk!r:.60}")
        # Streams already opened with it keep their joints; new frames naming it are refused.
        return {"skeleton": sk, "forgotten": self.table.skeletons.pop(sk, None) is not None}

    # -- reload -------------------------------------------------------------------
    def _reload_target(self, args: dict[str, Any]) -> str:
        unknown = set(args) - {"path"}
        if unknown:
            raise ControlError(f"reload takes only args.path; got {sorted(unknown)}")
        path = args.get("path")
        if path is None:
            return self.index_path
        if not isinstance(path, str) or not path:
            raise ControlError(f"reload takes args.path, a non-empty index directory (str), or no path to "
                               f"reload the current index; got {path!r:.60}")
        return path

    def _queue_reload(self, path: str, envelope: list[bytes] | None, request_id: int | None) -> None:
        if len(self._reload_queue) >= MAX_QUEUED_RELOADS:
            raise ControlError(f"{MAX_QUEUED_RELOADS} reloads are waiting already; try again once they are done",
                               reason="reload_failed")
        self._reload_queue.append(_ReloadJob(path, envelope, request_id))
        self._service_reloads()

    def _service_reloads(self) -> None:
        """Start, finish and answer reloads; called by the loop between messages.

        The new index is loaded and validated in a thread that only reads files; the swap
        (``StreamTable.swap_engine``) happens here, on the loop thread, at once.
        """
        if self._reload_requested:
            self._reload_requested = False
            if not any(job.envelope is None for job in self._reload_queue):  # SIGHUPs coalesce
                self._reload_queue.append(_ReloadJob(self.index_path, None, None))
        job = self._reload_job
        if job is not None and job.done.is_set():
            self._reload_job = None
            self._finish_reload(job)
        if self._reload_job is None and self._reload_queue:
            self._reload_job = job = self._reload_queue.pop(0)
            threading.Thread(target=job.run, name="motionwords-reload", daemon=True).start()

    def _finish_reload(self, job: _ReloadJob) -> None:
        shown = _display_path(job.path)
        if job.engine is not None:
            events = self.table.swap_engine(job.engine)
            self.engine, self.index_path = job.engine, job.path
            self._publish(Outputs(events=events))
            log.info("reloaded index %s (%d clips, version %s)", shown, job.engine.n_clips, job.engine.version)
            self._last_reload = {"ok": True, "error": None, "path": shown}
            reply = ControlReply(ok=True, id=job.request_id, result={
                "index_path": shown, "index_version": job.engine.version, "n_clips": job.engine.n_clips})
        else:
            exc = job.error
            if not isinstance(exc, MotionwordsError):
                log.error("reload of %s failed on a bug", shown, exc_info=exc)
            log.error("reload of %s failed, keeping %s: %s", shown, _display_path(self.engine.path), exc)
            error = f"reload of {shown} failed; the index {_display_path(self.engine.path)} keeps serving: {exc}"
            self._last_reload = {"ok": False, "error": error, "path": shown}
            reply = ControlReply(ok=False, error=error, id=job.request_id, reason="reload_failed")
        if job.envelope is not None:
            self._send_reply(job.envelope, reply)


def _params_dict(p: LiveParams) -> dict[str, Any]:
    # Every MatchParams field is a live parameter, so a new one needs no change here.
    return {"window_s": p.window_s, "hop_s": p.hop_s, "top_k": p.top_k, "min_fill": p.min_fill,
            **{f.name: getattr(p.match, f.name) for f in dataclasses.fields(p.match)}}


def _params_from(p: LiveParams, args: dict[str, Any]) -> LiveParams:
    """``p`` with ``args`` applied; WindowConfig and MatchParams check ranges (ConfigError names the key).

    Raises ControlError for an unknown name, a value that is not a finite number, or a
    top_k that is not a whole number.
    """
    known = set(_params_dict(p))
    unknown = set(args) - known
    if unknown:
        raise ControlError(f"set_params knows no parameter {', '.join(sorted(unknown))}; "
                           f"it knows {', '.join(sorted(known))}")
    for k, v in args.items():
        # ints are finite (and may be too large for a float: math.isfinite would overflow)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not math.isfinite(v)):
            raise ControlError(f"set_params: {k} must be a finite number; got {v!r:.60}")
    if "top_k" in args and (isinstance(args["top_k"], float) and not args["top_k"].is_integer()):
        raise ControlError(f"set_params: top_k must be a whole number; got {args['top_k']!r}")
    window_args: dict[str, Any] = {k: (int(v) if k == "top_k" else float(v)) for k, v in args.items()
                                   if k in ("window_s", "hop_s", "top_k", "min_fill")}
    match_keys = {f.name for f in dataclasses.fields(p.match)}
    match_args = {k: float(v) for k, v in args.items() if k in match_keys}
    return LiveParams(window=replace(p.window, **window_args), match=replace(p.match, **match_args))


def _display_path(path: str) -> str:
    """``path`` as valid UTF-8 for the wire: undecodable bytes (a non-UTF-8 file name) become U+FFFD."""
    try:
        return path.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:  # a lone surrogate that is no escaped byte
        return path.encode("utf-8", "replace").decode("utf-8")


def _peek_id(body: list[bytes], limits: Any) -> int | None:
    """The ``id`` of a refused request, when its payload is a msgpack map with an int ``id``."""
    if len(body) != 1 or len(body[0]) > limits.max_message_bytes:
        return None
    try:
        obj = msgpack.unpackb(body[0], raw=False, max_ext_len=0)
    except Exception:  # noqa: BLE001 - anything unreadable simply has no id to echo
        return None
    value = obj.get("id") if isinstance(obj, dict) else None
    if isinstance(value, int) and not isinstance(value, bool) and -(2**63) <= value <= MAX_COUNT:
        return value
    return None


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host.strip("[]"), int(port)


def run_forever(config: Config, index_path: str | Path) -> int:
    """Serve until SIGTERM/SIGINT (exit 0); SIGHUP reloads the index.

    Whenever the loop ends otherwise, the error is logged and this returns 1 at once: a
    socket that cannot be bound (BindError, one line naming the config key and the
    endpoint) or anything raised outside the per-message handling (with its traceback).
    A live process that no longer serves is the worst outcome.
    """
    logging.getLogger().setLevel(config.service.log_level)
    service = Service(config, index_path)
    previous: dict[signal.Signals, Any] = {}  # the handlers to put back (signal.signal's return value)
    for sig, handler in ((signal.SIGTERM, service.request_stop), (signal.SIGINT, service.request_stop),
                         (signal.SIGHUP, service.request_reload)):
        def on_signal(_signum: int, _frame: object, action: Callable[[], None] = handler) -> None:
            action()

        previous[sig] = signal.signal(sig, on_signal)
    try:
        service.run()
    except BindError as exc:
        log.error("%s", exc)
        return 1
    except Exception:  # noqa: BLE001 - the loop died: say why, and exit non-zero rather than linger
        log.critical("the service loop died; exiting", exc_info=True)
        return 1
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
    log.info("stopped: %d frames in, %d rankings and %d events out", service.frames_in,
             service.ranks_out, service.events_out)
    return 0
