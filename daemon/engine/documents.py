"""The documents of an index: which frame ranges of which clips are scored as one.

An index scores every whole clip and every overlapping fixed-length segment of a clip
as a document; :func:`make_documents` cuts the clips' lengths into those ranges (whole
clips first, in clip order, then each clip's segments, the tail always covered) and
returns them as a read-only :class:`DocumentTable` of frame indices at the analysis rate.
Counting the documents' motion words, TF-IDF weighting, the stop list and queries live
in ``index.py`` (:class:`~motionwords.daemon.engine.index.MotionIndex` fits on a
:class:`DocumentTable`), the live sliding-window scorer in ``scoring.py``/``window.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DocumentTable", "make_documents", "check_positive"]


@dataclass(frozen=True, slots=True, eq=False)
class DocumentTable:
    """The documents of an index: frame ranges of clips (arrays read-only).

    Attributes
    ----------
    doc_clip : int32 (n_docs,)
        Clip of each document. Documents ``0 .. n_clips-1`` are the whole clips,
        in clip order; segments follow.
    doc_start : int32 (n_docs,)
        First frame of each document within its clip (analysis rate).
    doc_end : int32 (n_docs,)
        One past the last frame (exclusive).
    """

    doc_clip: NDArray[np.int32]
    doc_start: NDArray[np.int32]
    doc_end: NDArray[np.int32]

    @property
    def n_docs(self) -> int:
        return int(self.doc_clip.shape[0])


def make_documents(
    clip_lengths: Sequence[int],
    rate_hz: float,
    segment_window_s: float | None,
    segment_hop_s: float,
) -> DocumentTable:
    """List the documents of an index: every whole clip, then every clip's segments.

    Parameters
    ----------
    clip_lengths : sequence of int, length n_clips
        Frames of each clip at the analysis rate, each >= 1.
    rate_hz : float
        Analysis frame rate, > 0.
    segment_window_s : float or None
        Segment length, seconds (rounded to whole frames, at least one). ``None``
        lists whole clips only.
    segment_hop_s : float
        Step between segment starts, seconds (rounded, at least one frame).

    Returns
    -------
    DocumentTable
        Documents ``0 .. n_clips-1`` are the whole clips. Then, clip by clip, a
        clip longer than the window gets segments of exactly ``window`` frames
        starting every ``hop`` frames; when the last of them stops short of the
        clip end another is added flush with the end, so the tail is covered. A
        clip no longer than the window has no segments (the whole clip stands in).

    Examples
    --------
    >>> table = make_documents([11, 3], rate_hz=1.0, segment_window_s=4, segment_hop_s=3)
    >>> table.doc_clip.tolist(), table.doc_start.tolist(), table.doc_end.tolist()
    ([0, 1, 0, 0, 0, 0], [0, 0, 0, 3, 6, 7], [11, 3, 4, 7, 10, 11])
    """
    lengths = _checked_lengths(clip_lengths)
    check_positive("rate_hz", rate_hz)
    n_clips = lengths.shape[0]
    clip = [np.arange(n_clips)]
    start = [np.zeros(n_clips, dtype=np.int64)]
    end = [lengths]
    if segment_window_s is not None:
        check_positive("segment_window_s", segment_window_s)
        check_positive("segment_hop_s", segment_hop_s)
        window = max(1, round(segment_window_s * rate_hz))
        hop = max(1, round(segment_hop_s * rate_hz))
        for c in np.flatnonzero(lengths > window):
            starts = _segment_starts(int(lengths[c]), window, hop)
            clip.append(np.full(starts.shape[0], c))
            start.append(starts)
            end.append(starts + window)
    table = DocumentTable(
        doc_clip=np.concatenate(clip).astype(np.int32),
        doc_start=np.concatenate(start).astype(np.int32),
        doc_end=np.concatenate(end).astype(np.int32),
    )
    for a in (table.doc_clip, table.doc_start, table.doc_end):
        a.flags.writeable = False
    return table


def _checked_lengths(clip_lengths: Sequence[int]) -> NDArray[np.int64]:
    """The clip lengths as int64 (n_clips,), each >= 1 (ValueError otherwise)."""
    lengths = np.asarray(clip_lengths)
    if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or lengths.shape[0] < 1:
        raise ValueError(
            f"clip_lengths must be a non-empty sequence of ints; got {lengths.dtype} {lengths.shape}"
        )
    if (lengths < 1).any():
        bad = int(np.flatnonzero(lengths < 1)[0])
        raise ValueError(f"clip_lengths[{bad}] = {lengths[bad]}; every clip needs at least one frame")
    return lengths.astype(np.int64)


def _segment_starts(length: int, window: int, hop: int) -> NDArray[np.int64]:
    """First frames of a clip's segments: every ``hop`` frames, plus one flush with the end."""
    starts = np.arange(0, length - window + 1, hop)
    if starts[-1] + window < length:
        starts = np.append(starts, length - window)
    return starts


def check_positive(name: str, value: object) -> None:
    """Raise ValueError unless ``value`` is a finite real number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0; got {value!r}")
