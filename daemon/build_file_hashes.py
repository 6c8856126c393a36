"""Known files' SHA-256 by their ``stat``: a cached build need not read and hash every unchanged BVH file.

The parse cache is keyed by each file's SHA-256 (``parse_files``), so a rebuild used to read
and hash every file (578 MB at 16 x bandai1) only to find its entry. :class:`FileHashes`
remembers, in ``file-hashes.json`` beside the fit caches (``<build.cache_dir>/vocabularies``),
each file's SHA-256 with what ``os.stat`` said around the read that hashed it (device, inode,
mode, size, modification and change times, ns) and when that read began. A file whose
``stat`` is the same now is taken as unchanged, as ``git`` and ``make`` take it, with two guards:

* a ``stat`` is recorded only when it was the same before and after the read that hashed
  the bytes (``stable_stat``), so a file written meanwhile is not recorded;
* a record is kept and trusted only when the file's last change is at least :data:`RACY_S`
  older than that read ("racily clean", as git calls it): a write in the same clock tick as
  the read could otherwise leave the same times behind.

The change time (``st_ctime_ns``) moves on every write and cannot be set back by a user,
so a file rewritten with its old size and modification time is still seen as changed. A
missing, unreadable or malformed index is an empty one (logged); it is rewritten
atomically when it gained records, keeping those of the files seen last. Nothing here opens a
socket; no pickle.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from pathlib import Path
from typing import Any

from motionwords.daemon.vocabulary_cache import write_atomic
from motionwords.protocol.safe_files import read_regular

__all__ = ["FILE_HASHES", "RACY_S", "FileHashes", "stable_stat"]

log = logging.getLogger(__name__)

#: The index's file name (in the fit caches' folder, ``build._fit_cache_folder``).
FILE_HASHES = "file-hashes.json"
#: A record is trusted only if the file last changed at least this long before it was made.
RACY_S = 2.0
#: Largest index read, bytes.
MAX_BYTES = 256 << 20
_FORMAT = 1


def _stat_key(st: os.stat_result) -> list[int]:
    return [st.st_dev, st.st_ino, st.st_mode, st.st_size, st.st_mtime_ns, st.st_ctime_ns]


def stable_stat(before: os.stat_result, path: str, taken_ns: int) -> list[int] | None:
    """``path``'s stat key and ``taken_ns`` when its stat is what ``before`` said, else None.

    ``before`` and ``taken_ns`` (``time.time_ns()``) are taken before the read that hashed
    the bytes, this stat after it.
    """
    try:
        after = os.stat(path)
    except OSError:
        return None
    return [*_stat_key(before), taken_ns] if _stat_key(before) == _stat_key(after) else None


class FileHashes:
    """The SHA-256 of files by their stat key (see the module docstring), loaded from and saved to a folder."""

    def __init__(self, folder: str | os.PathLike[str] | None) -> None:
        self.path = Path(folder) / FILE_HASHES if folder is not None else None
        self.records: dict[str, list[Any]] = {}
        self.seen: set[str] = set()
        self.changed = False
        if self.path is not None and self.path.exists():
            try:
                data = json.loads(read_regular(self.path, MAX_BYTES))
                if not (isinstance(data, dict) and data.get("format") == _FORMAT
                        and isinstance(data.get("files"), dict)):
                    raise ValueError("not a file-hashes index of this format")
                self.records = data["files"]
            except (OSError, ValueError) as exc:
                log.warning("parse cache: %s is unreadable (%s); the files are hashed again", self.path, exc)

    def known(self, path: str) -> str | None:
        """The SHA-256 recorded for ``path`` if its stat is unchanged and the record not racy, else None."""
        record = self.records.get(path)
        if not (isinstance(record, list) and len(record) == 2 and isinstance(record[0], list)
                and len(record[0]) == 7 and isinstance(record[1], str)):
            return None
        stat, sha = record
        try:
            now = _stat_key(os.stat(path))
        except OSError:
            return None
        if now != stat[:6] or self._racy(stat):
            return None
        self.seen.add(path)
        return sha

    @staticmethod
    def _racy(stat: list[int]) -> bool:
        """The file changed less than :data:`RACY_S` before the read that hashed it (or after it)."""
        return max(stat[4], stat[5]) > stat[6] - int(RACY_S * 1e9)

    def record(self, path: str, stat: list[int] | None, sha: str) -> None:
        """Remember ``sha`` for ``path`` under ``stat`` (from :func:`stable_stat`; None, or racy: nothing)."""
        self.seen.add(path)
        if stat is None or self._racy(stat) or self.records.get(path) == [stat, sha]:
            return
        self.records[path] = [stat, sha]
        self.changed = True

    def save(self) -> None:
        """Write the index if it gained records, keeping only the files seen in this build (atomic; OSError logged)."""
        if self.path is None or not self.changed:
            return
        files = {p: r for p, r in self.records.items() if p in self.seen}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(self.path, json.dumps({"format": _FORMAT, "files": files}).encode())
        except OSError as exc:
            with contextlib.suppress(Exception):
                log.warning("parse cache: cannot write %s (%s)", self.path, exc.strerror or exc)
