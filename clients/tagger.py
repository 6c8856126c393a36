"""``motionwords tag``: replay recordings and write a tag timeline, one row per detected occurrence.

Two modes with one result. By default the recording's frames go, in process, through the very
same :class:`~motionwords.daemon.stream_table.StreamTable` the daemon runs (no sockets, as fast as
the machine allows). With ``--daemon`` they are replayed to a running daemon over ZeroMQ and its
``event/<stream>`` messages are collected. Either way a timeline row is a start event and its end:
``recording, start_s, end_s, label, clip, peak_score``. Event times are decision times, so each
row is shifted back by half the window (the window's centre is what it recognised), clipped to
the recording; both modes apply the same rule. A recording that cannot be tagged (not valid
BVH, a FIFO, a missing path, an empty folder) is reported on stderr, one line naming it, and
skipped: the others are tagged and the timeline written all the same, and the exit status is
then 1 (0 when every recording was tagged). The timeline file is written atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from motionwords.clients.schedule import Source, load_sources
from motionwords.protocol.errors import MotionwordsError
from motionwords.protocol.messages import Event, Frame, Rank

__all__ = ["Tag", "timeline_from_events", "stream_in_process", "tag_in_process", "tag_via_daemon", "format_tags",
           "add_arguments", "main"]


@dataclass(frozen=True, slots=True)
class Tag:
    """One detected occurrence in a recording (times in seconds of the recording)."""

    recording: str
    start_s: float
    end_s: float
    label: str | None
    clip: str
    peak_score: float


def timeline_from_events(recording: str, events: Sequence[Event], *, window_s: float,
                         duration_s: float) -> list[Tag]:
    """Pair start/end events by id into tags; a start without an end ends at ``duration_s``."""
    starts: dict[int, Event] = {}
    tags: list[Tag] = []
    shift = window_s / 2.0

    def clip_time(t: float) -> float:
        return round(min(max(t - shift, 0.0), duration_s), 4)

    for e in events:
        if e.kind == "start":
            starts[e.event_id] = e
        elif e.kind == "end" and e.event_id in starts:
            s = starts.pop(e.event_id)
            tags.append(Tag(recording, clip_time(s.t), clip_time(e.t), e.label, e.name, round(e.score, 4)))
    for s in starts.values():
        tags.append(Tag(recording, clip_time(s.t), round(duration_s, 4), s.label, s.name, round(s.score, 4)))
    return sorted(tags, key=lambda g: (g.start_s, g.end_s))


def _frames(source: Source, stream: str):
    for i in range(source.n_frames):
        yield Frame(stream=stream, seq=i, t=source.start_s + i * source.frame_time_s,
                    positions=source.positions[i], joints=source.joints, units=source.units)


def stream_in_process(source: Source, engine, config) -> tuple[list[Rank], list[Event]]:
    """Feed one recording through the daemon's streaming engine, in this process.

    Returns every ranking and event the stream produced, the end events of its final reset
    included. Parameters as in :func:`tag_in_process`.
    """
    from motionwords.daemon.stream_table import StreamTable

    table = StreamTable(engine, config)
    ranks: list[Rank] = []
    events: list[Event] = []
    for frame in _frames(source, source.stream):
        # Arrival clock = stream time: the replay is as fast as we can go, but the per-stream
        # rate limit and idle rules must see the recording's own pace, as the daemon would.
        out = table.handle(frame, received_s=frame.t)
        ranks.extend(out.ranks)
        events.extend(out.events)
    events.extend(table.reset_stream(source.stream) or [])
    return ranks, events


def tag_in_process(source: Source, engine, config) -> tuple[list[Tag], int]:
    """Tag one recording with the daemon's streaming engine, in this process.

    Parameters
    ----------
    source : Source
        The recording (see :func:`motionwords.clients.schedule.load_sources`).
    engine : motionwords.daemon.streams.Engine
        The loaded index (``Engine.load(path)``), shared across recordings.
    config : motionwords.daemon.config.Config
        Window, match and stream settings, as the daemon would use them.

    Returns
    -------
    tags, n_ranks
        The timeline and how many rankings the stream produced along the way.
    """
    ranks, events = stream_in_process(source, engine, config)
    return timeline_from_events(_recording_name(source), events, window_s=config.window.window_s,
                                duration_s=source.start_s + source.duration_s), len(ranks)


def tag_via_daemon(source: Source, *, frames: str, results: str, control: str, speed: float = 4.0,
                   timeout_s: float = 10.0) -> tuple[list[Tag], int]:
    """Tag one recording through a running daemon (ZeroMQ); same result as :func:`tag_in_process`."""
    import zmq

    from motionwords.clients.control import request
    from motionwords.clients.replay import Replayer
    from motionwords.protocol import wire
    from motionwords.protocol.messages import Rank

    stream = f"tag-{os.getpid()}-{source.stream}"
    params = request(control, "get_params", timeout_ms=2000)
    if not params.ok:
        raise MotionwordsError(f"tag: the daemon on {control} refused get_params: {params.error}")
    window_s = float(params.result["window_s"])
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    events: list[Event] = []
    n_ranks = 0
    try:
        for endpoint in results.split(","):  # several daemons' results (or one proxy)
            sub.connect(endpoint.strip())
        for topic in (b"event/" + stream.encode(), b"rank/" + stream.encode(), wire.STATUS_TOPIC):
            sub.setsockopt(zmq.SUBSCRIBE, topic)
        _wait_for_status(sub, timeout_s)

        def drain(wait_ms: int) -> None:
            nonlocal n_ranks
            while sub.poll(wait_ms):
                msg = wire.decode(sub.recv_multipart())
                if isinstance(msg, Event) and msg.stream == stream:
                    events.append(msg)
                elif isinstance(msg, Rank) and msg.stream == stream:
                    n_ranks += 1
                wait_ms = 0

        renamed = Source(stream=stream, joints=source.joints, positions=source.positions,
                         frame_time_s=source.frame_time_s, start_s=source.start_s, units=source.units,
                         path=source.path)
        stats = Replayer(frames, control=control, context=ctx).run([renamed], speed=speed)
        if stats.n_lost:
            raise MotionwordsError(f"tag: {stats.n_lost} frames of {source.path} could not be sent")
        # Wait until the daemon has taken the last frame, then end the stream: its end events
        # are published before the reset's reply, so they are on their way when it returns.
        last_seq = source.n_frames - 1
        deadline = time.monotonic() + timeout_s
        while True:
            drain(0)
            listed = request(control, "list_streams", timeout_ms=2000).result or []
            if any(s["stream"] == stream and s["last_seq"] == last_seq for s in listed):
                break
            if time.monotonic() > deadline:
                raise MotionwordsError(f"tag: the daemon did not take all {source.n_frames} frames of "
                                       f"{source.path} within {timeout_s} s (see its status drops)")
            time.sleep(0.02)
        request(control, "reset_stream", {"stream": stream}, timeout_ms=2000)
        end_deadline = time.monotonic() + timeout_s
        while time.monotonic() < end_deadline:
            drain(100)
            open_ids = {e.event_id for e in events if e.kind == "start"} - {e.event_id for e in events if e.kind == "end"}
            if not open_ids:
                break
    finally:
        sub.close(linger=0)
        ctx.term()
    return timeline_from_events(_recording_name(source), events, window_s=window_s,
                                duration_s=source.start_s + source.duration_s), n_ranks


def _wait_for_status(sub, timeout_s: float) -> None:
    from motionwords.protocol import wire

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sub.poll(200) and sub.recv_multipart()[0] == wire.STATUS_TOPIC:
            return
    raise MotionwordsError("tag: no status message from the daemon's results socket "
                           f"within {timeout_s} s (is it running, is --results right?)")


def _recording_name(source: Source) -> str:
    return source.path or source.stream


def format_tags(tags: Sequence[Tag], fmt: str) -> str:
    """The timeline as CSV (header + one row per tag) or JSON (a list of objects)."""
    if fmt == "json":
        return json.dumps([asdict(t) for t in tags], indent=1) + "\n"
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["recording", "start_s", "end_s", "label", "clip", "peak_score"])
    for t in tags:
        writer.writerow([t.recording, f"{t.start_s:.3f}", f"{t.end_s:.3f}", t.label or "", t.clip,
                         f"{t.peak_score:.4f}"])
    return out.getvalue()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="RECORDING", help="BVH files or folders")
    parser.add_argument("-o", "--output", required=True, metavar="TAGS",
                        help="timeline file (.csv or .json; '-' for stdout)")
    parser.add_argument("--index", metavar="INDEX", help="index directory (in-process mode, required there)")
    parser.add_argument("--format", choices=("csv", "json"), help="default from the output's extension, else csv")
    parser.add_argument("--daemon", action="store_true", help="go through a running daemon instead of in process")
    parser.add_argument("--frames", default="tcp://127.0.0.1:5770", help="daemon frames endpoint (--daemon)")
    parser.add_argument("--results", default="tcp://127.0.0.1:5771",
                        help="daemon results endpoint (--daemon); a comma list subscribes to several daemons")
    parser.add_argument("--control", default="tcp://127.0.0.1:5772", help="daemon control endpoint (--daemon)")
    parser.add_argument("--speed", type=float, default=4.0,
                        help="replay speed through the daemon (--daemon; bounded by its streams.max_frame_rate_hz)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--html", metavar="REPORT.html",
                        help="also write the timeline as one self-contained HTML page (clients/tag_report.py)")
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(parser)  # in-process mode: one task per recording
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (in-process mode: window, match)")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                        help="override one setting (in-process mode)")


def main(args: argparse.Namespace) -> int:
    from motionwords.daemon.progress import Progress

    fmt = args.format or ("json" if str(args.output).endswith(".json") else "csv")
    if not args.daemon and not args.index:
        raise MotionwordsError("tag: in-process mode needs --index INDEX (or use --daemon)")
    config = None
    failures: list[str] = []  # one line per recording that could not be tagged, naming it
    if not args.daemon:
        from motionwords.daemon.config import load_config, parse_overrides
        from motionwords.daemon.streams import Engine

        config = load_config(args.config, parse_overrides(args.overrides))
        Engine.load(args.index)  # refuse a bad index here, before any worker starts
    t0 = time.perf_counter()
    if not args.daemon:
        # One task per recording (tag_in_process), wherever the runner puts it: this process,
        # the process pool or Dask workers (motionwords.daemon.cluster); same tags everywhere.
        from motionwords.daemon.cluster import tag_recordings

        tags, total_s, n_recordings = tag_recordings(args.recordings, args.index, config, scheduler=args.scheduler,
                                                     progress=None if args.quiet else sys.stderr, failures=failures)
    else:
        sources = _load_each(args.recordings, failures)
        n_recordings = len(sources)
        tags = []
        total_s = sum(s.duration_s for s in sources)
        with Progress(len(sources), "recordings", None if args.quiet else sys.stderr) as bar:
            for source in sources:
                found, _ = tag_via_daemon(source, frames=args.frames, results=args.results,
                                          control=args.control, speed=args.speed)
                tags.extend(found)
                bar.advance(note=Path(source.path or source.stream).name)
    elapsed = time.perf_counter() - t0
    text = format_tags(tags, fmt)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        write_text_atomic(args.output, text)
    if getattr(args, "html", None):
        from motionwords.clients import tag_report

        tag_report.write_html(args.html, tags, tag_report.recording_durations(args.recordings))
    for failure in failures:
        print(f"motionwords tag: skipped {failure}", file=sys.stderr)
    speedup = total_s / elapsed if elapsed > 0 else float("inf")
    print(f"tag: {n_recordings} recording(s), {total_s:.1f} s of motion in {elapsed:.2f} s "
          f"({speedup:.0f}x real time), {len(tags)} occurrence(s)"
          + (f", {len(failures)} skipped" if failures else "")
          + ("" if args.output == "-" else f" -> {args.output}"), file=sys.stderr)
    # Exit 1 when any named recording could not be tagged; the others' tags are written anyway.
    return 1 if failures else 0


def _load_each(recordings: Sequence[str], failures: list[str]) -> list[Source]:
    """Every recording that loads (stream ids as ``load_sources`` gives them); the rest into ``failures``."""
    from motionwords.clients.schedule import stream_ids
    from motionwords.protocol.bvh import scan_bvh_paths

    files, problems = scan_bvh_paths(recordings)
    failures.extend(str(p) for p in problems)
    sources: list[Source] = []
    for path, stream in zip(files, stream_ids(files, None)):
        try:
            sources.extend(load_sources([path], stream=stream))
        except MotionwordsError as exc:
            message = " ".join(str(exc).split())
            failures.append(message if message.startswith(str(path)) else f"{path}: {message}")
    return sources


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically: a temporary file beside it, fsync, ``os.replace``.

    On any failure (disk full, read-only folder) the temporary file is removed, an existing
    file at ``path`` is left as it was, and the ``OSError`` propagates.
    """
    target = os.fspath(path)
    tmp = f"{target}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
