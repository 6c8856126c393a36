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
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import socket
import threading
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import zmq

from motionwords.daemon.config import Config, is_loopback_endpoint
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import Engine, LiveParams, Outputs
from motionwords.protocol import osc, wire
from motionwords.protocol.errors import MotionwordsError, ProtocolError
from motionwords.protocol.messages import ControlReply, ControlRequest, Frame, Status

__all__ = ["Service", "run_forever"]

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
        # Every reason the decoders can give starts at 0, so `status` always lists them all.
        self.drops: Counter[str] = Counter({reason: 0 for reason in (*wire.REASONS, *osc.REASONS)})
        self.frames_in = 0
        self.ranks_out = 0
        self.events_out = 0
        self.started_s = time.monotonic()
        self._stop = threading.Event()
        self._reload_requested = False
        self._last_warn: dict[str, float] = {}
        self._osc_in: socket.socket | None = None
        self._osc_out: socket.socket | None = None
        self._osc_destinations: list[tuple[str, int]] = []
        self._assembler = osc.OscFrameAssembler(self.limits) if config.osc.enabled else None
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
        for key, endpoint in (("zmq.frames", cfg.zmq.frames), ("zmq.results", cfg.zmq.results),
                              ("zmq.control", cfg.zmq.control), ("osc.listen", cfg.osc.listen)):
            if not is_loopback_endpoint(endpoint):
                log.warning("%s binds %s: reachable from other machines (service.allow_remote)", key, endpoint)
        self.frames = self._socket(zmq.SUB, cfg.zmq.frames, "frames")
        # Room for bursts (a capture network hiccup, many streams at once) before libzmq drops.
        self.frames.setsockopt(zmq.RCVHWM, FRAMES_RCVHWM)
        self.frames.setsockopt(zmq.SUBSCRIBE, wire.FRAME_TOPIC_PREFIX)
        # A hard cap far above the limit: libzmq drops the *connection* of a peer that
        # exceeds MAXMSGSIZE (losing its good frames too), so messages merely over the
        # limit are let through and refused, counted, by wire.decode instead.
        self.frames.setsockopt(zmq.MAXMSGSIZE, 16 * self.limits.max_message_bytes)
        self.results = self._socket(zmq.PUB, cfg.zmq.results, "results")
        self.control = self._socket(zmq.ROUTER, cfg.zmq.control, "control")
        self.control.setsockopt(zmq.MAXMSGSIZE, 16 * self.limits.max_message_bytes)
        if cfg.osc.enabled:
            host, port = _host_port(cfg.osc.listen)
            sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.osc.receive_buffer_bytes)
            sock.bind((host, port))
            sock.setblocking(False)
            self._osc_in = sock
            self.endpoints["osc"] = "%s:%d" % sock.getsockname()[:2]
        self._osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._osc_destinations = [_host_port(d) for d in cfg.osc.destinations]

    def _socket(self, kind: int, endpoint: str, name: str) -> zmq.Socket:
        sock = self.context.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        sock.bind(endpoint)
        self._sockets.append(sock)
        self.endpoints[name] = sock.getsockopt_string(zmq.LAST_ENDPOINT)
        return sock

    def close(self) -> None:
        for sock in self._sockets:
            sock.close(linger=0)
        self._sockets.clear()
        for s in (self._osc_in, self._osc_out):
            if s is not None:
                s.close()
        self._osc_in = self._osc_out = None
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
        next_status = time.monotonic()
        next_evict = time.monotonic() + 1.0
        while not self._stop.is_set():
            ready = dict(poller.poll(POLL_TIMEOUT_MS))
            if self.frames in ready:
                self._drain_frames()
            if self._osc_in is not None and self._osc_in.fileno() in ready:
                self._drain_osc()
            if self.control in ready:
                self._drain_control()
            if self._reload_requested:
                self._reload_requested = False
                self._reload(None)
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
        msg = wire.decode(parts, self.limits)
        if not isinstance(msg, Frame):
            raise ProtocolError(f"the frames socket takes frame messages, got {type(msg).__name__}",
                                reason="wrong_message_type")
        return msg

    def _handle_frames(self, group: list[tuple[Frame, float]]) -> None:
        try:
            out, errors = self.table.handle_many(group)
        except Exception as exc:  # noqa: BLE001 - handle_many hands frame errors back; this is a bug
            self.drops["internal"] += len(group) - 1  # every frame of the group is lost
            self._count_error(exc)
            return
        for exc in errors:
            self._count_error(exc)
        self._publish(out)

    def _drain_osc(self) -> None:
        assert self._osc_in is not None and self._assembler is not None
        for _ in range(self.config.service.max_batch):
            try:
                data, sender = self._osc_in.recvfrom(65_536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("OSC receive failed: %s", exc)
                return
            received = time.monotonic()
            self._guard(self._handle_osc, data, sender, received)

    def _handle_osc(self, data: bytes, sender: tuple, received: float) -> None:
        assert self._assembler is not None
        # Plain-form frames are assembled per sender address (a /mw/joint names no stream).
        frames = self._assembler.feed(data, source=sender)
        for frame in frames:
            self.frames_in += 1
            self._guard(lambda f: self._publish(self.table.handle(f, received)), frame)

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
        now = time.monotonic()
        if now - self._last_warn.get(reason, -1e9) >= WARN_INTERVAL_S:
            self._last_warn[reason] = now
            log.warning("dropped (%s, %d so far): %s", reason, self.drops[reason], message)

    # -- results ------------------------------------------------------------------
    def _publish(self, out: Outputs) -> None:
        # One try per message: a result that fails to encode (a bug) costs only itself.
        for rank in out.ranks:
            try:
                self._send(wire.encode(rank))
                self.ranks_out += 1
                if self._osc_destinations:
                    self._osc_send(osc.rank_bundle(rank, self.engine.n_clips, n_slots=self.table.params.top_k))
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
                      frames_in=self.frames_in, frames_out=self.ranks_out, drops=drops,
                      index_version=self.engine.version, index_path=self.engine.path,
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
            reply = self._control_reply(body)
            try:
                self.control.send_multipart(envelope + wire.encode(reply), zmq.NOBLOCK)
            except zmq.ZMQError:
                self.drops["control_reply_failed"] += 1

    def _control_reply(self, body: list[bytes]) -> ControlReply:
        request_id = None
        try:
            msg = wire.decode(body, self.limits)
            if not isinstance(msg, ControlRequest):
                raise ProtocolError(f"the control socket takes control requests, got {type(msg).__name__}",
                                    reason="wrong_message_type")
            request_id = msg.id
            result = self._command(msg.cmd, dict(msg.args or {}))
            return ControlReply(ok=True, result=result, error=None, id=request_id)
        except ProtocolError as exc:
            self._drop(exc.reason, str(exc))
            return ControlReply(ok=False, result=None, error=str(exc), id=request_id)
        except (MotionwordsError, ValueError, TypeError, KeyError) as exc:
            return ControlReply(ok=False, result=None, error=f"{type(exc).__name__}: {exc}", id=request_id)
        except Exception as exc:  # noqa: BLE001
            log.exception("internal error in control command")
            self.drops["internal"] += 1
            return ControlReply(ok=False, result=None, error=f"internal error: {exc}", id=request_id)

    def _command(self, cmd: str, args: dict[str, Any]) -> Any:
        if cmd == "ping":
            return "pong"
        if cmd == "status":
            s = self.status()
            return {"uptime_s": s.uptime_s, "n_streams": s.n_streams, "frames_in": s.frames_in,
                    "frames_out": s.frames_out, "drops": s.drops, "index_version": s.index_version,
                    "index_path": s.index_path, "n_clips": s.n_clips, "counts": dict(self.table.counts)}
        if cmd == "list_streams":
            return self.table.describe()
        if cmd == "list_clips":
            return [{"clip": i, "name": n, "label": lab} for i, (n, lab)
                    in enumerate(zip(self.engine.clip_names, self.engine.clip_labels))]
        if cmd == "get_params":
            return _params_dict(self.table.params)
        if cmd == "set_params":
            params = _params_from(self.table.params, args)
            self.table.set_params(params)
            return _params_dict(params)
        if cmd == "reset_stream":
            stream = args.get("stream")
            if not isinstance(stream, str):
                raise ValueError("reset_stream needs args.stream (str)")
            events = self.table.reset_stream(stream)
            if events:
                self._publish(Outputs(events=events))
            return {"reset": events is not None, "events": len(events or [])}
        if cmd == "reload":
            path = args.get("path")
            if path is not None and not isinstance(path, str):
                raise ValueError("reload takes args.path (str) or nothing")
            return self._reload(path)
        if cmd == "declare_skeleton":
            sk, joints = args.get("skeleton"), args.get("joints")
            if not isinstance(sk, str) or not sk or not isinstance(joints, list) or not joints \
                    or not all(isinstance(j, str) for j in joints):
                raise ValueError("declare_skeleton needs args.skeleton (str) and args.joints (list of str)")
            if len(joints) > self.limits.max_joints:
                raise ValueError(f"{len(joints)} joints; the limit is {self.limits.max_joints}")
            if sk not in self.table.skeletons and len(self.table.skeletons) >= 4 * self.limits.max_streams:
                raise ValueError("too many skeletons declared")
            self.table.skeletons[sk] = tuple(joints)
            return {"skeleton": sk, "n_joints": len(joints)}
        raise ValueError(f"unknown command {cmd!r}; known: ping, status, list_streams, list_clips, "
                         "get_params, set_params, reset_stream, reload, declare_skeleton")

    def _reload(self, path: str | None) -> dict[str, Any]:
        """Load the index (again) and swap it in; on failure the old one keeps serving."""
        target = path or self.index_path
        try:
            engine = Engine.load(target)
        except MotionwordsError as exc:
            log.error("reload of %s failed, keeping %s: %s", target, self.engine.path, exc)
            raise
        self.engine = engine
        self.index_path = target
        self.table.swap_engine(engine)
        log.info("reloaded index %s (%d clips, version %s)", target, engine.n_clips, engine.version)
        return {"index_path": target, "index_version": engine.version, "n_clips": engine.n_clips}


def _params_dict(p: LiveParams) -> dict[str, Any]:
    # Every MatchParams field is a live parameter, so a new one needs no change here.
    return {"window_s": p.window_s, "hop_s": p.hop_s, "top_k": p.top_k, "min_fill": p.min_fill,
            **{f.name: getattr(p.match, f.name) for f in dataclasses.fields(p.match)}}


def _params_from(p: LiveParams, args: dict[str, Any]) -> LiveParams:
    """``p`` with ``args`` applied; WindowConfig and MatchParams validate (ConfigError names the key)."""
    known = set(_params_dict(p))
    unknown = set(args) - known
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(known)}")
    for k, v in args.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"parameter {k} must be a number, got {v!r}")
    if "top_k" in args and int(args["top_k"]) != args["top_k"]:
        raise ValueError(f"top_k must be an integer, got {args['top_k']!r}")
    window_args = {k: (int(v) if k == "top_k" else float(v)) for k, v in args.items()
                   if k in ("window_s", "hop_s", "top_k", "min_fill")}
    match_keys = {f.name for f in dataclasses.fields(p.match)}
    match_args = {k: float(v) for k, v in args.items() if k in match_keys}
    return LiveParams(window=replace(p.window, **window_args), match=replace(p.match, **match_args))


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host.strip("[]"), int(port)


def run_forever(config: Config, index_path: str | Path) -> int:
    """Serve until SIGTERM/SIGINT (exit 0); SIGHUP reloads the index."""
    logging.getLogger().setLevel(config.service.log_level)
    service = Service(config, index_path)
    previous = {}
    for sig, handler in ((signal.SIGTERM, service.request_stop), (signal.SIGINT, service.request_stop),
                         (signal.SIGHUP, service.request_reload)):
        previous[sig] = signal.signal(sig, lambda _s, _f, h=handler: h())
    try:
        service.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    log.info("stopped: %d frames in, %d rankings and %d events out", service.frames_in,
             service.ranks_out, service.events_out)
    return 0
