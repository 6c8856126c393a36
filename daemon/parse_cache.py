"""The build's parse cache: one ``.npz`` per parsed BVH file, written atomically, checked on every read.

``motionwords build`` (and ``query``, ``eval``) keep each file's parsed and rig-mapped
positions under a key made of the file's SHA-256 and the settings that change them (see
``parse_files._cache_key``), so a rebuild with other vocabulary settings never parses again.
This module only stores and fetches entries:

* :func:`write_entry` writes to a temporary file in the cache folder and moves it into place
  with ``os.replace``, so no reader ever sees a half-written entry. It does not ``fsync``:
  an entry that a crash leaves torn is caught by :func:`read_entry` and parsed again,
  while an ``fsync`` per file cost about 5 ms on this project's disk (15 s of worker time
  for the 2,784 files of a 16-copy bandai1, ``tests/bench/bench_build_scaling.py``).
  Any ``OSError`` (disk full, read-only folder) removes the temporary file and is logged
  as a WARNING: a cache that cannot be written never fails a build, the clip is simply
  used uncached.
* :func:`read_entry` trusts nothing: the entry must be a regular file of bounded size
  whose archive is intact (the zip directory at its end catches truncation, each member's
  CRC-32 catches torn or flipped bytes) and whose arrays have exactly the keys, dtypes and
  shapes written here. A bad entry is deleted, logged, and reported as a miss, so the
  caller parses the file again: the cache never serves a torn entry.

An entry may also hold the clip's feature rows (:data:`FEATURE_KEYS`: ``features``, the
view's ``poses`` and ``feature_settings``, the JSON of every setting and code version they
were computed with, see ``parse_files.feature_settings``), so that a rebuild reads them
instead of computing them again. They are all there or none: a partial set is a damaged entry.

No pickle (``allow_pickle=False``); nothing here opens a socket.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import re
import struct
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.protocol.rigs import CANONICAL_JOINTS
from motionwords.protocol.safe_files import read_regular

__all__ = ["MAX_ENTRY_BYTES", "ENTRY_KEYS", "FEATURE_KEYS", "read_entry", "write_entry", "stored_members"]

log = logging.getLogger(__name__)

#: Largest cache entry read, bytes (float32 positions of 6 hours at 1 kHz stay below this).
MAX_ENTRY_BYTES = 4 << 30
#: Entry keys -> numpy dtype kind and number of dimensions.
ENTRY_KEYS = {"positions": ("f", 3), "frame_time_s": ("f", 0), "rig": ("U", 0), "up": ("U", 0),
              "n_source_frames": ("i", 0)}
#: Optional entry keys, all or none: the clip's features (float32 (n_frames, n_features)), its
#: drawing poses (float16 (n_poses, 15, 3), 0 poses when the build stores none) and the JSON
#: text of the settings they were computed with.
FEATURE_KEYS = {"features": ("f", 2), "poses": ("f", 3), "feature_settings": ("U", 0)}


def write_entry(path: str | os.PathLike[str], arrays: dict[str, Any]) -> bool:
    """Store ``arrays`` at ``path`` atomically; False (and a WARNING) if the disk refused.

    Parameters
    ----------
    path : path-like
        The entry's file; its folder is created if needed.
    arrays : dict
        ``positions`` float32 (n_frames, 15, 3), ``frame_time_s`` float64, ``rig`` and
        ``up`` str, ``n_source_frames`` int64; optionally every one of :data:`FEATURE_KEYS`.
    """
    target = Path(path)
    tmp: str | None = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, target)
        return True
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        log.warning("parse cache: cannot write %s (%s); the clip is used uncached", target, exc.strerror or exc)
        return False


def read_entry(path: str | os.PathLike[str]) -> dict[str, np.ndarray] | None:
    """The arrays of the entry at ``path``, or None when it is absent or not intact (then deleted).

    The feature keys (:data:`FEATURE_KEYS`) are in the result only when the entry holds them.
    """
    target = Path(path)
    if not target.exists():
        return None
    try:
        # A writable buffer: the arrays read from it are writable, as np.load's are.
        data = bytearray(read_regular(target, MAX_ENTRY_BYTES))
        arrays = stored_members(data)
        if arrays is None:  # not laid out as write_entry lays it out: numpy's own reader
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        if set(arrays) not in (set(ENTRY_KEYS), set(ENTRY_KEYS) | set(FEATURE_KEYS)):
            raise ValueError(f"holds {sorted(arrays)}; expected {sorted(ENTRY_KEYS)}, "
                             f"with or without all of {sorted(FEATURE_KEYS)}")
        _check(arrays)
        return arrays
    except (OSError, EOFError, ValueError, KeyError, NotImplementedError, RuntimeError, zipfile.BadZipFile) as exc:
        log.warning("parse cache: entry %s is damaged (%s); deleting it and parsing the file again", target, exc)
        with contextlib.suppress(OSError):
            target.unlink()
        return None


#: The ``.npy`` header ``np.save`` writes for a plain array, C or Fortran order (numpy >= 1.9's layout); any other
#: header is read by ``np.load`` instead.
_NPY_HEADER = re.compile(rb"\{'descr': '([<>|=]?[a-zA-Z][0-9]*)', 'fortran_order': (False|True), "
                         rb"'shape': \(((?:[0-9]+, ?)*[0-9]*)\), \} *\n")


def stored_members(data: bytearray) -> dict[str, np.ndarray] | None:
    """The arrays of an uncompressed ``.npz`` as ``np.savez`` writes them, without ``np.load``'s per-member cost.

    Each member's bytes are located through the zip's central directory and its local header
    and checked against the member's CRC-32 (a mismatch raises ``zipfile.BadZipFile``, as
    ``np.load`` does when it reads the member); each ``.npy`` header must be the plain one
    ``np.save`` writes (dtype, order, shape) and the data exactly its size (``ValueError``).
    The arrays are views of ``data``. None when a member is compressed, not ``.npy`` or has
    another header: then ``np.load`` reads the archive (an entry read here is never read twice).
    """
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        infos = archive.infolist()
    view = memoryview(data)
    out: dict[str, np.ndarray] = {}
    for info in infos:
        if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(".npy"):
            return None
        at = info.header_offset
        if view[at:at + 4] != b"PK\x03\x04":
            raise zipfile.BadZipFile(f"{info.filename}: no local header where the directory says")
        name_len, extra_len = struct.unpack_from("<HH", view, at + 26)
        start = at + 30 + name_len + extra_len
        member = view[start:start + info.file_size]
        if len(member) != info.file_size or zlib.crc32(member) != info.CRC:
            raise zipfile.BadZipFile(f"bad CRC-32 for member {info.filename!r}")
        array = _npy(member)
        if array is None:
            return None
        out[info.filename[:-4]] = array
    return out


def _npy(member: memoryview) -> np.ndarray | None:
    """A ``.npy`` member's array (a view), None for a header :data:`_NPY_HEADER` does not match."""
    if member[:6] != b"\x93NUMPY" or member[6] not in (1, 2, 3):
        return None
    length_at, length_format = (8, "<H") if member[6] == 1 else (8, "<I")
    header_start = length_at + struct.calcsize(length_format)
    (header_len,) = struct.unpack_from(length_format, member, length_at)
    match = _NPY_HEADER.fullmatch(bytes(member[header_start:header_start + header_len]))
    if match is None:
        return None
    dtype = np.dtype(match.group(1).decode("ascii"))
    shape = tuple(int(n) for n in match.group(3).split(b",") if n.strip())
    count = math.prod(shape)
    body = member[header_start + header_len:]
    if dtype.hasobject or len(body) != count * dtype.itemsize:
        raise ValueError(f"a member holds {len(body)} bytes of data for {dtype} {shape}")
    flat = np.frombuffer(body, dtype=dtype, count=count)
    # Fortran order as np.load gives it: the reversed shape, transposed.
    return flat.reshape(shape[::-1]).transpose() if match.group(2) == b"True" else flat.reshape(shape)


