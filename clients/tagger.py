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
then 1 (0 when every recording was tagged). The timeline file is written atomically. The
timeline itself (:class:`Tag`, the pairing rule, CSV/JSON) is ``clients/timeline.py``'s, re-exported here.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from motionwords.clients import command
from motionwords.clients.schedule import Source, load_sources
from motionwords.clients.timeline import Tag, format_tags, timeline_from_events, write_text_atomic
from motionwords.protocol.errors import MotionwordsError, UsageError
from motionwords.protocol.messages import Event, Frame, Rank

if TYPE_CHECKING:
    from motionwords.daemon.config import Config

__all__ = ["Tag", "timeline_from_events", "stream_in_process", "tag_in_process", "tag_via_daemon", "format_tags",
           "write_text_atomic", "add_arguments", "run", "main"]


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
    engine : motionwords.daemon.loaded_index.Engine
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
    """Tag one recording through a running daemon (ZeroMQ); same result as :func:`tag_in_process`.

    The recording is replayed as a stream of its own (``tag-<pid>-<stream>``); once the daemon
    has taken its last frame the stream is reset, so every open match ends with an event.

    Raises
    ------
    MotionwordsError
        No daemon answers on ``control``, no status message arrives on ``results`` within
        ``timeout_s``, or the daemon did not take every frame in time.
    """
    import zmq

    from motionwords.clients.control import request
    from motionwords.clients.replay import Replayer

    stream = f"tag-{os.getpid()}-{source.stream}"
    params = request(control, "get_params", timeout_ms=2000)
    if not params.ok:
        raise MotionwordsError(f"the daemon on {control} refused get_params: {params.error}")
    window_s = float(params.result["window_s"])
    ctx = zmq.Context()
    collector = _StreamEvents(ctx, results, stream)
    try:
        collector.wait_for_status(timeout_s)
        renamed = Source(stream=stream, joints=source.joints, positions=source.positions,
                         frame_time_s=source.frame_time_s, start_s=source.start_s, units=source.units,
                         path=source.path)
        stats = Replayer(frames, control=control, context=ctx).run([renamed], speed=speed)
        if stats.n_lost:
            raise MotionwordsError(f"{stats.n_lost} frames of {source.path} could not be sent")
        # Wait until the daemon has taken the last frame, then end the stream: its end events
        # are published before the reset's reply, so they are on their way when it returns.
        _wait_taken(control, stream, source, collector, timeout_s)
        request(control, "reset_stream", {"stream": stream}, timeout_ms=2000)
        collector.wait_ended(timeout_s)
    finally:
        collector.close()
        ctx.term()
    return timeline_from_events(_recording_name(source), collector.events, window_s=window_s,
                                duration_s=source.start_s + source.duration_s), collector.n_ranks


