"""BVH files: text <-> :class:`Skeleton` + channel values.

This module reads and writes the BioVision Hierarchy format (0 to 6 channels per joint,
any rotation order per joint, position channels in any order, End Sites, LF/CRLF/CR
line ends, tabs) and finds BVH files under folders. The HIERARCHY section's parser and
:class:`Skeleton` live in :mod:`motionwords.protocol.bvh_hierarchy` (importable from here
too), the MOTION block's numbers in :mod:`motionwords.protocol.bvh_frames`, world joint
positions in :mod:`motionwords.protocol.kinematics`, joint *names* (rig mapping, up axis)
in :mod:`motionwords.protocol.rigs`.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from motionwords.protocol.bvh_frames import parse_frames
from motionwords.protocol.bvh_hierarchy import CHANNEL_NAMES, Skeleton, parse_hierarchy
from motionwords.protocol.errors import BvhError
from motionwords.protocol.safe_files import open_regular, scan_paths

__all__ = ["CHANNEL_NAMES", "Skeleton", "Motion", "parse_bvh", "parse_bvh_bytes", "read_bvh", "format_bvh",
           "write_bvh", "find_bvh_files", "scan_bvh_paths", "MIN_FRAME_TIME_S", "MAX_FRAME_TIME_S", "MAX_DURATION_S",
           "MAX_BVH_BYTES"]

#: ``Frame Time`` accepted, seconds: 1 MHz to 1 frame a second covers every capture system;
#: anything else is a broken or hostile file, and a huge frame time would make the resampled
#: length (duration x analysis rate) explode.
MIN_FRAME_TIME_S = 1e-6
MAX_FRAME_TIME_S = 1.0
#: Longest recording accepted, ``Frames x Frame Time`` in seconds (6 hours): checked on the
#: header, before the MOTION block is read, so a declared length costs nothing.
MAX_DURATION_S = 6 * 3600.0
#: Largest BVH file read, bytes (2 GiB: 6 hours at 120 Hz of a 100-channel rig is ~1.5 GB).
MAX_BVH_BYTES = 2 << 30

_WHITESPACE = b" \t\r\n\x0b\x0c"


@dataclass(frozen=True, slots=True, eq=False)
class Motion:
    """A whole BVH file: hierarchy plus MOTION block.

    Attributes
    ----------
    skeleton : Skeleton
    frame_time_s : float
        Seconds per frame (``Frame Time``).
    values : float64 (n_frames, n_channels)
        Channel values in file order; rotations in degrees, positions in file units.
    path : str or None
        Where the text came from, for error messages.
    """

    skeleton: Skeleton
    frame_time_s: float
    values: np.ndarray
    path: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])


# --------------------------------------------------------------------------- reading


def read_bvh(path: str | os.PathLike[str]) -> Motion:
    """Read the BVH file at ``path``; see :func:`parse_bvh`.

    Raises
    ------
    BvhError
        The file cannot be opened, is not a regular file (a FIFO, a device), is larger than
        :data:`MAX_BVH_BYTES`, or is not valid BVH (names the path and line).
    """
    path = os.fspath(path)
    try:
        with open_regular(path, MAX_BVH_BYTES) as fh:
            data = fh.read(_HEAD_BYTES)
            if len(data) == _HEAD_BYTES:
                # Parse the header from the first block, then read the MOTION block
                # straight into its own buffer: saves copying it out of the whole file.
                head = _complete_header(data, path)
                if head is not None:
                    fh.seek(head.body_at)
                    return _motion(head, fh.read(), path)
                data += fh.read()
    except OSError as exc:
        raise BvhError(f"cannot read the file ({exc.strerror or exc})", path=path) from exc
    head = _parse_header(data, path)
    return _motion(head, data[head.body_at :], path)


def parse_bvh(text: str, path: str | None = None) -> Motion:
    """Parse BVH ``text`` into a :class:`Motion`.

    Parameters
    ----------
    text : str
        The whole file. LF, CRLF or CR line ends; spaces or tabs; blank lines anywhere.
    path : str, optional
        Where ``text`` came from; only used in error messages and ``Motion.path``.

    Returns
    -------
    Motion
        ``values`` is float64 (n_frames, n_channels), every value finite.

    Raises
    ------
    BvhError
        Malformed hierarchy (missing brace, unknown or repeated channel, bad OFFSET),
        bad ``Frames``/``Frame Time`` (``Frame Time`` must lie in [:data:`MIN_FRAME_TIME_S`,
        :data:`MAX_FRAME_TIME_S`] and ``Frames x Frame Time`` be at most
        :data:`MAX_DURATION_S`), or a MOTION
        block that does not hold ``Frames`` lines of ``n_channels`` finite numbers.
        ``err.line`` is the 1-based line number of the first offence. Frame lines are
        checked one by one only when the block as a whole fails (wrong total count,
        a non-number, NaN/inf), so two lines whose wrong counts cancel out pass.

    Examples
    --------
    >>> m = parse_bvh("HIERARCHY\\nROOT a\\n{\\nOFFSET 0 0 0\\nCHANNELS 1 Yrotation\\n}\\n"
    ...               "MOTION\\nFrames: 2\\nFrame Time: .5\\n10\\n20\\n")
    >>> m.values.ravel().tolist(), m.frame_time_s
    ([10.0, 20.0], 0.5)
    """
    return parse_bvh_bytes(text.encode("utf-8", "replace"), path)


def parse_bvh_bytes(data: bytes, path: str | None = None) -> Motion:
    """:func:`parse_bvh` of the UTF-8 text ``data``, without decoding it first.

    ``parse_bvh(text)`` is ``parse_bvh_bytes(text.encode("utf-8", "replace"))``; for bytes
    already in memory (an ASCII file, as BVH files are) this skips the decode and encode of
    the whole file. Same results and errors; names are read as UTF-8 (bad bytes replaced).

    >>> parse_bvh_bytes(b"HIERARCHY\\nROOT a\\n{\\nOFFSET 0 0 0\\nCHANNELS 1 Yrotation\\n}\\n"
    ...                 b"MOTION\\nFrames: 1\\nFrame Time: .5\\n10\\n").values.tolist()
    [[10.0]]
    """
    head = _parse_header(data, path)
    return _motion(head, data[head.body_at :], path)


#: First read of :func:`read_bvh`; larger hierarchies fall back to reading the whole file.
_HEAD_BYTES = 1 << 16


class _Header(NamedTuple):
    skeleton: Skeleton
    n_frames: int
    frame_time_s: float
    body_at: int  # byte offset of the first frame line
    first_line: int  # its line number


def _complete_header(data: bytes, path: str) -> _Header | None:
    """The header if the prefix ``data`` holds all of it (through Frame Time's newline)."""
    if b"\n" not in data:
        return None
    try:
        head = _parse_header(data, path)
    except BvhError:
        return None  # maybe only cut short; the caller parses the whole file
    return head if head.body_at <= len(data) else None


def _parse_header(data: bytes, path: str | None) -> _Header:
    """HIERARCHY, MOTION, Frames and Frame Time of a BVH file (or of a prefix of it)."""
    if b"\n" not in data and b"\r" in data:  # classic Mac line ends
        data = data.replace(b"\r", b"\n")
    motion_at = _find_motion_keyword(data)
    header = (data if motion_at < 0 else data[:motion_at]).decode("utf-8", "replace")
    try:
        skeleton = parse_hierarchy(header, motion_at >= 0)
    except BvhError as exc:  # raised without a path: the cache is shared by all files
        raise BvhError(str(exc), path=path, line=exc.line) from None
    line_no = header.count("\n") + 1  # line of the MOTION keyword
    if motion_at < 0:
        raise BvhError("no MOTION section after the hierarchy (file truncated?)", path=path, line=line_no)

    rest, pos, line_no = _next_line(data, motion_at + len(b"MOTION"), line_no, skip_blank=False)
    if rest.strip():
        raise BvhError(f"unexpected text {rest.strip()!r} after MOTION", path=path, line=line_no)
    n_frames, pos, line_no = _header_value(data, pos, line_no, path, "Frames", int)
    if n_frames < 0:
        raise BvhError(f"Frames must be >= 0, got {n_frames}", path=path, line=line_no)
    frame_time_s, pos, line_no = _header_value(data, pos, line_no, path, "Frame Time", float)
    if not (np.isfinite(frame_time_s) and frame_time_s > 0.0):
        raise BvhError(f"Frame Time must be a finite number of seconds > 0, got {frame_time_s!r}",
                       path=path, line=line_no)
    if not MIN_FRAME_TIME_S <= frame_time_s <= MAX_FRAME_TIME_S:
        raise BvhError(f"Frame Time must lie in [{MIN_FRAME_TIME_S:g}, {MAX_FRAME_TIME_S:g}] s "
                       f"(1 to 1,000,000 frames a second), got {frame_time_s!r}", path=path, line=line_no)
    if n_frames * frame_time_s > MAX_DURATION_S:
        raise BvhError(f"Frames x Frame Time is {n_frames * frame_time_s:.6g} s; recordings of at most "
                       f"{MAX_DURATION_S:g} s are read", path=path, line=line_no)
    return _Header(skeleton, n_frames, frame_time_s, pos, line_no + 1)


def _motion(head: _Header, body: bytes, path: str | None) -> Motion:
    if b"\n" not in body and b"\r" in body:
        body = body.replace(b"\r", b"\n")
    values = parse_frames(body, head.first_line, head.n_frames, head.skeleton, path)
    return Motion(skeleton=head.skeleton, frame_time_s=head.frame_time_s, values=values, path=path)


def _find_motion_keyword(data: bytes) -> int:
    """Byte offset of the ``MOTION`` keyword (first word of its line), or -1."""
    at = data.find(b"MOTION")
    while at >= 0:
        line_start = data.rfind(b"\n", 0, at) + 1
        after = data[at + 6 : at + 7]
        if not data[line_start:at].strip() and (not after or after in _WHITESPACE):
            return at
        at = data.find(b"MOTION", at + 6)
    return -1


def _next_line(data: bytes, pos: int, line_no: int, skip_blank: bool) -> tuple[str, int, int]:
    """Text of the line holding byte ``pos``, start of the next line, its line number.

    With ``skip_blank``, whitespace-only lines are passed over and ``line_no`` of the
    returned line is returned instead (the caller's line counter stays exact).
    """
    while True:
        nl = data.find(b"\n", pos)
        stop = len(data) if nl < 0 else nl
        text = data[pos:stop].decode("utf-8", "replace")
        if not skip_blank or text.strip() or nl < 0:
            return text, stop + 1, line_no
        pos, line_no = stop + 1, line_no + 1


def _header_value(data: bytes, pos: int, line_no: int, path: str | None, key: str, kind: type) -> tuple:
    text, pos, line_no = _next_line(data, pos, line_no + 1, skip_blank=True)
    name, colon, value = text.partition(":")
    if not colon or " ".join(name.split()).lower() != key.lower():
        raise BvhError(f"expected '{key}: <number>' after MOTION, got {text.strip()!r}", path=path, line=line_no)
    try:
        return kind(value.strip()), pos, line_no
    except ValueError:
        raise BvhError(f"{key} must be a{'n integer' if kind is int else ' number'}, got {value.strip()!r}",
                       path=path, line=line_no) from None


# --------------------------------------------------------------------------- writing


def format_bvh(motion: Motion) -> str:
    """Return the BVH text of ``motion`` (tabs for indentation, LF line ends).

    ``Frame Time`` is written with ``repr`` so it reads back bit-identical; values use
    ``%.6f``, so they round-trip exactly when already rounded to 6 decimals.
    """
    sk = motion.skeleton
    children: dict[int, list[int]] = {j: [] for j in range(sk.n_joints)}
    for j in range(1, sk.n_joints):
        children[int(sk.parents[j])].append(j)
    ends: dict[int, list[tuple[float, float, float]]] = {}
    for parent, offset in sk.end_sites:
        ends.setdefault(int(parent), []).append(offset)

    out = io.StringIO()
    out.write("HIERARCHY\n")

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if j == 0 else "JOINT"
        ox, oy, oz = (float(v) for v in sk.offsets[j])
        out.write(f"{pad}{kind} {sk.names[j]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {ox:.6f} {oy:.6f} {oz:.6f}\n")
        if sk.channels[j]:
            out.write(f"{pad}\tCHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}\n")
        for c in children[j]:
            emit(c, depth + 1)
        for ex, ey, ez in ends.get(j, []):
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {ex:.6f} {ey:.6f} {ez:.6f}\n{pad}\t}}\n")
        out.write(f"{pad}}}\n")

    emit(0, 0)
    out.write(f"MOTION\nFrames: {motion.n_frames}\nFrame Time: {float(motion.frame_time_s)!r}\n")
    np.savetxt(out, np.asarray(motion.values, dtype=np.float64), fmt="%.6f", delimiter=" ")
    return out.getvalue()


