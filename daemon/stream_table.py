"""The table of live streams: routing decoded frames and the rules across streams.

:class:`StreamTable` is the single entry point for decoded frames: it looks a frame's
stream up (opening it on its first valid frame, under the admission rules of SPEC 7.4:
candidates first, established after a few frames, within ``limits.max_streams``), resolves
its joints (declared skeletons), applies the per-stream rules (rate limit, sequence and
time order, restarts, rate and rig changes, idle eviction) in one record per stream
(:class:`StreamState`) and counts what it noticed, then hands the frame to the stream's
pipeline. :meth:`StreamTable.handle_many` does a group of frames in two passes: the rules
and the resampling here, frame by frame; the rest batched across the group's streams
(``live_batch.run_work``), with the very outputs one frame at a time gives. Nothing here opens a
socket: the service loop feeds it and publishes what it returns, and the offline tagger
feeds the very same table frame by frame.
"""

from __future__ import annotations

import itertools
import logging
from collections import Counter
from collections.abc import Iterable

from motionwords.daemon.config import Config
from motionwords.daemon.live_batch import CompleteWork, FlushWork, ResetWork, Work, run_work
from motionwords.daemon.live_rules import StreamState, burst_tokens
from motionwords.daemon.live_skeletons import skeletons
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.streams import LiveParams, Outputs, StreamPipeline
from motionwords.protocol import rigs
from motionwords.protocol.errors import InvalidFrame, LimitExceeded, ProtocolError, RigError
from motionwords.protocol.messages import Event, Frame, Skeleton

