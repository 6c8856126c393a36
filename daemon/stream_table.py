"""The table of live streams: routing decoded frames and the rules across streams.

:class:`StreamTable` is the single entry point for decoded frames: it looks a frame's
stream up (opening it on its first valid frame, under the admission rules of SPEC 7.4:
candidates first, established after a few frames, within ``limits.max_streams``), resolves
its joints (declared skeletons), applies the per-stream rules (rate limit, sequence and
time order, restarts, rate and rig changes, idle eviction) and counts what it noticed,
then hands the frame to the stream's pipeline; :meth:`StreamTable.handle_many` does a
group of frames with their feature rows computed as one batch, with the very bits one
frame at a time gives. One stream's own path (rig map, features, words, window, ranks,
events) and the loaded engine live in ``streams.py``
(:class:`~motionwords.daemon.streams.StreamPipeline`,
:class:`~motionwords.daemon.streams.Engine`). Nothing here opens a socket: the service
loop feeds it and publishes what it returns, and the offline tagger feeds the very same
table frame by frame.
"""

from __future__ import annotations

import itertools
import logging
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

from motionwords.daemon.config import Config
from motionwords.daemon.engine.stream_features import _finish_many
from motionwords.daemon.streams import Engine, LiveParams, Outputs, StreamPipeline
from motionwords.protocol import rigs
from motionwords.protocol.errors import InvalidFrame, LimitExceeded, ProtocolError, RigError
from motionwords.protocol.messages import Event, Frame

__all__ = ["StreamTable", "DROP_REASONS", "COUNTS", "MAX_TIME_S", "MAX_SEQ_GAP"]

log = logging.getLogger(__name__)

#: Every ``reason`` the table puts on the frames it refuses (the service lists them from 0).
DROP_REASONS = ("too_many_streams", "rate_limited", "duplicate_seq", "out_of_order", "time_not_increasing",
                "time_out_of_range", "unknown_skeleton", "rig_unmapped", "degenerate_pose")
#: What ``counts`` holds (accepted frames that changed something), each from 0.
COUNTS = ("frames_lost", "seq_jumps", "stream_restarts", "clock_steps", "time_jumps", "rig_changes",
          "rate_changes", "streams_opened", "streams_evicted", "candidates_evicted")
#: Largest |t| taken, seconds (2^32, 136 years): beyond it float64 cannot resolve the
#: 30 Hz analysis grid (at 1e20, t + 1/30 == t), and walking it once hung the daemon.
MAX_TIME_S = 2.0**32
#: A stream whose clock goes back by more than this (while its seq rises or falls) restarts.
CLOCK_STEP_S = 0.5
#: Consecutive frames refused as time_not_increasing (seq rising) after which the stream
#: restarts at the next such frame: a clock stepped back by less than CLOCK_STEP_S.
MAX_TIME_REFUSALS = 8
#: Consecutive frames refused as out_of_order, their seq and t rising among themselves,
#: after which the stream restarts at the next such frame (a renumbered sender).
MAX_ORDER_REFUSALS = 8
#: A candidate stream (not yet established) silent for longer than this may make room
#: for a new id (see StreamTable._admit), seconds.
CANDIDATE_GRACE_S = 0.5
#: Candidate streams kept beside the established ones, per ``limits.max_streams``.
CANDIDATES_PER_STREAM = 2
#: A seq jump larger than this is a sender's renumbering, counted in seq_jumps, not lost frames.
MAX_SEQ_GAP = 2**20

# StreamTable.handle_many's queued pipeline work: [kind, frame number, pipeline, ...].
_FLUSH, _RESET, _PUSH = "flush", "reset", "push"


