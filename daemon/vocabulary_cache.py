"""The build's vocabulary cache: a rebuild whose k-means inputs are unchanged reads the vocabularies back.

A cached build (``motionwords build`` with the parse cache) spends most of its time in k-means
(``build_fit.fit_vocabulary``), although the vocabularies only depend on the clips' feature
rows, the settings and the code. :func:`cached_fit` keys them by :func:`vocabulary_key`, a
SHA-256 of

* every clip's feature rows, in order, with their shapes (what the fit is given: the full
  stack, which fixes the sample k-means draws from it and the scaling statistics);
* every ``[build]`` setting except :data:`NOT_VOCABULARY_SETTINGS`, those known not to shape
  the vocabularies (the index's and the run's), so that a setting added later is in the key
  until someone lists it here;
* the number of fits run side by side (``vocabulary_threads``: one thread each, or
  scikit-learn's own threads), the scikit-learn, threadpoolctl and numpy versions,
  :data:`FORMAT_VERSION` and the source of :data:`FIT_MODULES` (with every module of the
  engine whose name starts ``vocabular`` or ``kmeans``).

An entry is two files in the build cache's ``vocabularies`` folder: ``<key>.npz`` (every
vocabulary's ``shift``, ``scale``, ``centroids`` and fit ``weights``, float32/float64, written
with ``np.savez``, read with ``allow_pickle=False``) and ``<key>.json`` (format version, key,
the blocks, each vocabulary's parameters, every array's dtype and shape, the npz's SHA-256),
each written to a temporary file and moved into place, the JSON last. A read checks all of
it (the SHA-256 and the zip's CRC-32s, the key, shapes, dtypes, finite values, the blocks of
this build): anything amiss is logged as a WARNING, the entry deleted, and the vocabularies
fitted again and stored. A cache that cannot be written never fails a build. At most
:data:`MAX_ENTRIES` entries are kept (the least recently used go). Nothing here opens a socket; no pickle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.util
import io
import json
import logging
import os
import pkgutil
import re
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.vocabularies import Block, VocabularySet
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.daemon.vocabulary_threads import default_fit_workers
from motionwords.protocol.safe_files import read_regular

__all__ = ["FORMAT_VERSION", "NOT_VOCABULARY_SETTINGS", "FIT_MODULES", "MAX_ENTRIES", "FOLDER",
           "vocabulary_key", "read_vocabularies", "write_vocabularies", "cached_fit", "write_atomic", "prune",
           "read_or_discard", "source_hash", "read_npz_entry"]

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Bump when an entry's layout changes, or the fit changes in a way :func:`vocabulary_key` cannot see.
FORMAT_VERSION = 1
#: ``[build]`` settings known not to shape the vocabularies (they shape the words counted, the
#: index, the poses or the run). Every other setting, including any added later, is in the key.
NOT_VOCABULARY_SETTINGS = frozenset({
    "soft_words", "soft_width", "stop_share", "doc_tf", "segment_window_s", "segment_hop_s",
    "strict", "cache_dir", "pose_rate_hz",
})
#: Modules whose code fits the vocabularies; their source is hashed into the key, together with
#: every ``motionwords.daemon.engine`` module named ``vocabular*`` or ``kmeans*``.
FIT_MODULES = ("motionwords.daemon.build_fit", "motionwords.daemon.vocabulary_threads",
               "motionwords.daemon.engine.features", __name__)
#: Entries kept in the folder; writing one more removes the oldest.
MAX_ENTRIES = 16
#: The entries' folder inside the build cache folder.
FOLDER = "vocabularies"
#: Largest entry read, bytes (centroids of 1 million words x 41 columns stay below it).
MAX_ENTRY_BYTES = 1 << 30

_ARRAYS = ("shift", "scale", "centroids")


def vocabulary_key(features: Sequence[np.ndarray], config: BuildConfig, n_blocks: int) -> str:
    """The hex SHA-256 that names the vocabularies fitted on ``features`` (one array per clip) with ``config``."""
    settings = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                if f.name not in NOT_VOCABULARY_SETTINGS}
    h = hashlib.sha256(json.dumps({
        "format": FORMAT_VERSION, "settings": settings, "code": _fit_code_hash(), "versions": _versions(),
        "side_by_side": min(config.n_jobs or default_fit_workers(), n_blocks),
        "clips": [[str(x.dtype), list(x.shape)] for x in features],
    }, sort_keys=True, default=str).encode())
    for x in features:
        h.update(np.ascontiguousarray(x).data)
    return h.hexdigest()


def cached_fit(folder: str | os.PathLike[str] | None, features: Sequence[np.ndarray], config: BuildConfig,
               blocks: Sequence[Block], fit: Callable[[], VocabularySet], key: str = "") -> tuple[VocabularySet, bool]:
    """The vocabularies from the entry for these inputs, else ``fit()``'s (then stored); and whether it was a hit.

    ``folder`` None (``--no-cache``) always fits and stores nothing. ``key``: the
    :func:`vocabulary_key` of these inputs when the caller has it already.
    """
    if folder is None:
        return fit(), False
    key = key or vocabulary_key(features, config, len(blocks))
    found = read_vocabularies(folder, key, blocks)
    if found is not None:
        log.info("vocabulary cache: hit %s", key[:16])
        with contextlib.suppress(OSError):  # recently used: the last to be pruned
            os.utime(Path(folder) / f"{key}.json")
        return found, True
    vocabulary = fit()
    write_vocabularies(folder, key, vocabulary)
    return vocabulary, False


def write_vocabularies(folder: str | os.PathLike[str], key: str, vocabulary: VocabularySet) -> bool:
    """Store ``vocabulary`` as the entry ``key``; False (and a WARNING) when the disk refused."""
    arrays: dict[str, Any] = {}
    params = []
    for i, v in enumerate(vocabulary.vocabularies):
        for name in _ARRAYS:
            arrays[f"{name}_{i}"] = np.asarray(getattr(v, name + "_"))
        if v.weights is not None:
            arrays[f"weights_{i}"] = np.asarray(v.weights, dtype=np.float64)
        params.append({"n_words": int(v.n_words), "scaling": str(v.scaling), "seed": int(v.seed),
                       "max_fit_frames": int(v.max_fit_frames), "n_init": int(v.n_init)})
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()
    meta = {"format": FORMAT_VERSION, "key": key, "n_features": vocabulary.n_features_in_,
            "blocks": [_block_meta(b) for b in vocabulary.blocks], "params": params,
            "arrays": {k: [str(a.dtype), list(a.shape)] for k, a in arrays.items()},
            "npz_sha256": hashlib.sha256(data).hexdigest()}
    target = Path(folder)
    try:
        target.mkdir(parents=True, exist_ok=True)
        write_atomic(target / f"{key}.npz", data)
        write_atomic(target / f"{key}.json", (json.dumps(meta, indent=1) + "\n").encode())
    except OSError as exc:
        log.warning("vocabulary cache: cannot write %s (%s); the next build fits again", target,
                    exc.strerror or exc)
        return False
    prune(target, ".json", MAX_ENTRIES)
    return True


def read_vocabularies(folder: str | os.PathLike[str], key: str, blocks: Sequence[Block]) -> VocabularySet | None:
    """The entry ``key`` as a fitted set over ``blocks``, or None when absent or not intact (then deleted)."""
    meta_file, npz_file = Path(folder) / f"{key}.json", Path(folder) / f"{key}.npz"
    if not meta_file.exists():
        return None
    return read_or_discard("vocabulary", (meta_file, npz_file), lambda: _read(meta_file, npz_file, key, blocks))


def read_or_discard(what: str, files: Sequence[Path], read: Callable[[], T]) -> T | None:
    """``read()``, or None when it raises: the entry (``files``, metadata first) is damaged or does not match.

    Shared by the fit caches (vocabularies, index, order re-ranker): such an entry is logged
    and deleted, and the build fits again.
    """
    try:
        return read()
    except (OSError, EOFError, ValueError, KeyError, TypeError, RuntimeError, zipfile.BadZipFile) as exc:
        log.warning("%s cache: entry %s is damaged or does not match (%s); deleting it and fitting again",
                    what, files[0], exc)
        for f in files:
            with contextlib.suppress(OSError):
                f.unlink()
        return None


def _read(meta_file: Path, npz_file: Path, key: str, blocks: Sequence[Block]) -> VocabularySet:
    meta = json.loads(read_regular(meta_file, MAX_ENTRY_BYTES))
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION or meta.get("key") != key:
        raise ValueError(f"format {meta.get('format') if isinstance(meta, dict) else '?'} or key differs")
    if meta["blocks"] != [_block_meta(b) for b in blocks] or len(meta["params"]) != len(blocks):
        raise ValueError("its blocks are not this build's")
    arrays = read_npz_entry(npz_file, meta, MAX_ENTRY_BYTES)
    vocabularies = []
    for i, params in enumerate(meta["params"]):
        a = {name: arrays[f"{name}_{i}"] for name in _ARRAYS}
        weights = arrays.get(f"weights_{i}")
        for name, x in (*a.items(), ("weights", weights)):
            if x is not None and (x.dtype.kind != "f" or not np.isfinite(x).all()):
                raise ValueError(f"{name}_{i} is not finite floats")
        if any(x.dtype != np.float32 for x in a.values()) or a["centroids"].shape[0] != params["n_words"]:
            raise ValueError(f"vocabulary {i}: float32 arrays of {params['n_words']} words expected")
        vocabularies.append(Vocabulary.from_arrays(a["shift"], a["scale"], a["centroids"], weights=weights,
                                                   **params))
    return VocabularySet(vocabularies, blocks, int(meta["n_features"]))


def read_npz_entry(npz_file: Path, meta: dict[str, Any], max_bytes: int) -> dict[str, np.ndarray]:
    """The arrays of a fit cache entry's ``.npz``, checked against its metadata (``ValueError`` if not).

    The file's SHA-256 must be ``meta["npz_sha256"]``, each member's CRC-32 holds (checked as
    it is read, ``allow_pickle=False``) and the members' dtypes and shapes must be
    ``meta["arrays"]``: shared by the vocabulary and index caches.
    """
    data = read_regular(npz_file, max_bytes)
    if hashlib.sha256(data).hexdigest() != meta["npz_sha256"]:
        raise ValueError("the arrays' SHA-256 differs from the metadata's")
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    described = {k: [str(a.dtype), list(a.shape)] for k, a in arrays.items()}
    if described != meta["arrays"]:
        raise ValueError(f"arrays {described} differ from the metadata's {meta['arrays']}")
    return arrays


def _block_meta(block: Block) -> dict[str, Any]:
    return {"name": block.name, "columns": [int(c) for c in block.columns], "weight": float(block.weight)}


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, then move it into place (OSError: nothing left)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def prune(folder: Path, suffix: str, keep: int) -> None:
    """Keep the ``keep`` newest entries named ``<key><suffix>`` (by modification time), each with its ``.npz``.

    ``<key>`` is a hex SHA-256, so ``.json`` means this module's entries (not the order or
    index caches' ``<key>.order.json``, ``<key>.index.json``, nor any other file there).
    """
    named = re.compile("[0-9a-f]{64}" + re.escape(suffix))
    with contextlib.suppress(OSError):
        entries = sorted((p for p in folder.glob(f"*{suffix}") if named.fullmatch(p.name)),
                         key=lambda p: p.stat().st_mtime_ns)
        for old in entries[:-keep]:
            for f in (old, old.with_suffix(".npz")):
                with contextlib.suppress(OSError):
                    f.unlink()


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"numpy": np.__version__}
    for name in ("scikit-learn", "threadpoolctl"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


@functools.cache
def _fit_code_hash() -> str:
    return source_hash(FIT_MODULES, ("vocabular", "kmeans"))


def source_hash(modules: Sequence[str], engine_prefixes: tuple[str, ...] = ("",)) -> str:
    """A hash of the source of ``modules`` and of every engine module named with one of ``engine_prefixes``.

    ``("",)`` (the default) takes every module of ``motionwords.daemon.engine``, ``()`` none:
    a fit cache's key holds the code that makes its entry, so a changed module misses.
    """
    import motionwords.daemon.engine as engine

    names = [*modules, *sorted(f"{engine.__name__}.{m.name}" for m in pkgutil.iter_modules(engine.__path__)
                               if engine_prefixes and m.name.startswith(engine_prefixes))]
    h = hashlib.sha256()
    for name in names:
        spec = importlib.util.find_spec(name)
        h.update(name.encode())
        if spec is not None and spec.origin and os.path.isfile(spec.origin):
            h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:16]
