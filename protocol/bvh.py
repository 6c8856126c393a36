"""BVH files: text <-> :class:`Skeleton` + channel values.

This module reads and writes the BioVision Hierarchy format (0 to 6 channels per joint,
any rotation order per joint, position channels in any order, End Sites, LF/CRLF/CR
line ends, tabs) and finds BVH files under folders. Turning channel values into world
joint positions lives in :mod:`motionwords.protocol.kinematics`. Neither knows anything
about joint *names*: mapping a rig onto motionwords' canonical joints and fixing the up
axis live in :mod:`motionwords.protocol.rigs`.
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import BvhError
from motionwords.protocol.safe_files import open_regular, scan_paths

__all__ = ["Skeleton", "Motion", "parse_bvh", "read_bvh", "format_bvh", "write_bvh", "find_bvh_files",
           "scan_bvh_paths", "MIN_FRAME_TIME_S", "MAX_FRAME_TIME_S", "MAX_DURATION_S", "MAX_BVH_BYTES"]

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

#: Channel names, lower-cased as matched -> the spelling stored in :attr:`Skeleton.channels`.
CHANNEL_NAMES: dict[str, str] = {
    f"{axis}{kind}": f"{axis.upper()}{kind}" for kind in ("position", "rotation") for axis in "xyz"
}
_WHITESPACE = b" \t\r\n\x0b\x0c"


@dataclass(frozen=True, slots=True, eq=False)
class Skeleton:
    """A BVH HIERARCHY.

    Attributes
    ----------
    names : tuple of str, length n_joints
        Joint names in file order (the ROOT first). End Sites are not joints.
    parents : int32 (n_joints,)
        Index of each joint's parent, ``-1`` for the root. ``parents[j] < j``.
    offsets : float64 (n_joints, 3)
        OFFSET of each joint from its parent, in file units.
    channels : tuple of tuple of str, length n_joints
        Each joint's CHANNELS in file order, e.g. ``("Xposition", "Yposition",
        "Zposition", "Zrotation", "Xrotation", "Yrotation")``. 0, 3 or 6 entries.
    end_sites : tuple of (int, (float, float, float))
        ``(parent joint index, offset)`` of every End Site, in file order.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, tuple[float, float, float]], ...] = ()

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)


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
    data = text.encode("utf-8", "replace")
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
        skeleton = _parse_hierarchy(header, motion_at >= 0)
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
    values = _parse_frames(body, head.first_line, head.n_frames, head.skeleton, path)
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


