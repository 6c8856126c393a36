"""The build's index cache: a rebuild of the same clips with the same settings and code reads the index back.

After the vocabularies (``daemon/vocabulary_cache.py``), a cached build spends its time on
every clip's words and the postings (``build_fit.clip_words``, ``MotionIndex.fit``): a
function of the clips' feature rows, the vocabularies (themselves a function of the rows,
the settings and the code), every setting and the engine's code. :func:`index_key` is a
SHA-256 of the vocabulary key (``vocabulary_cache.vocabulary_key``: the rows, the
settings that shape the vocabularies, library versions, fit code), **every** ``[build]``
setting (none left out) and the source of every module of ``motionwords.daemon.engine``
with :data:`INDEX_MODULES`. An entry is ``<key>.index.npz`` (the :class:`IndexArrays`,
``np.savez``, read with ``allow_pickle=False``) and ``<key>.index.json`` (format version,
key, every array's dtype and shape, ``n_clips``, ``rate_hz``, the npz's SHA-256), in the
build cache's ``vocabularies`` folder, the :data:`MAX_INDEX_ENTRIES` most recent kept. A
read checks all of that and ``IndexArrays.checked``'s rules; anything amiss is logged as a
WARNING, the entry deleted and the index fitted again. Nothing here opens a socket; no pickle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import io
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.index_postings import IndexArrays
from motionwords.daemon.vocabulary_cache import prune, read_npz_entry, read_or_discard, source_hash, write_atomic
from motionwords.protocol.safe_files import read_regular

__all__ = ["INDEX_FORMAT_VERSION", "INDEX_MODULES", "MAX_INDEX_ENTRIES", "index_key", "read_index", "write_index"]

log = logging.getLogger(__name__)

#: Bump when the entry's layout changes, or the index for a reason :func:`index_key` cannot see.
INDEX_FORMAT_VERSION = 1
#: Modules besides every one of ``motionwords.daemon.engine`` whose code shapes the index.
INDEX_MODULES = ("motionwords.daemon.build_fit", "motionwords.daemon.vocabulary_threads",
                 "motionwords.daemon.vocabulary_cache", __name__)
#: Entries kept (each holds the postings: 10 MB at 16 x bandai1).
MAX_INDEX_ENTRIES = 8
#: Largest entry read, bytes.
MAX_INDEX_BYTES = 8 << 30

_ARRAYS = ("idf", "stop", "indptr", "docs", "weights", "doc_clip", "doc_start_s", "doc_end_s")
_SUFFIX = ".index"


def index_key(vocabulary_key: str, config: BuildConfig) -> str:
    """The hex SHA-256 naming the index built from the vocabularies of ``vocabulary_key`` with ``config``."""
    settings = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return hashlib.sha256(json.dumps({
        "format": INDEX_FORMAT_VERSION, "vocabulary": vocabulary_key, "settings": settings,
        "code": _index_code_hash(), "numpy": np.__version__,
    }, sort_keys=True, default=str).encode()).hexdigest()


def write_index(folder: str | os.PathLike[str], key: str, index: MotionIndex) -> bool:
    """Store ``index``'s arrays as the entry ``key``; False (and a WARNING) when the disk refused."""
    a = index.arrays
    arrays = {name: np.asarray(getattr(a, name)) for name in _ARRAYS}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]  # (numpy's stub reads the first as allow_pickle)
    data = buffer.getvalue()
    meta = {"format": INDEX_FORMAT_VERSION, "key": key, "n_clips": int(a.n_clips), "rate_hz": float(a.rate_hz),
            "arrays": {k: [str(x.dtype), list(x.shape)] for k, x in arrays.items()},
            "npz_sha256": hashlib.sha256(data).hexdigest()}
    target = Path(folder)
    try:
        target.mkdir(parents=True, exist_ok=True)
        write_atomic(target / f"{key}{_SUFFIX}.npz", data)
        write_atomic(target / f"{key}{_SUFFIX}.json", json.dumps(meta).encode())
    except OSError as exc:
        log.warning("index cache: cannot write %s (%s); the next build fits again", target, exc.strerror or exc)
        return False
    prune(target, f"{_SUFFIX}.json", MAX_INDEX_ENTRIES)
    return True


def read_index(folder: str | os.PathLike[str], key: str, config: BuildConfig) -> MotionIndex | None:
    """The entry ``key`` as a fitted index with ``config``'s parameters, or None (absent, or damaged: deleted)."""
    meta_file, npz_file = Path(folder) / f"{key}{_SUFFIX}.json", Path(folder) / f"{key}{_SUFFIX}.npz"
    if not meta_file.exists():
        return None
    index = read_or_discard("index", (meta_file, npz_file), lambda: _read(meta_file, npz_file, key, config))
    if index is None:
        return None
    with contextlib.suppress(OSError):  # recently used: the last to be pruned
        os.utime(meta_file)
    return index


def _read(meta_file: Path, npz_file: Path, key: str, config: BuildConfig) -> MotionIndex:
    meta: Any = json.loads(read_regular(meta_file, 1 << 20))
    if not isinstance(meta, dict) or meta.get("format") != INDEX_FORMAT_VERSION or meta.get("key") != key:
        raise ValueError("format or key differs")
    arrays = read_npz_entry(npz_file, meta, MAX_INDEX_BYTES)
    if set(arrays) != set(_ARRAYS):
        raise ValueError(f"arrays {sorted(arrays)} are not an index's {sorted(_ARRAYS)}")
    # IndexArrays.checked (in from_arrays): lengths, monotone indptr, ids in range, finite values.
    index = MotionIndex.from_arrays(IndexArrays(**arrays, n_clips=int(meta["n_clips"]),
                                                rate_hz=float(meta["rate_hz"])), stop_share=config.stop_share)
    index.tf = config.doc_tf
    return index


@functools.cache
def _index_code_hash() -> str:
    return source_hash(INDEX_MODULES)
