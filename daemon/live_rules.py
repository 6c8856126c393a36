"""One stream's rules across its frames, and the state they keep: :class:`StreamState`.

A frame of a known stream is refused when its sender floods (token bucket,
``streams.max_frame_rate_hz``), repeats a seq, goes back in seq or in time; a sender that
restarted (seq back to 0, a clock stepped back, a renumbering, a long silence) restarts the
stream; a frame rate that changes for good (a new source on the same id) resets it; seq
gaps are counted as frames lost. Which stream a frame belongs to, and opening one, is the
stream table's.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from motionwords.daemon.config import StreamsConfig
from motionwords.daemon.streams import StreamPipeline
from motionwords.protocol.errors import InvalidFrame, LimitExceeded
from motionwords.protocol.messages import Frame

__all__ = ["StreamState", "burst_tokens", "CLOCK_STEP_S", "MAX_TIME_REFUSALS", "MAX_ORDER_REFUSALS", "MAX_SEQ_GAP"]

#: A stream whose clock goes back by more than this (while its seq rises or falls) restarts.
CLOCK_STEP_S = 0.5
#: Consecutive frames refused as time_not_increasing (seq rising) after which the stream
#: restarts at the next such frame: a clock stepped back by less than CLOCK_STEP_S.
MAX_TIME_REFUSALS = 8
#: Consecutive frames refused as out_of_order, their seq and t rising among themselves,
#: after which the stream restarts at the next such frame (a renumbered sender).
MAX_ORDER_REFUSALS = 8
#: A seq jump larger than this is a sender's renumbering, counted in seq_jumps, not lost frames.
MAX_SEQ_GAP = 2**20


def burst_tokens(rules: StreamsConfig) -> float:
    """The token bucket's size: frames a stream may send at once."""
    return max(10.0, rules.max_frame_rate_hz * 0.5)