def _parse_frames(body: bytes, first_line: int, n_frames: int, skeleton: Skeleton, path: str | None) -> NDArray[np.float64]:
    """Channel values of the MOTION block ``body`` (frame lines, maybe trailing blanks).

    Fast path: one ``np.fromstring`` over the whole block (newlines are whitespace to
    it), accepted when it parses, holds ``n_frames * n_channels`` values and all are
    finite. Otherwise :func:`_scan_frames` finds and reports the offending line.
    """
    n_channels = skeleton.n_channels
    with warnings.catch_warnings():
        # numpy < 2.x only warns (and returns a prefix) on unparseable text.
        warnings.simplefilter("error", DeprecationWarning)
        try:
            flat = np.fromstring(body, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            flat = None
    # One NaN or inf makes the sum non-finite; a sum that merely overflows sends a
    # valid block down the slow path, which then accepts it.
    if flat is not None and flat.size == n_frames * n_channels and math.isfinite(flat.sum()):
        return flat.reshape(n_frames, n_channels)
    return _scan_frames(body, first_line, n_frames, skeleton, path)


def _scan_frames(body: bytes, first_line: int, n_frames: int, skeleton: Skeleton, path: str | None) -> NDArray[np.float64]:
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
            raise BvhError(f"non-finite value {text.split()[bad[0]]!r} in channel {_channel_label(skeleton, int(bad[0]))}",
                           path=path, line=line_no)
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


@functools.lru_cache(maxsize=32)
def _parse_hierarchy(header: str, has_motion: bool) -> Skeleton:
    """Scan of the HIERARCHY section (everything before ``MOTION``), one statement a step.

    Tokens come from one ``str.split``; a statement (``OFFSET x y z``, ``CHANNELS n
    ...``, ``JOINT name {``) is consumed by slicing, and line numbers are recovered only
    when raising. Cached on the text, since a library is mostly files of one rig (the
    arrays of the shared :class:`Skeleton` are read-only); errors carry no path.
    """
    header = header.removeprefix("\ufeff").replace("{", " { ").replace("}", " } ")
    tokens = header.split()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float] | None] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[list] = []  # [parent, offset or None]
    stack: list[int] = []  # open joints; -1 marks an open End Site
    i = 0

    def fail(message: str, at: int) -> BvhError:
        return BvhError(message, line=_line_of_token(header, at))

    if not tokens or tokens[0].upper() != "HIERARCHY":
        raise fail(f"expected HIERARCHY, got {tokens[0] if tokens else 'an empty file'!r}", 0)
    if len(tokens) < 2 or tokens[1].upper() != "ROOT":
        raise fail(f"expected ROOT after HIERARCHY, got {tokens[1] if len(tokens) > 1 else 'nothing'!r}", 1)
    i = 1
    try:
        while True:
            word = tokens[i]
            kind = _KEYWORDS.get(word) or _KEYWORDS.get(word.upper())
            j = stack[-1] if stack else -2
            if kind == "OFFSET":
                try:
                    xyz = (float(tokens[i + 1]), float(tokens[i + 2]), float(tokens[i + 3]))
                except ValueError:
                    raise fail(f"OFFSET needs 3 numbers, got {' '.join(tokens[i + 1 : i + 4])!r}", i) from None
                if j >= 0 and offsets[j] is not None or j == -1 and end_sites[-1][1] is not None:
                    raise fail("a second OFFSET in the same block", i)
                if j >= 0:
                    offsets[j] = xyz
                else:
                    end_sites[-1][1] = xyz
                i += 4
            elif kind == "CHANNELS" and j >= 0:
                if channels[j]:
                    raise fail(f"joint {names[j]!r} has two CHANNELS lines", i)
                count = tokens[i + 1]
                if not count.isdigit() or int(count) > 6:
                    raise fail(f"CHANNELS count must be an integer 0..6, got {count!r}", i + 1)
                words = tokens[i + 2 : i + 2 + int(count)]
                chans = tuple(_CHANNEL_SPELLING.get(w) or _channel_name(w, names[j], fail, i + 2 + k)
                              for k, w in enumerate(words))
                if len(set(chans)) != len(chans):
                    raise fail(f"a channel is repeated for joint {names[j]!r}: {' '.join(words)}", i)
                if len(chans) < int(count):
                    raise IndexError
                channels[j] = chans
                i += 2 + len(chans)
            elif kind == "JOINT" and j >= 0 or kind == "ROOT" and i == 1:
                start = i = i + 1
                if tokens[i] in ("{", "}"):
                    raise fail(f"{word} has no name", i)
                i += 1  # the first word is the name even if it reads "Root" or "End"
                while tokens[i] != "{":  # more words: a name holding spaces, up to the brace
                    if _KEYWORDS.get(tokens[i].upper()):
                        raise fail(f"expected '{{' after {word} {' '.join(tokens[start:i])}", i)
                    i += 1
                names.append(" ".join(tokens[start:i]))
                parents.append(j if j >= 0 else -1)
                offsets.append(None)
                channels.append(())
                stack.append(len(names) - 1)
                i += 1
            elif kind == "END" and j >= 0:
                if tokens[i + 1].upper() != "SITE" or tokens[i + 2] != "{":
                    raise fail(f"expected 'End Site {{', got {' '.join(tokens[i : i + 3])!r}", i)
                end_sites.append([j, None])
                stack.append(-1)
                i += 3
            elif kind == "}":
                if j >= 0 and offsets[j] is None or j == -1 and end_sites[-1][1] is None:
                    raise fail(f"{'End Site' if j == -1 else 'joint ' + repr(names[j])} has no OFFSET", i)
                stack.pop()
                i += 1
                if not stack:
                    break
            else:
                where = "an End Site" if j == -1 else f"joint {names[j]!r}"
                raise fail(f"unexpected {word!r} inside {where}", i)
    except IndexError:
        where = "the ROOT line" if not stack else "an End Site" if stack[-1] < 0 else f"joint {names[stack[-1]]!r}"
        tail = "before MOTION (missing '}'?)" if has_motion else "and the file has no MOTION section"
        raise fail(f"the hierarchy ends inside {where} {tail}", len(tokens)) from None
    if i < len(tokens):
        raise fail(f"unexpected {tokens[i]!r} after the root joint closed (only one ROOT is supported)", i)
    skeleton = Skeleton(
        names=tuple(names),
        parents=np.asarray(parents, dtype=np.int32),
        offsets=np.asarray(offsets, dtype=np.float64).reshape(len(names), 3),
        channels=tuple(channels),
        end_sites=tuple((parent, offset) for parent, offset in end_sites),
    )
    if not (np.isfinite(skeleton.offsets).all() and np.isfinite([o for _, o in end_sites]).all()):
        at = next(k for k, w in enumerate(tokens) if w.upper() == "OFFSET"
                  and not all(np.isfinite(float(v)) for v in tokens[k + 1 : k + 4]))
        raise fail(f"OFFSET must be finite, got {' '.join(tokens[at + 1 : at + 4])}", at)
    if skeleton.n_channels == 0:
        raise fail("the hierarchy declares no CHANNELS at all", len(tokens))
    skeleton.parents.flags.writeable = False
    skeleton.offsets.flags.writeable = False
    return skeleton


_KEYWORDS = {w: w for w in ("ROOT", "JOINT", "OFFSET", "CHANNELS", "END", "{", "}")} | {"End": "END"}
#: Exact spellings first (the common case), lower-case spellings as the fallback.
_CHANNEL_SPELLING = {v: v for v in CHANNEL_NAMES.values()} | CHANNEL_NAMES


def _channel_name(word: str, joint: str, fail, at: int) -> str:
    name = CHANNEL_NAMES.get(word.lower())
    if name is None:
        raise fail(f"unknown channel {word!r} for joint {joint!r} (expected {', '.join(CHANNEL_NAMES.values())};"
                   " or the CHANNELS count is too large)", at)
    return name


def _line_of_token(header: str, index: int) -> int:
    """1-based line of the ``index``-th token of ``header`` (tokenised as in the scan)."""
    seen = 0
    lines = header.split("\n")
    for line_no, line in enumerate(lines, start=1):
        seen += len(line.split())
        if seen > index:
            return line_no
    return len(lines)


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
