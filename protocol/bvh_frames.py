"""The MOTION block of a BVH file: frame lines of numbers -> float64 (n_frames, n_channels).

One C parse of the whole block when it is well formed (the common case, read at numpy's
text-reader speed); a line-by-line scan that names the first offending line (too few or
too many values, a word that is no number, NaN or inf) when it is not. The header
(``Frames``, ``Frame Time``) and whole files are :mod:`motionwords.protocol.bvh`'s.
"""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.bvh_hierarchy import Skeleton
from motionwords.protocol.errors import BvhError

__all__ = ["parse_frames"]


def parse_frames(body: bytes, first_line: int, n_frames: int, skeleton: Skeleton,
                 path: str | None) -> NDArray[np.float64]:
    """Channel values of the MOTION block ``body`` (frame lines, maybe trailing blanks).

    ``first_line`` is the line number of its first line, ``n_frames`` the declared
    ``Frames``; ``path`` only names the file in errors. Returns float64 (n_frames,
    n_channels), every value finite; raises :class:`BvhError` naming the first bad line.

    Fast path: one C parse of the whole block (:func:`_read_numbers`), accepted when it
    holds ``n_frames * n_channels`` values and all are finite. Otherwise
    :func:`_scan_frames` finds and reports the offending line.
    """
    n_channels = skeleton.n_channels
    flat = _read_numbers(body) if n_frames else None
    # One NaN or inf makes the sum non-finite; a sum that merely overflows sends a
    # valid block down the slow path, which then accepts it.
    if flat is not None and flat.size == n_frames * n_channels and math.isfinite(flat.sum()):
        return flat.reshape(n_frames, n_channels)
    return _scan_frames(body, first_line, n_frames, skeleton, path)


#: The bytes of a block of plain decimal numbers: for these numpy's C text reader
#: (``np.loadtxt``) and ``np.fromstring`` read the same tokens to the same values.
_NUMBER_BYTES = b"0123456789.-+eE \t\r\n"


def _read_numbers(body: bytes) -> NDArray[np.float64] | None:
    """Every number of ``body`` in order (float64, flat), or None when it does not parse.

    ``np.loadtxt`` (numpy >= 1.23 reads text in C) is ~1.6x as fast as
    ``np.fromstring(sep=" ")``; both split on whitespace and round every token correctly,
    so on a block of plain numbers they agree bit for bit. Rows of different lengths,
    NaN/inf words, stray bytes: ``np.fromstring`` as before, which reads across lines.
    """
    if not body.translate(None, _NUMBER_BYTES):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy warns (not raises) on a blank block
            try:
                return np.loadtxt(io.BytesIO(body), dtype=np.float64, comments=None, ndmin=2).reshape(-1)
            except (ValueError, Warning):
                pass
    with warnings.catch_warnings():
        # numpy < 2.x only warns (and returns a prefix) on unparseable text.
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(body, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _scan_frames(body: bytes, first_line: int, n_frames: int, skeleton: Skeleton,
                 path: str | None) -> NDArray[np.float64]:
    """Line-by-line parse (slow path): raises on the first bad line, else the values."""
    n_channels = skeleton.n_channels
    rows: list[NDArray[np.float64]] = []
    last_line = first_line - 1
    for line_no, raw in enumerate(body.split(b"\n"), start=first_line):
        text = raw.decode("utf-8", "replace").strip()
        if not text:
            continue
        if len(rows) == n_frames:
            raise BvhError(f"more frame lines than 'Frames: {n_frames}'", path=path, line=line_no)
        row = _parse_row(text, line_no, path)
        if row.size != n_channels:
            raise BvhError(f"frame {len(rows) + 1} has {row.size} values; the hierarchy declares {n_channels} channels",
                           path=path, line=line_no)
        bad = np.flatnonzero(~np.isfinite(row))
        if bad.size:
            raise BvhError(f"non-finite value {text.split()[bad[0]]!r} in channel "
                           f"{_channel_label(skeleton, int(bad[0]))}", path=path, line=line_no)
        rows.append(row)
        last_line = line_no
    if len(rows) < n_frames:
        raise BvhError(f"MOTION block ends after {len(rows)} frames; 'Frames: {n_frames}' declared (file truncated?)",
                       path=path, line=last_line + 1)
    return np.array(rows, dtype=np.float64).reshape(n_frames, n_channels)


def _parse_row(text: str, line_no: int, path: str | None) -> NDArray[np.float64]:
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            pass
    for token in text.split():
        try:
            np.fromstring(token, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            raise BvhError(f"non-numeric token {token!r} in the MOTION block", path=path, line=line_no) from None
    raise BvhError(f"unparseable frame line {text[:60]!r}", path=path, line=line_no)


def _channel_label(skeleton: Skeleton, column: int) -> str:
    for name, chans in zip(skeleton.names, skeleton.channels):
        if column < len(chans):
            return f"{column + 1} ({name} {chans[column]})"
        column -= len(chans)
    return str(column)  # unreachable for a valid column
