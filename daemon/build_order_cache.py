"""The build's order re-ranker cache: a rebuild of the same clips copies ``order.npz`` instead of fitting it.

With ``rerank.method = "order"`` a build fits the order re-ranker (``engine/order.py``: scaling,
projection, every clip reduced) on the clips' feature rows and writes ``order.npz`` beside the
index (``engine/order_store.py``), which records the index's ``arrays_sha256``. The file's bytes
are a function of the rows, the re-ranker's parameters, the analysis rate, that SHA-256 and
the code, so :func:`cached_order` keys a copy of them by :func:`order_key` (a SHA-256 of all of
those, with the numpy version and the source of :data:`ORDER_MODULES`) in the build cache's
``vocabularies`` folder (``<key>.order.npz`` with ``<key>.order.json`` holding the format
version, key, size and SHA-256 of the bytes; the :data:`MAX_ORDER_ENTRIES` most recent are
kept). A hit writes the same bytes into the index folder; an entry that does not read back
exactly (size, SHA-256) is logged, deleted, and the re-ranker fitted again. The daemon checks
the file on load as it checks any (``load_order``). Nothing here opens a socket; no pickle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from motionwords.daemon.engine.index_manifest import ARRAYS_FILE
from motionwords.daemon.engine.order import RerankParams
from motionwords.daemon.engine.order_store import ORDER_FILE
from motionwords.daemon.vocabulary_cache import prune, read_or_discard, source_hash, write_atomic
from motionwords.protocol.safe_files import read_regular

__all__ = ["ORDER_FORMAT_VERSION", "ORDER_MODULES", "MAX_ORDER_ENTRIES", "order_key", "cached_order"]

log = logging.getLogger(__name__)

#: Bump when the entry's layout changes or the file changes for a reason :func:`order_key` cannot see.
ORDER_FORMAT_VERSION = 1
#: Modules besides every one of ``motionwords.daemon.engine`` whose code makes ``order.npz``
#: (their source is in the key).
ORDER_MODULES = ("motionwords.daemon.engine.order", "motionwords.daemon.engine.order_store", __name__)
#: Entries kept (each holds every clip's reduced frames: 26 MB at 16 x bandai1).
MAX_ORDER_ENTRIES = 4
#: Largest entry read, bytes.
MAX_ORDER_BYTES = 4 << 30


def order_key(features: Sequence[np.ndarray], params: RerankParams, rate_hz: float, index_sha256: str) -> str:
    """The hex SHA-256 naming the ``order.npz`` of these clips' rows for the index of ``index_sha256``."""
    h = hashlib.sha256(json.dumps({
        "format": ORDER_FORMAT_VERSION, "params": dataclasses.asdict(params), "rate_hz": float(rate_hz),
        "index": index_sha256, "numpy": np.__version__, "code": _order_code_hash(),
        "clips": [[str(x.dtype), list(x.shape)] for x in features],
    }, sort_keys=True, default=str).encode())
    for x in features:
        h.update(np.ascontiguousarray(x).data)
    return h.hexdigest()


def cached_order(folder: str | os.PathLike[str] | None, out_dir: str | os.PathLike[str],
                 features: Sequence[np.ndarray], params: RerankParams, rate_hz: float,
                 fit_and_save: Callable[[], object]) -> bool:
    """Write ``out_dir/order.npz``: the cached bytes when the key matches (True), else ``fit_and_save()``'s (stored).

    ``out_dir`` must already hold the index (its ``arrays.npz`` is in the key). ``folder``
    None fits and stores nothing.
    """
    if folder is None:
        fit_and_save()
        return False
    index_sha256 = hashlib.sha256(read_regular(Path(out_dir) / ARRAYS_FILE, MAX_ORDER_BYTES)).hexdigest()
    key = order_key(features, params, rate_hz, index_sha256)
    data_file, meta_file = Path(folder) / f"{key}.order.npz", Path(folder) / f"{key}.order.json"
    data = _read(data_file, meta_file, key)
    if data is not None:
        write_atomic(Path(out_dir) / ORDER_FILE, data)
        with contextlib.suppress(OSError):
            os.utime(meta_file)
        return True
    fit_and_save()
    try:
        data = (Path(out_dir) / ORDER_FILE).read_bytes()
        Path(folder).mkdir(parents=True, exist_ok=True)
        write_atomic(data_file, data)
        write_atomic(meta_file, json.dumps({"format": ORDER_FORMAT_VERSION, "key": key, "bytes": len(data),
                                            "sha256": hashlib.sha256(data).hexdigest()}).encode())
        prune(Path(folder), ".order.json", MAX_ORDER_ENTRIES)
    except OSError as exc:
        log.warning("order cache: cannot write %s (%s); the next build fits again", folder, exc.strerror or exc)
    return False


def _read(data_file: Path, meta_file: Path, key: str) -> bytes | None:
    if not meta_file.exists():
        return None
    return read_or_discard("order", (meta_file, data_file), lambda: _checked(data_file, meta_file, key))


def _checked(data_file: Path, meta_file: Path, key: str) -> bytes:
    meta = json.loads(read_regular(meta_file, 1 << 20))
    data = read_regular(data_file, MAX_ORDER_BYTES)
    if not (isinstance(meta, dict) and meta.get("format") == ORDER_FORMAT_VERSION and meta.get("key") == key
            and meta.get("bytes") == len(data) and meta.get("sha256") == hashlib.sha256(data).hexdigest()):
        raise ValueError("its format, key, size or SHA-256 differs")
    return data


@functools.cache
def _order_code_hash() -> str:
    # Every engine module: the re-ranker's fit reads the features through several (rerank's decimate, order_dtw).
    return source_hash(ORDER_MODULES)