@dataclass
class _StreamSlot:
    pipeline: StreamPipeline
    last_seen_s: float
    n_frames: int = 0
    dt_ema_s: float | None = None
    n_rate_outliers: int = 0
    tokens: float = 0.0
    #: Highest seq of a refused frame since the last accepted one moved past it: frames
    #: that arrived (refused) are not lost, and are never counted as a gap twice.
    last_refused_seq: int = -1
    #: Set once ``streams.establish_frames`` of its frames were accepted (SPEC 7.4);
    #: only established streams count against ``limits.max_streams``.
    established: bool = False
    n_time_refusals: int = 0
    #: Consecutive frames refused as out_of_order whose seq and t rose among themselves,
    #: and the last of them (seq, t): a sender that restarted without going back to 0.
    n_order_refusals: int = 0
    last_order_refusal: tuple[int, float] | None = None


class StreamTable:
    """Every live stream, keyed by id; the single entry point for decoded frames.

    Frames it refuses raise ``ProtocolError`` subclasses (the caller counts them by reason);
    ``counts`` holds what it noticed but accepted (sequence gaps, restarts, rig and rate changes,
    streams opened and evicted), reported by the daemon's ``status``.
    """

    def __init__(self, engine: Engine, config: Config) -> None:
        self.engine = engine
        self.config = config
        self.params = LiveParams.from_config(config)
        self.streams: dict[str, _StreamSlot] = {}
        self.skeletons: dict[str, tuple[str, ...]] = {}
        self.counts: Counter[str] = Counter(dict.fromkeys(COUNTS, 0))
        # One source of event ids for every stream, for the life of the table (reloads and
        # set_params included): an id is never reused, and ids only increase.
        self._event_ids = itertools.count(1)
        self._mappings: dict[tuple[str, ...], rigs.RigMapping] = {}

    # -- frames ------------------------------------------------------------------
    def handle(self, frame: Frame, received_s: float) -> Outputs:
        """Route one decoded frame; raises ProtocolError subclasses for frames it refuses.

        ``received_s`` is the frame's arrival time (``time.monotonic()``): the rate limit
        and idle rules read it, and a ranking's ``latency_ms`` counts from it.
        """
        out, errors = self.handle_many(((frame, received_s),))
        if errors:
            raise errors[0]
        return out

    def handle_many(self, frames: Iterable[tuple[Frame, float]]) -> tuple[Outputs, list[Exception]]:
        """:meth:`handle` of several ``(frame, received_s)`` in arrival order, as one batch.

        Same state, outputs (in the same order) and refusals as calling :meth:`handle` on
        each in turn, but the feature rows of all the frames come from one numpy batch
        (``stream_features._finish_many``), whose fixed cost would otherwise be paid per frame.
        Two passes: every frame's checks, rig map and resampling in arrival order, queueing
        its pipeline work (match flushes, resets, the frame itself); then the rows of every
        queued frame at once, and the queue in order (words, windows, ranks, events).

        Returns
        -------
        out : Outputs
        errors : list of Exception
            What :meth:`handle` would have raised for each frame it refused (ProtocolError)
            or failed on (anything else, a bug), one per such frame; they produce no output.
        """
        ops: list[list] = []
        errors: list[Exception] = []
        failed: set[int] = set()
        for n, (frame, received_s) in enumerate(frames):
            try:
                self._route(n, frame, received_s, ops)
            except Exception as exc:  # noqa: BLE001 - handed back per frame, as handle() raises it
                errors.append(exc)
                failed.add(n)
        pushes = [op for op in ops if op[0] is _PUSH]
        try:
            rows: list | None = _finish_many([(op[2].featurizer, *op[5]) for op in pushes]) if pushes else []
        except Exception:  # noqa: BLE001 - a bug in the batch: redo it per frame below, so it hits one
            rows = None
        if rows is not None:
            for op, features in zip(pushes, rows):
                op[5] = features
        out = Outputs()
        skip = current = -1
        marks = (0, 0)
        for op in ops:
            kind, n, p = op[0], op[1], op[2]
            if n == skip:
                continue
            if n != current:
                current, marks = n, (len(out.ranks), len(out.events))
            try:
                if kind is _FLUSH:
                    events = p.flush(op[3])
                    # A frame refused after its stream's match was ended (an unmappable rig
                    # change): the match stays ended, its events go with the frame.
                    if n not in failed:
                        out.events.extend(events)
                elif kind is _RESET:
                    p._reset_scoring()
                else:
                    features = op[5] if rows is not None else p.featurizer._finish(*op[5])
                    p._complete(op[3], op[4], features, out)
            except Exception as exc:  # noqa: BLE001 - as handle() would raise it: the frame's output goes
                del out.ranks[marks[0]:], out.events[marks[1]:]
                if n not in failed:  # one error per frame
                    errors.append(exc)
                skip = n
        return out, errors

    def ranks_due(self, frame: Frame) -> bool:
        """Whether handling ``frame`` now would most likely publish a ranking.

        A hint for grouping frames (the service hands a group to :meth:`handle_many` at
        once when its last frame will rank, so that ranking waits for no later frame); it
        reads the stream's state as it is, frames still waiting in a group aside, and
        changes nothing. Results never depend on how frames are grouped.
        """
        slot = self.streams.get(frame.stream)
        if slot is None or not abs(frame.t) <= MAX_TIME_S:
            return False
        p = slot.pipeline
        n_rows = p.featurizer._n_rows_at(frame.t)
        return n_rows > 0 and p.scorer._due_after(n_rows)

    def _route(self, n: int, frame: Frame, received_s: float, ops: list[list]) -> None:
        """First pass of :meth:`handle_many` for frame number ``n``: checks and state, queueing into ``ops``."""
        slot = self.streams.get(frame.stream)
        try:
            if not abs(frame.t) <= MAX_TIME_S:
                raise InvalidFrame(f"frame for stream '{frame.stream}' has t = {frame.t!r} s; times beyond "
                                   f"±{MAX_TIME_S:.0f} s (2^32) are refused: float64 cannot resolve the "
                                   "analysis grid there", reason="time_out_of_range")
            joints = self._joints_of(frame)
            if slot is None:
                slot = self._admit(frame, joints, received_s)
            elif joints != slot.pipeline.joints:
                self.counts["rig_changes"] += 1
                ops.append([_FLUSH, n, slot.pipeline, frame.t])
                slot = self._open(frame, joints, received_s, established=slot.established)
            slot.pipeline.check_pose(frame)
            self._check(n, slot, frame, received_s, ops)
        except ProtocolError:
            if slot is not None:
                slot.last_refused_seq = max(slot.last_refused_seq, frame.seq)
            raise
        if not slot.established:
            self._establish(slot, frame)
        step = slot.pipeline._advance(frame)
        if step is not None:
            ops.append([_PUSH, n, slot.pipeline, frame, received_s, step])

    def _joints_of(self, frame: Frame) -> tuple[str, ...]:
        if frame.joints is not None:
            joints = tuple(frame.joints)
        else:
            declared = self.skeletons.get(frame.skeleton or "")
            if declared is None:
                raise InvalidFrame(f"frame for stream '{frame.stream}' names skeleton '{frame.skeleton}', "
                                   "which was never declared (control command declare_skeleton)",
                                   reason="unknown_skeleton")
            joints = declared
        if len(joints) != frame.positions.shape[0]:
            raise InvalidFrame(f"frame for stream '{frame.stream}' has {frame.positions.shape[0]} positions "
                               f"for {len(joints)} joints", reason="bad_shape")
        return joints

    def _admit(self, frame: Frame, joints: tuple[str, ...], now_s: float) -> _StreamSlot:
        """Open a new stream under the admission policy (see :meth:`_establish`).

        At most ``limits.max_streams`` established streams, and beside them at most twice
        as many candidates (streams with fewer than ``streams.establish_frames`` accepted
        frames). A new id beyond that takes the place of a candidate that is either still at
        its first frame or silent for more than CANDIDATE_GRACE_S (the one with the fewest
        frames, then the longest silent): a one-frame id of a flood never sends again, a
        real performer does within a frame period, so a flood cannot lock it out, and real
        streams starting together do not evict each other.
        """
        limit = self.config.limits.max_streams
        n_established = sum(s.established for s in self.streams.values())
        if n_established >= limit:
            raise LimitExceeded(
                f"stream '{frame.stream}' would be established stream {n_established + 1}; "
                f"the limit is {limit} (limits.max_streams)", reason="too_many_streams")
        weakest = None
        if len(self.streams) - n_established >= CANDIDATES_PER_STREAM * limit:
            evictable = [(slot.n_frames, slot.last_seen_s, s) for s, slot in self.streams.items()
                         if not slot.established and (slot.n_frames <= 1 or now_s - slot.last_seen_s > CANDIDATE_GRACE_S)]
            if not evictable:
                raise LimitExceeded(
                    f"stream '{frame.stream}' finds {CANDIDATES_PER_STREAM * limit} new streams not yet "
                    f"established (2 x limits.max_streams), each sending", reason="too_many_streams")
            weakest = min(evictable)[2]
        slot = self._open(frame, joints, now_s)
        if weakest is not None:
            del self.streams[weakest]
            self.counts["candidates_evicted"] += 1
        return slot

    def _establish(self, slot: _StreamSlot, frame: Frame) -> None:
        """Count an accepted frame of a candidate; the last one needed establishes it (or is refused)."""
        if slot.n_frames < self.config.streams.establish_frames:
            return
        limit = self.config.limits.max_streams
        if sum(s.established for s in self.streams.values()) >= limit:
            del self.streams[frame.stream]  # pipeline work queued for it is harmless: it is detached
            raise LimitExceeded(f"stream '{frame.stream}' would be established stream {limit + 1}; the limit "
                                f"is {limit} (limits.max_streams)", reason="too_many_streams")
        slot.established = True

    def _open(self, frame: Frame, joints: tuple[str, ...], now_s: float, established: bool = False) -> _StreamSlot:
        try:
            mapping = self._mappings.get(joints)
            if mapping is None:
                # Mapping names is most of a new stream's cost: once per distinct rig, so a
                # flood of new ids with one rig costs little more than their decoding.
                if len(self._mappings) >= 256:
                    self._mappings.clear()
                mapping = self._mappings[joints] = rigs.map_joints(
                    joints, overrides=self.config.build.joint_map or None, path=f"stream '{frame.stream}'")
            pipeline = StreamPipeline(frame.stream, self.engine, self.params, joints, frame.up,
                                      self.config.build.joint_map, event_ids=self._event_ids, mapping=mapping)
        except RigError as exc:
            raise InvalidFrame(str(exc), reason="rig_unmapped") from exc
        slot = _StreamSlot(pipeline=pipeline, last_seen_s=now_s, tokens=self._burst(), established=established)
        self.streams[frame.stream] = slot
        self.counts["streams_opened"] += 1
        log.info("stream '%s' opened: %d joints, rig %s", frame.stream, len(joints), pipeline.mapping.scheme)
        return slot

    def _burst(self) -> float:
        return max(10.0, self.config.streams.max_frame_rate_hz * 0.5)

    def _check(self, n: int, slot: _StreamSlot, frame: Frame, received_s: float, ops: list[list]) -> None:
        """The per-stream rules (rate limit, sequence, time, rate changes) for frame ``n``."""
        p = slot.pipeline
        # Token bucket per stream: a flooding sender loses its own excess frames only.
        rate = self.config.streams.max_frame_rate_hz
        slot.tokens = min(self._burst(), slot.tokens + (received_s - slot.last_seen_s) * rate)
        slot.last_seen_s = received_s
        if slot.tokens < 1.0:
            raise LimitExceeded(f"stream '{frame.stream}' sends faster than {rate:g} frames/s "
                                "(streams.max_frame_rate_hz)", reason="rate_limited")
        slot.tokens -= 1.0
        restart = None  # the counter of a restart this frame causes
        gap = 0
        if p.last_seq is not None and p.last_t is not None:
            if frame.seq == p.last_seq:
                raise InvalidFrame(f"stream '{frame.stream}' repeated seq {frame.seq}", reason="duplicate_seq")
            stepped_back = frame.t < p.last_t - CLOCK_STEP_S
            if frame.seq < p.last_seq:
                # A sender that restarted counts from 0 again, or its clock jumped back.
                if frame.seq == 0 or stepped_back or self._renumbered(slot, frame):
                    restart = "stream_restarts"
                else:
                    raise InvalidFrame(f"stream '{frame.stream}' seq {frame.seq} arrived after {p.last_seq}",
                                       reason="out_of_order")
            elif stepped_back or (frame.t <= p.last_t and slot.n_time_refusals + 1 >= MAX_TIME_REFUSALS):
                # seq goes on but the clock went back: waiting for it to catch up would
                # freeze the stream for as long as it stepped.
                restart = "clock_steps"
            elif frame.t - p.last_t > self.config.streams.idle_timeout_s:
                # A jump longer than the idle timeout: the window holds another performance.
                restart = "time_jumps"
            else:
                # Relative to the last accepted frame, less the frames that arrived and
                # were refused: only what never arrived, and only once (counted below,
                # when this frame is accepted).
                gap = frame.seq - max(p.last_seq, slot.last_refused_seq) - 1
        if restart is not None:
            self.counts[restart] += 1
            self._queue_reset(n, p, p.last_t if p.last_t is not None else frame.t, ops)
            p.last_seq = p.last_t = None
            slot.dt_ema_s = None
            slot.last_refused_seq = -1
        elif p.last_t is not None:
            dt = frame.t - p.last_t
            if dt <= 0:
                slot.n_time_refusals += 1
                raise InvalidFrame(f"stream '{frame.stream}' time {frame.t} is not after {p.last_t}",
                                   reason="time_not_increasing")
            self._watch_rate(n, slot, frame, dt, ops)
        if gap > MAX_SEQ_GAP:
            self.counts["seq_jumps"] += 1
        elif gap > 0:
            self.counts["frames_lost"] += gap
        slot.n_time_refusals = 0
        slot.n_order_refusals, slot.last_order_refusal = 0, None
        p.last_seq, p.last_t = frame.seq, frame.t
        slot.n_frames += 1

    @staticmethod
    def _renumbered(slot: _StreamSlot, frame: Frame) -> bool:
        """Whether this out-of-order frame is the MAX_ORDER_REFUSALS-th in a row of a renumbered sender.

        A sender that restarts from a seq above 0 (its first frames lost on a fresh PUB, or
        counting from 1) while its clock goes on would otherwise be refused until its seq
        passes the old one: minutes at 120 Hz. Frames whose seq and t rise among themselves
        are a new sequence; after MAX_ORDER_REFUSALS of them in a row the stream restarts.
        """
        last = slot.last_order_refusal
        if last is not None and frame.seq > last[0] and frame.t > last[1]:
            slot.n_order_refusals += 1
        else:
            slot.n_order_refusals = 1
        slot.last_order_refusal = (frame.seq, frame.t)
        return slot.n_order_refusals >= MAX_ORDER_REFUSALS

    @staticmethod
    def _queue_reset(n: int, p: StreamPipeline, t_s: float, ops: list[list]) -> None:
        """End the match at ``t_s`` and forget the motion: ``p.flush(t_s); p.reset()``, queued.

        The featurizer resets now (the frames after this one are resampled in the first
        pass); the match flush and the window and matcher resets wait for the frames
        queued before them.
        """
        ops.append([_FLUSH, n, p, t_s])
        p.featurizer.reset()
        ops.append([_RESET, n, p])

    def _watch_rate(self, n: int, slot: _StreamSlot, frame: Frame, dt: float, ops: list[list]) -> None:
        """Reset a stream whose frame rate changes for good (a new source on the same id)."""
        if slot.dt_ema_s is None:
            slot.dt_ema_s = dt
            return
        ratio = dt / slot.dt_ema_s
        if 0.6 < ratio < 1.6:
            slot.n_rate_outliers = 0
            slot.dt_ema_s += 0.05 * (dt - slot.dt_ema_s)
            return
        slot.n_rate_outliers += 1
        if slot.n_rate_outliers >= 8:
            self.counts["rate_changes"] += 1
            self._queue_reset(n, slot.pipeline, frame.t, ops)
            slot.dt_ema_s = dt
            slot.n_rate_outliers = 0

    # -- housekeeping ---------------------------------------------------------
    def evict_idle(self, now_s: float) -> list[Event]:
        """Drop streams silent for ``streams.idle_timeout_s``; returns their end events."""
        timeout = self.config.streams.idle_timeout_s
        events: list[Event] = []
        for stream_id in [s for s, slot in self.streams.items() if now_s - slot.last_seen_s > timeout]:
            slot = self.streams.pop(stream_id)
            events.extend(slot.pipeline.flush(slot.pipeline.last_t or 0.0))
            self.counts["streams_evicted"] += 1
            log.info("stream '%s' evicted after %.1f s idle", stream_id, timeout)
        return events

    def close_all(self) -> list[Event]:
        """End every stream (shutdown); returns their end events."""
        events: list[Event] = []
        for slot in self.streams.values():
            events.extend(slot.pipeline.flush(slot.pipeline.last_t or 0.0))
        self.streams.clear()
        return events

    def reset_stream(self, stream_id: str) -> list[Event] | None:
        """Forget a stream (control ``reset_stream``); returns its end events, None if unknown."""
        slot = self.streams.pop(stream_id, None)
        if slot is None:
            return None
        return slot.pipeline.flush(slot.pipeline.last_t or 0.0)

    def swap_engine(self, engine: Engine) -> list[Event]:
        """Use a new index for every stream, at once; returns the end events of matches it ends.

        When the new index assigns the same words (``Engine.same_words``: same analysis rate,
        vocabularies and soft assignment) every stream keeps its window, scored against the
        new index from the next frame on, so rankings go on without a hole; its match goes
        on too when the clips are the same (names and labels), else it ends here. Otherwise
        every stream starts its window again (its match ends; sequence and time rules go on).
        """
        old, self.engine = self.engine, engine
        if not old.same_words(engine):
            return self._rebuild()
        keep_matches = old.clip_names == engine.clip_names and old.clip_labels == engine.clip_labels
        events: list[Event] = []
        for slot in self.streams.values():
            events.extend(slot.pipeline.use_engine(engine, keep_match=keep_matches))
        return events

    def set_params(self, params: LiveParams) -> list[Event]:
        """New live parameters for every stream (windows start again); returns the end events."""
        self.params = params
        return self._rebuild()

    def _rebuild(self) -> list[Event]:
        events: list[Event] = []
        for stream_id, slot in list(self.streams.items()):
            old = slot.pipeline
            events.extend(old.flush(old.last_t or 0.0))
            try:
                slot.pipeline = StreamPipeline(stream_id, self.engine, self.params, old.joints, old.up,
                                               self.config.build.joint_map, event_ids=self._event_ids)
            except RigError:
                del self.streams[stream_id]
                continue
            # The sender's sequence and clock go on: the rules across frames still apply.
            slot.pipeline.last_seq, slot.pipeline.last_t = old.last_seq, old.last_t
        return events

    def describe(self) -> list[dict]:
        """One dict per stream for ``list_streams``."""
        return [{"stream": s, "frames": slot.n_frames, "established": slot.established,
                 "joints": len(slot.pipeline.joints),
                 "rig": slot.pipeline.mapping.scheme, "up": slot.pipeline.up,
                 "last_seq": slot.pipeline.last_seq, "last_t": slot.pipeline.last_t}
                for s, slot in self.streams.items()]