class _StreamEvents:
    """A SUB on the daemon's results (one endpoint or a comma list) for one stream's events and rankings."""

    def __init__(self, context, results: str, stream: str) -> None:
        import zmq

        from motionwords.protocol import wire

        self.stream = stream
        self.events: list[Event] = []
        self.n_ranks = 0
        self.sub = context.socket(zmq.SUB)
        self.sub.setsockopt(zmq.LINGER, 0)
        try:
            for endpoint in results.split(","):  # several daemons' results (or one proxy)
                self.sub.connect(endpoint.strip())
            for topic in (b"event/" + stream.encode(), b"rank/" + stream.encode(), wire.STATUS_TOPIC):
                self.sub.setsockopt(zmq.SUBSCRIBE, topic)
        except BaseException:
            self.sub.close(linger=0)
            raise
        self.results = results

    def wait_for_status(self, timeout_s: float) -> None:
        """Return once a status message arrives (the subscription is live); raise after ``timeout_s``."""
        from motionwords.protocol import wire

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.sub.poll(200) and self.sub.recv_multipart()[0] == wire.STATUS_TOPIC:
                return
        raise MotionwordsError(f"no status message from the daemon's results socket {self.results} "
                               f"within {timeout_s} s (is it running, is --results right?)")

    def drain(self, wait_ms: int) -> None:
        """Take every queued message, waiting up to ``wait_ms`` for the first."""
        from motionwords.protocol import wire

        while self.sub.poll(wait_ms):
            msg = wire.decode(self.sub.recv_multipart())
            if isinstance(msg, Event) and msg.stream == self.stream:
                self.events.append(msg)
            elif isinstance(msg, Rank) and msg.stream == self.stream:
                self.n_ranks += 1
            wait_ms = 0

    def wait_ended(self, timeout_s: float) -> None:
        """Drain until every start has its end, or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.drain(100)
            ended = {e.event_id for e in self.events if e.kind == "end"}
            if not {e.event_id for e in self.events if e.kind == "start"} - ended:
                return

    def close(self) -> None:
        self.sub.close(linger=0)


def _wait_taken(control: str, stream: str, source: Source, collector: _StreamEvents, timeout_s: float) -> None:
    """Poll ``list_streams`` (draining the results meanwhile) until the daemon holds the last frame."""
    from motionwords.clients.control import request

    last_seq = source.n_frames - 1
    deadline = time.monotonic() + timeout_s
    while True:
        collector.drain(0)
        listed = request(control, "list_streams", timeout_ms=2000).result or []
        if any(s["stream"] == stream and s["last_seq"] == last_seq for s in listed):
            return
        if time.monotonic() > deadline:
            raise MotionwordsError(f"the daemon did not take all {source.n_frames} frames of "
                                   f"{source.path} within {timeout_s} s (see its status drops)")
        time.sleep(0.02)


def _recording_name(source: Source) -> str:
    return source.path or source.stream


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="RECORDING", help="BVH files or folders")
    parser.add_argument("-o", "--output", required=True, metavar="TAGS",
                        help="timeline file (.csv or .json; '-' for stdout)")
    parser.add_argument("--index", metavar="INDEX", help="index directory (in-process mode, required there)")
    parser.add_argument("--format", choices=("csv", "json"), help="default from the output's extension, else csv")
    parser.add_argument("--daemon", action="store_true", help="go through a running daemon instead of in process")
    parser.add_argument("--frames", type=command.zmq_endpoints, default="tcp://127.0.0.1:5770", metavar="ENDPOINT",
                        help="daemon frames endpoint (--daemon; default tcp://127.0.0.1:5770)")
    parser.add_argument("--results", type=command.zmq_endpoints, default="tcp://127.0.0.1:5771", metavar="ENDPOINT",
                        help="daemon results endpoint (--daemon; default tcp://127.0.0.1:5771); a comma list "
                        "subscribes to several daemons")
    parser.add_argument("--control", type=command.zmq_endpoints, default="tcp://127.0.0.1:5772", metavar="ENDPOINT",
                        help="daemon control endpoint (--daemon; default tcp://127.0.0.1:5772)")
    parser.add_argument("--speed", type=command.number_in(lo=0.0, lo_open=True), default=4.0, metavar="F",
                        help="replay speed through the daemon (--daemon; default 4, bounded by its "
                        "streams.max_frame_rate_hz)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--html", metavar="REPORT.html",
                        help="also write the timeline as one self-contained HTML page (clients/tag_report.py)")
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(parser)  # in-process mode: one task per recording
    from motionwords.daemon.cli import add_config_arguments

    add_config_arguments(parser, config_help="TOML configuration (in-process mode: window, match)",
                         set_help="override one setting (in-process mode), e.g. --set match.enter=0.5")


def main(argv: list[str] | None = None) -> int:
    """``motionwords tag`` on its own; exit 0 (every recording tagged), 1 (one could not be, or the
    index or daemon failed) or 2 (usage)."""
    return command.run_main("motionwords tag", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Tag every recording and write the timeline; 1 when a recording had to be skipped."""
    fmt = args.format or ("json" if str(args.output).endswith(".json") else "csv")
    config = _check_run(args)
    failures: list[str] = []  # one line per recording that could not be tagged, naming it
    t0 = time.perf_counter()
    if args.daemon:
        tags, total_s, n_recordings = _tag_via_daemon_all(args, failures)
    else:
        # One task per recording (tag_in_process), wherever the runner puts it: this process,
        # the process pool or Dask workers (motionwords.daemon.cluster); same tags everywhere.
        from motionwords.daemon.cluster import tag_recordings

        tags, total_s, n_recordings = tag_recordings(args.recordings, args.index, config,
                                                     scheduler=args.scheduler,
                                                     progress=None if args.quiet else sys.stderr, failures=failures)
    elapsed = time.perf_counter() - t0
    text = format_tags(tags, fmt)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        try:
            write_text_atomic(args.output, text)
        except OSError as exc:  # the disk refused: name the timeline, not its temporary file
            raise MotionwordsError(f"cannot write the timeline {args.output}: {exc.strerror or exc}; "
                                   "an existing file there is unchanged") from exc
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


def _check_run(args: argparse.Namespace) -> Config | None:
    """What can be refused before any recording is read: the mode's flags, the output folders, the
    configuration and the index. Returns the configuration (in-process mode) or None (``--daemon``)."""
    if not args.daemon and not args.index:
        raise UsageError("in-process mode needs --index INDEX (or use --daemon)")
    for out, flag in ((args.output, "-o"), (getattr(args, "html", None), "--html")):
        folder = Path(out).parent if out and out != "-" else None
        if folder is not None and not folder.is_dir():  # found now, not after the tagging
            raise MotionwordsError(f"cannot write {flag} {out}: the folder {folder} does not exist")
    if args.daemon:
        return None
    from motionwords.daemon.cli import load_cli_config, require_index_dir
    from motionwords.daemon.loaded_index import Engine

    config = load_cli_config(args)
    Engine.load(require_index_dir(args.index))  # refuse a bad index here, before any worker starts
    return config


def _tag_via_daemon_all(args: argparse.Namespace, failures: list[str]) -> tuple[list[Tag], float, int]:
    """``--daemon``: every recording that loads through the daemon; the tags, seconds of motion, recordings."""
    from motionwords.daemon.progress import Progress

    sources = _load_each(args.recordings, failures)
    tags: list[Tag] = []
    with Progress(len(sources), "recordings", None if args.quiet else sys.stderr) as bar:
        for source in sources:
            found, _ = tag_via_daemon(source, frames=args.frames, results=args.results,
                                      control=args.control, speed=args.speed)
            tags.extend(found)
            bar.advance(note=Path(source.path or source.stream).name)
    return tags, sum(s.duration_s for s in sources), len(sources)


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
