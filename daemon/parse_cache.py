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
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.protocol.rigs import CANONICAL_JOINTS
from motionwords.protocol.safe_files import read_regular

__all__ = ["MAX_ENTRY_BYTES", "ENTRY_KEYS", "FEATURE_KEYS", "read_entry", "write_entry"]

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
        data = read_regular(target, MAX_ENTRY_BYTES)
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            if set(npz.files) not in (set(ENTRY_KEYS), set(ENTRY_KEYS) | set(FEATURE_KEYS)):
                raise ValueError(f"holds {sorted(npz.files)}; expected {sorted(ENTRY_KEYS)}, "
                                 f"with or without all of {sorted(FEATURE_KEYS)}")
            arrays = {k: npz[k] for k in npz.files}
        _check(arrays)
        return arrays
    except (OSError, EOFError, ValueError, KeyError, NotImplementedError, RuntimeError, zipfile.BadZipFile) as exc:
        log.warning("parse cache: entry %s is damaged (%s); deleting it and parsing the file again", target, exc)
        with contextlib.suppress(OSError):
            target.unlink()
        return None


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