def _check(arrays: dict[str, np.ndarray]) -> None:
    for key, (kind, ndim) in (ENTRY_KEYS | FEATURE_KEYS).items():
        if key not in arrays:
            continue
        a = arrays[key]
        if a.dtype.kind != kind or a.ndim != ndim:
            raise ValueError(f"{key} is {a.dtype} with {a.ndim} dimension(s)")
    positions = arrays["positions"]
    if positions.shape[1:] != (len(CANONICAL_JOINTS), 3) or not np.isfinite(positions).all():
        raise ValueError(f"positions must be finite (n_frames, 15, 3); got {positions.shape}")
    if int(arrays["n_source_frames"]) != positions.shape[0]:
        raise ValueError(f"n_source_frames {int(arrays['n_source_frames'])} != {positions.shape[0]} positions")
    frame_time_s = float(arrays["frame_time_s"])
    if not (np.isfinite(frame_time_s) and frame_time_s > 0):
        raise ValueError(f"frame_time_s must be finite and > 0; got {frame_time_s!r}")
    if "features" in arrays:
        _check_features(arrays["features"], arrays["poses"])


def _check_features(features: np.ndarray, poses: np.ndarray) -> None:
    if features.dtype != np.float32 or features.shape[0] < 1 or not np.isfinite(features).all():
        raise ValueError(f"features must be finite float32 (n_frames >= 1, n_features); got {features.dtype} "
                         f"{features.shape}")
    if poses.dtype != np.float16 or poses.shape[1:] != (len(CANONICAL_JOINTS), 3) or not np.isfinite(poses).all():
        raise ValueError(f"poses must be finite float16 (n_poses, 15, 3); got {poses.dtype} {poses.shape}")
