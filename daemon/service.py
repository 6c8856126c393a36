"""The daemon's service loop: one thread, one poller, per-message error handling, counters, shutdown.

The walk of one frame, each module once:
  service (poll, receive) -> protocol.wire.decode_frame (bytes -> Frame, every check)
  -> stream_table.StreamTable.handle_many (stream rules) -> streams.StreamPipeline.advance
  (rig map, Y-up, engine.stream_features resampling) -> live_batch.run_work (the group's rows,
  words and windows; the due windows' top clips in one engine.live_top pass; ranks and matcher
  events in frame order) -> service.publish (PUB, OSC; the group's skeletons at once).

Every message gets its own ``try``: a ``ProtocolError`` is counted by reason (rate-limited
warning) and dropped, anything else logged with its traceback, counted as ``internal`` and
dropped. Anything raised outside that (a bind, the status encode) ends the loop and
:func:`run_forever` exits 1. Sockets are ``service_sockets.py``'s, control commands
``service_control.py``'s, reloads (loaded in a second thread) ``service_reload.py``'s.
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zmq
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # (a scikit-learn dependency)

from motionwords.daemon import security
from motionwords.daemon.config import Config
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.service_control import MAX_COUNT, ControlCommands, display_path, peek_id
from motionwords.daemon.service_reload import Reloader, ReloadJob
from motionwords.daemon.service_sockets import BindError, ServiceSockets
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import Outputs
from motionwords.protocol import osc, vmc, wire
from motionwords.protocol.errors import (
    DROP_REASONS,
    ConfigError,
    ControlError,
    MotionwordsError,
    ParameterError,
    ProtocolError,
)
from motionwords.protocol.messages import ControlReply, Frame, Status

__all__ = ["Service", "BindError", "run_forever"]

log = logging.getLogger("motionwords.daemon")

#: Seconds between two warnings of the same drop reason (the counter keeps every one).
WARN_INTERVAL_S = 5.0
POLL_TIMEOUT_MS = 50
#: Most frames handed to the stream table at once (StreamTable.handle_many). A group shares
#: the fixed cost of one feature batch; 16 (one frame of each of 16 streams) already takes
#: most of the saving, and bounds what a ranking frame waits for when frames queue up.
FRAMES_PER_GROUP = 16
#: Frames taken in one turn past which the loop counts as behind its senders (16 frames of
#: each of 16 streams, ~0.13 s of them at 120 Hz): ranking frames then stop closing their
#: group early. Far above a normal turn, so that a short stall of the machine does not
#: lengthen the latency of the rankings that follow it. A turn that took all of
#: ``service.max_batch`` left frames in the socket: the next turn is behind from its first
#: frame (a ranking alone in its group costs about twice its share of a full group).
BEHIND_FRAMES = 256
#: The flags of a result's topic part (an enum once, not an enum operation per message).
_SEND_MORE = zmq.SNDMORE | zmq.NOBLOCK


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
        self.frames_in = 0
        self.ranks_out = 0
        self.events_out = 0
        self.started_s = time.monotonic()
        self._stop = threading.Event()
        self._reloads = Reloader()
        #: The last reload's outcome for the control `status` ({ok, error, path}), None before any.
        self.last_reload: dict[str, Any] | None = None
        self._commands = ControlCommands(self)
        self._last_warn: dict[str, float] = {}
        # Inputs ("frames", "OSC", "VMC") whose last turn took service.max_batch: behind from the next turn's start.
        self._behind: set[str] = set()
        #: SPEC 4.6 `last_drops`: why the latest message of each reason was dropped.
        self.last_drops: dict[str, str] = {}
        self._osc_in: socket.socket | None = None
        self._osc_out: socket.socket | None = None
        self._osc_destinations: list[tuple[str, int]] = []
        self._assembler = osc.OscFrameAssembler(self.limits) if config.osc.enabled else None
        # VMC input (protocol/vmc.py): a second UDP socket when vmc.enabled; its frames take the OSC path.
        self._vmc = (vmc.VmcReceiver(self.limits, config.vmc.stream_id, config.vmc.max_senders)
                     if config.vmc.enabled else None)
        self._vmc_in: socket.socket | None = None
        self.drops.update(dict.fromkeys(vmc.REASONS, 0))
        self.sockets = ServiceSockets(config, self.context, self.drops, vmc=self._vmc is not None)
        #: Bound addresses by name (frames, results, control, osc, vmc), once bound.
        self.endpoints = self.sockets.endpoints

    # -- lifecycle ---------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the loop to stop (thread- and signal-safe)."""
        self._stop.set()

    def request_reload(self) -> None:
        """Ask the loop to reload the index at its next turn (SIGHUP)."""
        self._reloads.request()

    def _bind(self) -> None:
        self.sockets.bind()
        net = self.sockets
        assert net.frames is not None and net.results is not None and net.control is not None  # bound
        self.frames, self.results, self.control = net.frames, net.results, net.control
        self._osc_in, self._vmc_in, self._osc_out = net.osc_in, net.vmc_in, net.osc_out
        self._osc_destinations = net.osc_destinations

    def close(self) -> None:
        self.sockets.close()
        self._osc_in = self._osc_out = self._vmc_in = None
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
            # BLAS on one thread: the loop's products are a few hundred rows at most, and
            # OpenBLAS's threads waiting for a core cost far more than they give when the
            # daemon shares the machine (a 256-row group took 18 ms under load). Thread
            # counts split rows, not sums: the same bits.
            with threadpool_limits(limits=1, user_api="blas"):
                self._loop()
            self.publish(Outputs(events=self.table.close_all()))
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
                self.publish(Outputs(events=self.table.evict_idle(now)))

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
        behind = 0 if "frames" in self._behind else BEHIND_FRAMES
        self._behind.discard("frames")
        for n_taken in range(self.config.service.max_batch):
            try:
                parts = self.frames.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            received = time.monotonic()
            self.frames_in += 1
            try:
                frame = wire.decode_frame(parts, self.limits)  # wrong_message_type for anything but a frame
                ranks = n_taken < behind and self.table.ranks_due(frame)
            except Exception as exc:  # noqa: BLE001 - counted and dropped: one bad message never stops the loop
                self._count_error(exc)
                continue
            group.append((frame, received))
            if ranks or len(group) >= FRAMES_PER_GROUP:
                self._handle_frames(group)
                group = []
        else:
            self._behind.add("frames")  # max_batch taken: frames are waiting
        if group:
            self._handle_frames(group)

    def _handle_frames(self, group: list[tuple[Frame, float]]) -> None:
        try:
            out, errors = self.table.handle_many(group)
        except Exception as exc:  # noqa: BLE001 - handle_many hands frame errors back; this is a bug
            self.drops["internal"] += len(group) - 1  # every frame of the group is lost
            self._count_error(exc)
            return
        for error in errors:
            self._count_error(error)
        self.publish(out, (f.stream for f, _ in group))

    def _drain_osc(self) -> None:
        assert self._osc_in is not None and self._assembler is not None
        self._drain_udp(self._osc_in, "OSC", self._read_osc)

    def _drain_udp(self, sock: socket.socket, kind: str, read: Callable[[bytes, tuple, float], list[Frame]]) -> None:
        """Up to ``service.max_batch`` datagrams of an OSC or VMC socket, each read in its own ``try``; their
        frames go to the table in groups as in _drain_frames. frames_in: each frame, or 1 per refused datagram."""
        group: list[tuple[Frame, float]] = []
        behind = 0 if kind in self._behind else BEHIND_FRAMES
        self._behind.discard(kind)
        for n_taken in range(self.config.service.max_batch):
            try:
                data, sender = sock.recvfrom(65_536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.warning("%s receive failed: %s", kind, exc)
                break
            received = time.monotonic()
            if not self._osc_senders.allows(sender):
                self.frames_in += 1  # a refused datagram counts as one message, as on ZeroMQ
                self._drop("osc_sender_refused", f"{kind} datagram from {sender[0]}, which osc.allow_senders lacks")
                continue
            try:
                frames = read(data, sender, received)
                ranks = n_taken < behind and any(self.table.ranks_due(f) for f in frames)
            except Exception as exc:  # noqa: BLE001 - counted and dropped (SPEC 6: as one message)
                self.frames_in += 1
                self._count_error(exc)
                continue
            self.frames_in += len(frames)
            group += ((frame, received) for frame in frames)
            if ranks or len(group) >= FRAMES_PER_GROUP:
                self._handle_frames(group)
                group = []
        else:
            self._behind.add(kind)
        if group:
            self._handle_frames(group)

    def _read_osc(self, data: bytes, sender: tuple, received: float) -> list[Frame]:
        assert self._assembler is not None  # plain-form frames are assembled per sender (/mw/joint names none)
        return self._assembler.feed(data, source=sender)

    def _drain_vmc(self) -> None:
        # VMC datagrams become frames in protocol/vmc.py, then go the OSC frames' way.
        assert self._vmc_in is not None and self._vmc is not None
        self._drain_udp(self._vmc_in, "VMC", self._read_vmc)

    def _read_vmc(self, data: bytes, sender: tuple, received: float) -> list[Frame]:
        assert self._vmc is not None
        return self._vmc.feed(data, source=sender, received_s=received)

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
        self.last_drops[reason] = message[:400]
        now = time.monotonic()
        if now - self._last_warn.get(reason, -1e9) >= WARN_INTERVAL_S:
            self._last_warn[reason] = now
            log.warning("dropped (%s, %d so far): %s", reason, self.drops[reason], message)

    # -- results ------------------------------------------------------------------
    def publish(self, out: Outputs, streams: Iterable[str] = ()) -> None:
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
            made, errors = self.table.take_skeletons(streams)  # the group's at once, each pose failing alone
            for error in errors:
                self._count_error(error)
            for skeleton in made:
                try:
                    self._send(wire.encode(skeleton))
                except Exception as exc:  # noqa: BLE001
                    self._count_error(exc)

    def _send(self, parts: list[bytes]) -> None:
        try:
            if len(parts) == 2:  # [topic, payload]: send_multipart's two sends, without its checks
                self.results.send(parts[0], _SEND_MORE)
                self.results.send(parts[1], zmq.NOBLOCK)
            else:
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
                      index_version=self.engine.version, index_path=display_path(self.engine.path),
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
            if cmd == "reload":  # answered once the index is loaded (_finish_reload)
                self._reloads.queue(Reloader.target(args, self.index_path), envelope, request_id)
                self._service_reloads()
                return None
            return ControlReply(ok=True, result=self._commands.run(cmd, args), error=None, id=request_id)
        except ProtocolError as exc:
            self._drop(exc.reason, str(exc))
            if request_id is None:
                request_id = peek_id(body, self.limits)
            return ControlReply(ok=False, result=None, error=str(exc), id=request_id, reason=exc.reason)
        except ControlError as exc:
            return ControlReply(ok=False, result=None, error=str(exc), id=request_id, reason=exc.reason)
        except (ConfigError, ParameterError) as exc:  # a parameter out of its range (set_params)
            return ControlReply(ok=False, result=None, error=f"refused: {exc}", id=request_id, reason="bad_args")
        except Exception as exc:  # noqa: BLE001
            log.exception("internal error in a control command")
            self.drops["internal"] += 1
            return ControlReply(ok=False, result=None, id=request_id, reason="internal",
                                error=f"the daemon failed on this request (a bug, logged): {exc}")

    # -- reload -------------------------------------------------------------------
    def _service_reloads(self) -> None:
        """Start, finish and answer reloads; called by the loop between messages.

        The new index is loaded and validated in a thread that only reads files; the swap
        (``StreamTable.swap_engine``) happens here, on the loop thread, at once.
        """
        job = self._reloads.collect(self.index_path)
        if job is not None:
            self._finish_reload(job)
        self._reloads.start_next()

    def _finish_reload(self, job: ReloadJob) -> None:
        shown = display_path(job.path)
        if job.engine is not None:
            events = self.table.swap_engine(job.engine)
            self.engine, self.index_path = job.engine, job.path
            self.publish(Outputs(events=events))
            log.info("reloaded index %s (%d clips, version %s)", shown, job.engine.n_clips, job.engine.version)
            self.last_reload = {"ok": True, "error": None, "path": shown}
            reply = ControlReply(ok=True, id=job.request_id, result={
                "index_path": shown, "index_version": job.engine.version, "n_clips": job.engine.n_clips})
        else:
            exc = job.error
            if not isinstance(exc, MotionwordsError):
                log.error("reload of %s failed on a bug", shown, exc_info=exc)
            log.error("reload of %s failed, keeping %s: %s", shown, display_path(self.engine.path), exc)
            error = f"reload of {shown} failed; the index {display_path(self.engine.path)} keeps serving: {exc}"
            self.last_reload = {"ok": False, "error": error, "path": shown}
            reply = ControlReply(ok=False, error=error, id=job.request_id, reason="reload_failed")
        if job.envelope is not None:
            self._send_reply(job.envelope, reply)


def run_forever(config: Config, index_path: str | Path) -> int:
    """Serve until SIGTERM/SIGINT (exit 0); SIGHUP reloads the index.

    Whenever the loop ends otherwise, the error is logged and this returns 1 at once: a
    socket that cannot be bound (BindError, one line naming the config key and the
    endpoint) or anything raised outside the per-message handling (with its traceback).
    A live process that no longer serves is the worst outcome. Logging is the caller's to set up
    (``motionwords serve`` applies ``service.log_level`` unless ``-v``: clients/command.py).
    """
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
