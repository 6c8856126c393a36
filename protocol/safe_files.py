"""Opening files that may come from a stranger: regular files only, size known before reading.

:func:`open_regular` and :func:`read_regular` are how motionwords opens every input file it
did not write itself in this process (BVH recordings, index manifests and arrays). They
never block and never read without a bound:

* ``os.stat`` first, then ``os.open`` with ``O_NONBLOCK`` and ``fstat`` on the descriptor
  (the target could be swapped between the two): only regular files pass. A FIFO would
  make a plain ``open`` wait for a writer forever; ``/dev/zero`` or ``/dev/urandom`` never
  end; a socket or a directory is not data. Symbolic links are followed (deployments link
  index directories and recordings) and the file they reach is checked like any other;
  a looping or dangling link is refused with the system's reason.
* the size from ``fstat`` is compared with the caller's cap before any byte is read, and
  :func:`read_regular` reads at most ``cap + 1`` bytes, so a file that grows while it is
  read is refused too.

Refusals are ``OSError`` with ``errno`` and ``strerror`` set (``EINVAL`` for a file that is
not regular, ``EFBIG`` for one over the cap) and ``filename`` the path, so callers that
already translate ``OSError`` into their own error (``BvhError``, ``IndexFormatError``) need
nothing else. :func:`scan_paths` finds input files under named paths the same way (regular
files only) and returns every problem instead of skipping it silently. Atomic writing lives
with each writer (``store``, ``parse_cache``, ``tagger``).
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

__all__ = ["open_regular", "read_regular", "describe_mode", "scan_paths"]


def describe_mode(mode: int) -> str:
    """A human name for the file type in ``st_mode`` (``"a FIFO"``, ``"a character device"``, ...)."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISREG, "a regular file")):
        if test(mode):
            return name
    return "not a regular file"


def _refuse_mode(path: str, mode: int) -> None:
    if not stat.S_ISREG(mode):
        raise OSError(errno.EINVAL, f"is {describe_mode(mode)}, not a regular file", path)


def _refuse_size(path: str, size: int, max_bytes: int) -> None:
    if size > max_bytes:
        raise OSError(errno.EFBIG, f"is {size} bytes; the limit is {max_bytes} bytes", path)


def open_regular(path: str | os.PathLike[str], max_bytes: int) -> BinaryIO:
    """Open ``path`` for binary reading if it is a regular file of at most ``max_bytes`` bytes.

    Parameters
    ----------
    path : path-like
    max_bytes : int
        Largest size accepted, bytes (checked with ``fstat`` before any read).

    Returns
    -------
    file object
        A buffered binary reader at offset 0; the caller closes it.

    Raises
    ------
    OSError
        The system's own error (missing, permission, a looping link), or ``EINVAL`` when
        the path is not a regular file, ``EFBIG`` when it is larger than ``max_bytes``.
    """
    name = os.fspath(path)
    _refuse_mode(name, os.stat(name).st_mode)  # before open: opening a device can have effects
    fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
                 | getattr(os, "O_BINARY", 0))
    try:
        info = os.fstat(fd)
        _refuse_mode(name, info.st_mode)
        _refuse_size(name, info.st_size, max_bytes)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, refused if over ``max_bytes`` (see :func:`open_regular`).

    Reads at most ``max_bytes + 1`` bytes, whatever the file does meanwhile; asks for the
    size ``fstat`` reported (plus one byte), since a read of ``n`` bytes allocates ``n``
    before it returns.
    """
    name = os.fspath(path)
    with open_regular(name, max_bytes) as fh:
        size = os.fstat(fh.fileno()).st_size
        data = fh.read(min(size, max_bytes) + 1)
        if len(data) > size and len(data) <= max_bytes:  # it grew meanwhile: read on, still bounded
            data += fh.read(max_bytes + 1 - len(data))
    _refuse_size(name, len(data), max_bytes)
    return data


def scan_paths(paths: Sequence[str | os.PathLike[str]], suffix: str, *,
               report_entries: bool = True) -> tuple[list[Path], list[tuple[str, str]]]:
    """Regular files named directly, plus every ``*<suffix>`` (any case) under named directories.

    A path named directly is taken if it is a regular file (symbolic links followed); a
    directory contributes every regular file under it whose name ends in ``suffix``, sorted
    (``Path.rglob``: symbolic links to directories are not followed, so a looping link
    cannot make it walk forever). Each of these is a problem, returned as ``(path, reason)``:
    a name that does not exist, a dangling or looping link, one that is neither a regular
    file nor a directory (a FIFO, a device), a directory holding no such file, and (only
    with ``report_entries``) an entry inside a directory that has the suffix but is not a
    regular file (without it such entries are passed over silently).

    Returns
    -------
    files, problems
    """
    out: list[Path] = []
    problems: list[tuple[str, str]] = []
    for p in map(Path, paths):
        kind = _file_kind(p)
        if kind == "directory":
            found: list[Path] = []
            for f in sorted(p.rglob("*")):
                if f.suffix.lower() != suffix:
                    continue
                entry = _file_kind(f)
                if entry == "regular":
                    found.append(f)
                elif entry != "directory" and report_entries:  # a folder named x.bvh holds no data
                    problems.append((str(f), f"skipped: {entry}"))
            if not found:
                problems.append((str(p), f"directory holds no {suffix} file (searched recursively)"))
            out.extend(found)
        elif kind == "regular":
            out.append(p)
        else:
            problems.append((str(p), kind))
    return out, problems


def _file_kind(p: Path) -> str:
    """``"regular"``, ``"directory"``, or why the path is neither (following links)."""
    try:
        mode = os.stat(p).st_mode
    except OSError as exc:
        if exc.errno == errno.ENOENT and p.is_symlink():
            return "dangling symbolic link"
        return (exc.strerror or str(exc)).lower()
    if stat.S_ISDIR(mode):
        return "directory"
    if stat.S_ISREG(mode):
        return "regular"
    return f"is {describe_mode(mode)}, not a regular file"