def write_bvh(path: str | os.PathLike[str], motion: Motion) -> None:
    """Write ``motion`` as a BVH file at ``path`` (atomically: temp file, then rename).

    On any failure (disk full, read-only directory) the temporary file is removed and the
    ``OSError`` propagates; an existing file at ``path`` is left as it was.
    """
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", encoding="ascii", newline="\n") as fh:
            fh.write(format_bvh(motion))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def find_bvh_files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Files named directly, plus every ``*.bvh`` (any case) under named directories, sorted.

    Raises
    ------
    BvhError
        The first problem :func:`scan_bvh_paths` finds among the named paths (one that
        does not exist or is neither a regular file nor a directory, a directory with no
        BVH file); ``*.bvh`` entries inside a directory that are not regular files are
        passed over.
    """
    files, problems = scan_bvh_paths(paths, report_entries=False)
    if problems:
        raise problems[0]
    return files


def scan_bvh_paths(paths: Sequence[str | os.PathLike[str]], *,
                   report_entries: bool = True) -> tuple[list[Path], list[BvhError]]:
    """Like :func:`find_bvh_files`, but every problem is returned (as a BvhError naming its path).

    See :func:`motionwords.protocol.safe_files.scan_paths` for what counts as a problem;
    callers report them and go on with the files (``build``, ``tag``) or stop at the first
    (:func:`find_bvh_files`).
    """
    files, problems = scan_paths(paths, ".bvh", report_entries=report_entries)
    return files, [BvhError(reason, path=path) for path, reason in problems]