@dataclass(slots=True)
class StreamState:
    """One stream as the table keeps it: its pipeline and every rule's state across frames.

    The one home of a stream's sequence, clock and rate state (``last_seq``, ``last_t``,
    ``dt_ema_s``...): a rebuilt pipeline (new parameters, a new index) keeps them.
    :meth:`accept` applies the rules to a frame.
    """

    pipeline: StreamPipeline
    last_seen_s: float
    #: seq and t of the last accepted frame; None before the first (or after a restart).
    last_seq: int | None = None
    last_t: float | None = None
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

    def refused(self, seq: int) -> None:
        """Note a refused frame's seq: it arrived, so it is never counted as lost."""
        self.last_refused_seq = max(self.last_refused_seq, seq)

    def accept(self, frame: Frame, received_s: float, rules: StreamsConfig, counts: Counter[str]) -> float | None:
        """Apply the rules to a frame of this stream arriving at ``received_s``; count what they notice.

        Raises the refusal (``LimitExceeded`` rate_limited, ``InvalidFrame`` duplicate_seq,
        out_of_order, time_not_increasing) with the state moved as a refusal moves it.
        Otherwise the frame is accepted: ``counts`` gets its restarts, rate changes and
        sequence gaps, and the return value is the stream time at which the stream's motion
        must be reset (its match ended there) before this frame, or None.
        """
        self._take_token(frame, received_s, rules)
        restart, gap = self._sequence(frame, rules)
        reset_t = None
        if restart is not None:
            counts[restart] += 1
            reset_t = self.last_t if self.last_t is not None else frame.t
            self.last_seq = self.last_t = None
            self.dt_ema_s = None
            self.last_refused_seq = -1
        elif self.last_t is not None:
            dt = frame.t - self.last_t
            if dt <= 0:
                self.n_time_refusals += 1
                raise InvalidFrame(f"stream '{frame.stream}' time {frame.t} is not after {self.last_t}",
                                   reason="time_not_increasing")
            if self._rate_changed(dt):
                counts["rate_changes"] += 1
                reset_t = frame.t
        if gap > MAX_SEQ_GAP:
            counts["seq_jumps"] += 1
        elif gap > 0:
            counts["frames_lost"] += gap
        self.n_time_refusals = 0
        self.n_order_refusals, self.last_order_refusal = 0, None
        self.last_seq, self.last_t = frame.seq, frame.t
        self.n_frames += 1
        return reset_t

    def _take_token(self, frame: Frame, received_s: float, rules: StreamsConfig) -> None:
        """Token bucket per stream: a flooding sender loses its own excess frames only."""
        rate = rules.max_frame_rate_hz
        self.tokens = min(burst_tokens(rules), self.tokens + (received_s - self.last_seen_s) * rate)
        self.last_seen_s = received_s
        if self.tokens < 1.0:
            raise LimitExceeded(f"stream '{frame.stream}' sends faster than {rate:g} frames/s "
                                "(streams.max_frame_rate_hz)", reason="rate_limited")
        self.tokens -= 1.0

    def _sequence(self, frame: Frame, rules: StreamsConfig) -> tuple[str | None, int]:
        """The counter of the restart this frame causes (or None) and the frames lost before it."""
        restart = None
        gap = 0
        if self.last_seq is not None and self.last_t is not None:
            if frame.seq == self.last_seq:
                raise InvalidFrame(f"stream '{frame.stream}' repeated seq {frame.seq}", reason="duplicate_seq")
            stepped_back = frame.t < self.last_t - CLOCK_STEP_S
            if frame.seq < self.last_seq:
                # A sender that restarted counts from 0 again, or its clock jumped back.
                if frame.seq == 0 or stepped_back or self._renumbered(frame):
                    restart = "stream_restarts"
                else:
                    raise InvalidFrame(f"stream '{frame.stream}' seq {frame.seq} arrived after {self.last_seq}",
                                       reason="out_of_order")
            elif stepped_back or (frame.t <= self.last_t and self.n_time_refusals + 1 >= MAX_TIME_REFUSALS):
                # seq goes on but the clock went back: waiting for it to catch up would
                # freeze the stream for as long as it stepped.
                restart = "clock_steps"
            elif frame.t - self.last_t > rules.idle_timeout_s:
                # A jump longer than the idle timeout: the window holds another performance.
                restart = "time_jumps"
            else:
                # Relative to the last accepted frame, less the frames that arrived and
                # were refused: only what never arrived, and only once (counted below,
                # when this frame is accepted).
                gap = frame.seq - max(self.last_seq, self.last_refused_seq) - 1
        return restart, gap

    def _renumbered(self, frame: Frame) -> bool:
        """Whether this out-of-order frame is the MAX_ORDER_REFUSALS-th in a row of a renumbered sender.

        A sender that restarts from a seq above 0 (its first frames lost on a fresh PUB, or
        counting from 1) while its clock goes on would otherwise be refused until its seq
        passes the old one: minutes at 120 Hz. Frames whose seq and t rise among themselves
        are a new sequence; after MAX_ORDER_REFUSALS of them in a row the stream restarts.
        """
        last = self.last_order_refusal
        if last is not None and frame.seq > last[0] and frame.t > last[1]:
            self.n_order_refusals += 1
        else:
            self.n_order_refusals = 1
        self.last_order_refusal = (frame.seq, frame.t)
        return self.n_order_refusals >= MAX_ORDER_REFUSALS


    def _rate_changed(self, dt: float) -> bool:
        """Whether the frame rate changed for good (a new source on the same id): the stream then resets."""
        if self.dt_ema_s is None:
            self.dt_ema_s = dt
            return False
        ratio = dt / self.dt_ema_s
        if 0.6 < ratio < 1.6:
            self.n_rate_outliers = 0
            self.dt_ema_s += 0.05 * (dt - self.dt_ema_s)
            return False
        self.n_rate_outliers += 1
        if self.n_rate_outliers < 8:
            return False
        self.dt_ema_s = dt
        self.n_rate_outliers = 0
        return True
