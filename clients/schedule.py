"""Replay schedules, pure: BVH files -> :class:`Source` streams -> time-ordered frames to send.

This module holds the part of ``motionwords replay`` that opens no socket and reads no
clock: :func:`load_sources` reads files (or folders) into one :class:`Source` per
performer (world positions by forward kinematics, a stream id, a units guess), and
:func:`frame_schedule` merges them into one schedule of ``ScheduledFrame(due_s, frame)``
with seq, stream time, drops and jitter decided here from a seed. Waiting for due times
and sending over ZeroMQ or OSC live in :mod:`motionwords.clients.replay`. Only
``motionwords.protocol`` is imported (never the daemon, nor a socket), so the tagger and
the tests load sources exactly as the live replay does.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.bvh import find_bvh_files, read_bvh
from motionwords.protocol.errors import MotionwordsError
from motionwords.protocol.fields import is_printable
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame

__all__ = ["Source", "ScheduledFrame", "FrameSchedule", "stream_ids", "guess_units", "load_sources",
           "frame_schedule"]

_RANDOM_BLOCK = 1024  # random numbers drawn per source at a time (drop, jitter)


@dataclass(frozen=True, slots=True, eq=False)
class Source:
    """One performer: the frames of one BVH file, from ``start_s`` on.

    Attributes
    ----------
    stream : str
        Stream id (topic ``frame/<stream>``).
    joints : tuple of str, length n_joints
        Joint names in file order.
    positions : float32 (n_frames, n_joints, 3), read-only
        World positions from forward kinematics, file units and axes.
    frame_time_s : float
        Seconds per frame, > 0.
    start_s : float
        Stream time of ``positions[0]`` (its time in the file), seconds.
    units : str
        Sent as ``Frame.units``: a guess (:func:`guess_units`) or ``"unknown"``.
    path : str or None
        The file, for messages.
    """

    stream: str
    joints: tuple[str, ...]
    positions: NDArray[np.float32]
    frame_time_s: float
    start_s: float = 0.0
    units: str = "unknown"
    path: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames * self.frame_time_s


class ScheduledFrame(NamedTuple):
    """A frame and when to send it: ``due_s`` seconds after the replay starts (wall clock)."""

    due_s: float
    frame: Frame

# --------------------------------------------------------------------------- sources


def stream_ids(paths: Sequence[str | Path], stream: str | None = None) -> list[str]:
    """Stream id of each file: its stem; or ``stream`` for one file, ``stream-1, stream-2...`` for several.

    Stems that repeat (same name in two folders) get ``-2``, ``-3``... so every id is unique.

    >>> stream_ids(["a/walk.bvh", "b/walk.bvh", "run.bvh"])
    ['walk', 'walk-2', 'run']
    >>> stream_ids(["a.bvh", "b.bvh"], stream="stage")
    ['stage-1', 'stage-2']
    """
    if stream is not None:
        if not stream or not is_printable(stream):  # the protocol's rule (SPEC 2)
            raise MotionwordsError(f"stream id must be non-empty and printable, got {stream!r}")
        return [stream] if len(paths) == 1 else [f"{stream}-{i}" for i in range(1, len(paths) + 1)]
    ids: list[str] = []
    for p in paths:
        base = Path(p).stem
        sid, k = base, 1
        while sid in ids:
            k += 1
            sid = f"{base}-{k}"
        ids.append(sid)
    return ids


def guess_units(positions: NDArray[np.floating]) -> str:
    """``"m"``, ``"cm"`` or ``"mm"`` when the first pose's largest extent is a human height, else ``"unknown"``.

    The extent (max - min over joints, on the largest axis) of an upright or T-posed body is
    0.8-2.5 m; anything outside the three bands (CMU's 1/0.45-inch files measure ~23) is left
    to the daemon's own guess.

    >>> guess_units(np.array([[[0, 0, 0], [0, 1.6, 0]]]))
    'm'
    >>> guess_units(np.array([[[0, 0, 0], [0, 23.0, 0]]]))
    'unknown'
    """
    first = np.asarray(positions, dtype=np.float64)[0]
    extent = float((first.max(axis=0) - first.min(axis=0)).max())
    for units, scale in (("m", 1.0), ("cm", 100.0), ("mm", 1000.0)):
        if 0.8 * scale <= extent <= 2.5 * scale:
            return units
    return "unknown"


def load_sources(paths: Sequence[str | Path], stream: str | None = None, start_s: float = 0.0,
                 units: str = "auto") -> list[Source]:
    """Read BVH files (or folders of them) into replay sources, one per file.

    Parameters
    ----------
    paths : sequence of path
        Files and/or directories (searched recursively for ``*.bvh``).
    stream : str, optional
        Stream id (one file) or id prefix (several); default each file's stem. See :func:`stream_ids`.
    start_s : float
        Skip the first ``start_s`` seconds of every file (rounded to a frame); ``--loop``
        replays from there.
    units : str
        ``"auto"`` (:func:`guess_units`), or a value of ``Frame.units`` sent as is.

    Returns
    -------
    list of Source

    Raises
    ------
    BvhError
        A file is missing or not valid BVH.
    MotionwordsError
        ``start_s`` is negative or past the end of a file, or a bad stream id.
    """
    if not (math.isfinite(start_s) and start_s >= 0.0):
        raise MotionwordsError(f"start_s must be a finite number >= 0, got {start_s!r}")
    files = find_bvh_files(paths)
    sources = []
    for path, sid in zip(files, stream_ids(files, stream)):
        motion = read_bvh(path)
        positions = forward_kinematics(motion)
        ft = float(motion.frame_time_s)
        first = int(round(start_s / ft))
        if first >= motion.n_frames:
            raise MotionwordsError(f"start_s={start_s} is past the end of {path} "
                                   f"({motion.n_frames} frames, {motion.n_frames * ft:.2f} s)")
        positions = positions[first:]
        positions.flags.writeable = False  # Frames then share rows instead of copying them
        sources.append(Source(stream=sid, joints=motion.skeleton.names, positions=positions, frame_time_s=ft,
                              start_s=first * ft, units=guess_units(positions) if units == "auto" else units,
                              path=str(path)))
    return sources


# --------------------------------------------------------------------------- schedule


class FrameSchedule:
    """Iterable of :class:`ScheduledFrame` built by :func:`frame_schedule`; counts as it goes.

    Attributes
    ----------
    n_yielded, n_dropped : int
        Frames yielded so far, and frames left out by ``drop`` so far.
    """

    def __init__(self, sources: Sequence[Source], speed: float, loop: bool, duration_s: float | None,
                 drop: float, jitter_ms: float, seed: int | None) -> None:
        self.sources = list(sources)
        self.speed, self.loop, self.duration_s = speed, loop, duration_s
        self.drop, self.jitter_s = drop, jitter_ms / 1000.0
        self.seed = seed
        self.n_yielded = 0
        self.n_dropped = 0

    def __iter__(self) -> Iterator[ScheduledFrame]:
        n = len(self.sources)
        draws = [_draws(np.random.default_rng(s)) for s in np.random.SeedSequence(self.seed).spawn(n)]
        last_due = [0.0] * n
        heap: list[tuple[float, int, int]] = []  # (due_s, source, k): ties go to the earlier source

        def push(i: int, k: int) -> None:
            """Queue the first frame >= k of source i that is in range and not dropped."""
            src = self.sources[i]
            while (self.loop or k < src.n_frames) and (self.duration_s is None
                                                       or k * src.frame_time_s < self.duration_s):
                u_drop, u_jitter = next(draws[i])
                if u_drop < self.drop:
                    self.n_dropped += 1
                    k += 1
                    continue
                # A delay never reorders one stream: TCP and ZeroMQ keep each sender's order.
                due = max(k * src.frame_time_s / self.speed + u_jitter * self.jitter_s, last_due[i])
                last_due[i] = due
                heapq.heappush(heap, (due, i, k))
                return

        for i in range(n):
            push(i, 0)
        while heap:
            due, i, k = heapq.heappop(heap)
            push(i, k + 1)
            src = self.sources[i]
            frame = Frame(stream=src.stream, seq=k, t=src.start_s + k * src.frame_time_s,
                          positions=src.positions[k % src.n_frames], joints=src.joints, units=src.units)
            self.n_yielded += 1
            yield ScheduledFrame(due, frame)


def _draws(rng: np.random.Generator) -> Iterator[tuple[float, float]]:
    """Endless (drop, jitter) uniform draws in [0, 1), generated a block at a time."""
    while True:
        yield from rng.random((_RANDOM_BLOCK, 2)).tolist()


def frame_schedule(sources: Sequence[Source], speed: float = 1.0, loop: bool = False,
                   duration_s: float | None = None, drop: float = 0.0, jitter_ms: float = 0.0,
                   seed: int | None = None) -> FrameSchedule:
    """Every source's frames merged into one schedule, in order of due time.

    Frame ``k`` of a source (``k = 0, 1, ...``; it keeps counting across loops) has
    ``seq = k``, ``t = start_s + k * frame_time_s`` (stream time, the sender's clock: it
    never sees jitter) and positions row ``k mod n_frames``. It is due
    ``k * frame_time_s / speed + U(0, jitter_ms)`` seconds after the start, but never
    before the same stream's previous frame. With probability ``drop`` it is left out
    (seq still advances, so the receiver sees a gap). All sources start at due 0.

    Parameters
    ----------
    sources : sequence of Source
    speed : float
        Playback rate, > 0 (2 = twice as fast).
    loop : bool
        Start each source over when it ends (forever, unless ``duration_s``).
    duration_s : float, optional
        Send only frames with ``k * frame_time_s < duration_s`` (stream seconds per source).
    drop : float
        Probability in [0, 1) of leaving a frame out.
    jitter_ms : float
        Largest extra send delay, >= 0, milliseconds.
    seed : int, optional
        Seeds drops and jitter (each source gets its own stream of draws).

    Returns
    -------
    FrameSchedule
        Iterable of ``ScheduledFrame(due_s, frame)``; iterate once.

    Raises
    ------
    MotionwordsError
        A parameter out of range.

    Examples
    --------
    >>> src = Source("a", ("j",), np.zeros((2, 1, 3), np.float32), frame_time_s=0.5)
    >>> [(d, f.seq, f.t) for d, f in frame_schedule([src], speed=2.0, loop=True, duration_s=1.5)]
    [(0.0, 0, 0.0), (0.25, 1, 0.5), (0.5, 2, 1.0)]
    """
    _check_number("speed", speed, 0.0, open_low=True)
    _check_number("drop", drop, 0.0, 1.0, open_high=True)
    _check_number("jitter_ms", jitter_ms, 0.0)
    if duration_s is not None:
        _check_number("duration_s", duration_s, 0.0, open_low=True)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise MotionwordsError(f"seed must be an int >= 0 or None, got {seed!r}")
    for src in sources:
        if src.n_frames == 0:
            raise MotionwordsError(f"source {src.stream!r} ({src.path}) has no frames")
    return FrameSchedule(sources, speed, loop, duration_s, drop, jitter_ms, seed)


def _check_number(name: str, value: float, lo: float, hi: float | None = None, *, open_low: bool = False,
                  open_high: bool = False) -> None:
    ok = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
          and (value > lo if open_low else value >= lo)
          and (hi is None or (value < hi if open_high else value <= hi)))
    if not ok:
        low = f"{'(' if open_low else '['}{lo}"
        high = f"{hi}{')' if open_high else ']'}" if hi is not None else "inf)"
        raise MotionwordsError(f"{name} must be a finite number in {low}, {high}, got {value!r}")
