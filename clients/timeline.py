"""The tag timeline: one :class:`Tag` per detected occurrence, made from match events, and its files.

``timeline_from_events`` pairs a stream's start/end events into tags (shifted back by half the
window: event times are decision times, the window's centre is what was recognised);
``format_tags`` writes them as CSV or JSON and ``write_text_atomic`` puts the file in place.
How the events are produced (in process or through a daemon) is ``tagger.py``'s; the HTML
page of a timeline is ``tag_report.py``'s.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from motionwords.protocol.messages import Event

__all__ = ["Tag", "timeline_from_events", "format_tags", "write_text_atomic", "TIMELINE_COLUMNS"]

#: The columns of a CSV timeline (and the keys of a JSON one), in order.
TIMELINE_COLUMNS = ("recording", "start_s", "end_s", "label", "clip", "peak_score")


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


def format_tags(tags: Sequence[Tag], fmt: str) -> str:
    """The timeline as CSV (header + one row per tag) or JSON (a list of objects)."""
    if fmt == "json":
        return json.dumps([asdict(t) for t in tags], indent=1) + "\n"
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(TIMELINE_COLUMNS)
    for t in tags:
        writer.writerow([t.recording, f"{t.start_s:.3f}", f"{t.end_s:.3f}", t.label or "", t.clip,
                         f"{t.peak_score:.4f}"])
    return out.getvalue()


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