__all__ = ["StreamTable", "StreamState", "DROP_REASONS", "COUNTS", "MAX_TIME_S"]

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
#: A candidate stream (not yet established) silent for longer than this may make room
#: for a new id (see StreamTable._admit), seconds.
CANDIDATE_GRACE_S = 0.5
#: Candidate streams kept beside the established ones, per ``limits.max_streams``.
CANDIDATES_PER_STREAM = 2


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
        self.streams: dict[str, StreamState] = {}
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

        Same state, outputs (in the same order) and refusals as :meth:`handle` on each in
        turn. Two passes: every frame's checks, rig map and resampling in arrival order,
        queueing its work (match flushes, resets, steps); then the queue, batched across
        the group's streams (``live_batch.run_work``: feature rows, words and the due
        windows' top clips each in one batch, whose fixed numpy cost is paid once a group;
        windows, ranks and events in frame order).

        Returns
        -------
        out : Outputs
        errors : list of Exception
            What :meth:`handle` would have raised for each frame it refused (ProtocolError)
            or failed on (anything else, a bug), one per such frame; they produce no output.
        """
        work: list[Work] = []
        errors: list[Exception] = []
        failed: set[int] = set()
        for n, (frame, received_s) in enumerate(frames):
            try:
                self._route(n, frame, received_s, work)
            except Exception as exc:  # noqa: BLE001 - handed back per frame, as handle() raises it
                errors.append(exc)
                failed.add(n)
        out, run_errors = run_work(work, failed)
        errors.extend(run_errors)
        return out, errors

    def take_skeletons(self, streams: Iterable[str]) -> tuple[list[Skeleton], list[Exception]]:
        """The newest grid pose of each of ``streams`` (each once) since the last call, as Skeletons.

        ``StreamPipeline.take_skeleton`` of each, made together (``live_skeletons.skeletons``);
        the errors of the poses that failed, each costing only its own skeleton.
        """
        poses = []
        for stream in dict.fromkeys(streams):
            slot = self.streams.get(stream)
            pose = slot.pipeline.take_pose() if slot is not None else None
            if pose is not None:
                poses.append(pose)
        return skeletons(poses)

    def ranks_due(self, frame: Frame) -> bool:
        """Whether handling ``frame`` now would most likely publish a ranking.

        A hint for grouping (the service hands a group over once its last frame will rank,
        so a ranking waits for no later frame): reads the stream's state as it is, frames
        waiting in a group aside; changes nothing. Results never depend on the grouping.
        """
        slot = self.streams.get(frame.stream)
        return slot is not None and abs(frame.t) <= MAX_TIME_S and slot.pipeline.ranks_due(frame.t)

    def _route(self, n: int, frame: Frame, received_s: float, work: list[Work]) -> None:
        """First pass of :meth:`handle_many` for frame number ``n``: checks and state, queueing into ``work``."""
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
                old = slot
                try:
                    slot = self._open(frame, joints, received_s, established=old.established)
                except ProtocolError:
                    # The new rig is refused and the stream goes on with the old one: its match
                    # ends at its last accepted frame, so its clock stays the stream's (a later
                    # frame between the two times is accepted and must not go back in time).
                    work.append(FlushWork(n, old.pipeline, frame.t if old.last_t is None else old.last_t))
                    raise
                work.append(FlushWork(n, old.pipeline, frame.t))
            slot.pipeline.check_pose(frame)
            self._check(n, slot, frame, received_s, work)
        except ProtocolError:
            if slot is not None:
                slot.refused(frame.seq)
            raise
        if not slot.established:
            self._establish(slot, frame)
        step = slot.pipeline.advance(frame, received_s)
        if step is not None:
            work.append(CompleteWork(n, step))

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
            # A frame carrying its joints had this checked when decoded (Frame); a declared
            # skeleton's names are known only here.
            if len(joints) != frame.positions.shape[0]:
                raise InvalidFrame(f"frame for stream '{frame.stream}' has {frame.positions.shape[0]} positions "
                                   f"for {len(joints)} joints", reason="bad_shape")
        return joints

    def _admit(self, frame: Frame, joints: tuple[str, ...], now_s: float) -> StreamState:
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
                         if not slot.established
                         and (slot.n_frames <= 1 or now_s - slot.last_seen_s > CANDIDATE_GRACE_S)]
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

    def _establish(self, slot: StreamState, frame: Frame) -> None:
        """Count an accepted frame of a candidate; the last one needed establishes it (or is refused)."""
        if slot.n_frames < self.config.streams.establish_frames:
            return
        limit = self.config.limits.max_streams
        if sum(s.established for s in self.streams.values()) >= limit:
            del self.streams[frame.stream]  # pipeline work queued for it is harmless: it is detached
            raise LimitExceeded(f"stream '{frame.stream}' would be established stream {limit + 1}; the limit "
                                f"is {limit} (limits.max_streams)", reason="too_many_streams")
        slot.established = True

    def _open(self, frame: Frame, joints: tuple[str, ...], now_s: float, established: bool = False) -> StreamState:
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
        slot = StreamState(pipeline=pipeline, last_seen_s=now_s, tokens=burst_tokens(self.config.streams),
                           established=established)
        self.streams[frame.stream] = slot
        self.counts["streams_opened"] += 1
        log.info("stream '%s' opened: %d joints, rig %s", frame.stream, len(joints), pipeline.mapping.scheme)
        return slot

    def _check(self, n: int, slot: StreamState, frame: Frame, received_s: float, work: list[Work]) -> None:
        """The per-stream rules for frame ``n`` (:meth:`StreamState.accept`); queues the resets they ask for."""
        reset_t = slot.accept(frame, received_s, self.config.streams, self.counts)
        if reset_t is not None:
            self._queue_reset(n, slot.pipeline, reset_t, work)

    @staticmethod
    def _queue_reset(n: int, p: StreamPipeline, t_s: float, work: list[Work]) -> None:
        """End the match at ``t_s`` and forget the motion: ``p.flush(t_s); p.reset()``, queued.

        The grid restarts now (the frames after this one are resampled in the first
        pass); the match flush and the window and matcher resets wait for the steps
        queued before them.
        """
        work.append(FlushWork(n, p, t_s))
        p.reset_grid()
        work.append(ResetWork(n, p))

    # -- housekeeping ---------------------------------------------------------
    def evict_idle(self, now_s: float) -> list[Event]:
        """Drop streams silent for ``streams.idle_timeout_s``; returns their end events."""
        timeout = self.config.streams.idle_timeout_s
        events: list[Event] = []
        for stream_id in [s for s, slot in self.streams.items() if now_s - slot.last_seen_s > timeout]:
            slot = self.streams.pop(stream_id)
            events.extend(slot.pipeline.flush(slot.last_t or 0.0))
            self.counts["streams_evicted"] += 1
            log.info("stream '%s' evicted after %.1f s idle", stream_id, timeout)
        return events

    def close_all(self) -> list[Event]:
        """End every stream (shutdown); returns their end events."""
        events: list[Event] = []
        for slot in self.streams.values():
            events.extend(slot.pipeline.flush(slot.last_t or 0.0))
        self.streams.clear()
        return events

    def reset_stream(self, stream_id: str) -> list[Event] | None:
        """Forget a stream (control ``reset_stream``); returns its end events, None if unknown."""
        slot = self.streams.pop(stream_id, None)
        if slot is None:
            return None
        return slot.pipeline.flush(slot.last_t or 0.0)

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
            events.extend(slot.pipeline.use_engine(engine, keep_match=keep_matches, t_s=slot.last_t or 0.0))
        return events

    def set_params(self, params: LiveParams) -> list[Event]:
        """New live parameters for every stream (windows start again); returns the end events."""
        self.params = params
        return self._rebuild()

    def _rebuild(self) -> list[Event]:
        events: list[Event] = []
        for stream_id, slot in list(self.streams.items()):
            old = slot.pipeline
            events.extend(old.flush(slot.last_t or 0.0))
            try:
                slot.pipeline = StreamPipeline(stream_id, self.engine, self.params, old.joints, old.up,
                                               self.config.build.joint_map, event_ids=self._event_ids)
            except RigError:
                del self.streams[stream_id]
        # The sender's sequence and clock go on (kept in the StreamState): the rules across frames still apply.
        return events

    def describe(self) -> list[dict]:
        """One dict per stream for ``list_streams``."""
        return [{"stream": s, "frames": slot.n_frames, "established": slot.established,
                 "joints": len(slot.pipeline.joints),
                 "rig": slot.pipeline.mapping.scheme, "up": slot.pipeline.up,
                 "last_seq": slot.last_seq, "last_t": slot.last_t}
                for s, slot in self.streams.items()]
