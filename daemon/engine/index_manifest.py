"""The manifest of an index directory: what ``manifest.json`` records and how it is read back.

The format's constants (:data:`FORMAT_NAME`, :data:`FORMAT_VERSION`, file names), the arrays
each format version holds (:func:`array_specs`), the manifest written beside ``arrays.npz``
(:func:`build_manifest`: format, tool version, every array's shape and dtype, the SHA-256 of
``arrays.npz``, the model parameters) and, on loading, the format check
(:func:`read_manifest`) and the vocabulary blocks it declares (:func:`read_blocks`). Saving
and loading the whole directory, and the order of the checks, live in ``store.py``; the
bounds and content checks in ``index_checks.py``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.daemon.engine import index_checks
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.vocabularies import Block, VocabularySet
from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.safe_files import read_regular

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "READABLE_VERSIONS", "ARRAYS_FILE", "MANIFEST_FILE", "array_specs",
           "tool_version", "build_manifest", "read_manifest", "section", "read_blocks"]

FORMAT_NAME = "motionwords-index"
#: Bumped on any change to the arrays or manifest keys. Version 2 added the vocabulary
#: blocks (``vocabulary.blocks`` and ``vocabulary<b>_*`` arrays for blocks after the first).
FORMAT_VERSION = 2
#: Versions :func:`load_index` reads: a version 1 index is one vocabulary over every column.
READABLE_VERSIONS = (1, 2)
ARRAYS_FILE = "arrays.npz"
MANIFEST_FILE = "manifest.json"

#: Every array of the format: npz key -> (dtype, source attribute). Shapes are
#: checked against the manifest and then for cross-consistency. Blocks after the first
#: add ``_VOCAB_ARRAYS`` under the prefix ``vocabulary<b>_`` (b = 1, 2, ...).
_ARRAYS: dict[str, tuple[str, str]] = {
    "vocabulary_shift": ("float32", "shift_"),
    "vocabulary_scale": ("float32", "scale_"),
    "vocabulary_centroids": ("float32", "centroids_"),
    "index_idf": ("float64", "idf_"),
    "index_stop": ("bool", "stop_"),
    "index_indptr": ("int64", "indptr_"),
    "index_docs": ("int32", "docs_"),
    "index_weights": ("float32", "weights_"),
    "index_doc_clip": ("int32", "doc_clip_"),
    "index_doc_start_s": ("float32", "doc_start_s_"),
    "index_doc_end_s": ("float32", "doc_end_s_"),
}
_VOCAB_ARRAYS = {"shift": ("float32", "shift_"), "scale": ("float32", "scale_"),
                 "centroids": ("float32", "centroids_")}


def array_specs(n_blocks: int) -> dict[str, tuple[str, str]]:
    """npz key -> (dtype, attribute) for an index of ``n_blocks`` vocabularies."""
    specs = dict(_ARRAYS)
    for b in range(1, n_blocks):
        specs.update({f"vocabulary{b}_{k}": v for k, v in _VOCAB_ARRAYS.items()})
    return specs


def tool_version() -> str:
    # Imported here: importlib.metadata pulls in email and socket, which the engine
    # must not load just to be imported.
    from importlib import metadata

    try:
        return metadata.version("motionwords")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_manifest(vocabulary: VocabularySet, index: MotionIndex, arrays: dict[str, np.ndarray],
              npz_bytes: bytes) -> dict[str, Any]:
    """The manifest's format, arrays and model sections (the caller adds its metadata)."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "tool_version": tool_version(),
        "arrays_file": ARRAYS_FILE,
        "arrays_sha256": hashlib.sha256(npz_bytes).hexdigest(),
        "arrays": {k: {"shape": list(a.shape), "dtype": str(a.dtype)} for k, a in arrays.items()},
        "vocabulary": {"n_words": int(vocabulary.n_words), "n_features": vocabulary.n_features_in_,
                       "blocks": [{"name": b.name, "columns": list(b.columns), "weight": float(b.weight),
                                   "n_words": int(v.n_words), "scaling": str(v.scaling), "seed": int(v.seed),
                                   "max_fit_frames": int(v.max_fit_frames), "n_init": int(v.n_init)}
                                  for b, v in zip(vocabulary.blocks, vocabulary.vocabularies)]},
        "index": {"n_words": index.n_words, "n_docs": index.n_docs_, "n_clips": index.n_clips_,
                  "nnz": int(index.docs_.shape[0]), "n_stop_words": int(index.stop_.sum()),
                  "rate_hz": index.rate_hz_, "stop_share": float(index.stop_share),
                  "idf": str(index.idf)},
    }


def read_manifest(manifest_path: Path) -> dict[str, Any]:
    """Parse the manifest and check format name and version."""
    try:
        manifest = json.loads(read_regular(manifest_path, index_checks.MAX_MANIFEST_BYTES).decode("utf-8"))
    except OSError as exc:
        raise IndexFormatError(f"cannot read the manifest: {exc.strerror or exc}",
                               path=str(manifest_path)) from exc
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise IndexFormatError(f"manifest is not valid UTF-8 JSON: {exc}", path=str(manifest_path)) from exc
    if not isinstance(manifest, dict):
        raise IndexFormatError(f"manifest must be a JSON object; got {type(manifest).__name__}",
                               path=str(manifest_path))
    if manifest.get("format") != FORMAT_NAME:
        raise IndexFormatError(f"format is {manifest.get('format')!r}; expected {FORMAT_NAME!r}",
                               path=str(manifest_path))
    version = manifest.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise IndexFormatError(f"format_version is {version!r}; this build reads versions "
                               f"{', '.join(map(str, READABLE_VERSIONS))} (rebuild the index)",
                               path=str(manifest_path))
    if manifest.get("arrays_file") != ARRAYS_FILE:
        raise IndexFormatError(f"arrays_file is {manifest.get('arrays_file')!r}; expected {ARRAYS_FILE!r}",
                               path=str(manifest_path))
    return manifest


def section(manifest: dict[str, Any], key: str, fail) -> dict[str, Any]:
    value = manifest.get(key)
    if not isinstance(value, dict):
        raise fail(f"'{key}' must be an object")
    return value


_PARAMS = ("n_words", "scaling", "seed", "max_fit_frames", "n_init")


def read_blocks(manifest: dict[str, Any], vocab_meta: dict[str, Any], n_features: int,
            fail) -> list[tuple[Block, dict[str, Any]]]:
    """The vocabulary blocks with each one's Vocabulary parameters (version 1: one over every column)."""
    if manifest.get("format_version") == 1:
        if n_features < 1:
            raise fail("'feature_names' is empty; the vocabulary needs at least one feature")
        return [(Block("all", tuple(range(n_features))), {k: vocab_meta.get(k) for k in _PARAMS})]
    records = vocab_meta.get("blocks")
    if not isinstance(records, list) or not records or not all(isinstance(r, dict) for r in records):
        raise fail("'vocabulary.blocks' must be a non-empty list of objects")
    out = []
    for i, r in enumerate(records):
        columns = r.get("columns")
        try:
            if not isinstance(columns, list):
                raise ValueError(f"columns must be a list; got {columns!r}")
            block = Block(r.get("name"), tuple(columns), r.get("weight"))
        except (TypeError, ValueError) as exc:
            raise fail(f"vocabulary.blocks[{i}]: {exc}") from exc
        if block.columns[-1] >= n_features:
            raise fail(f"vocabulary.blocks[{i}] reads column {block.columns[-1]}; "
                       f"{n_features} feature names are listed")
        out.append((block, {k: r.get(k) for k in _PARAMS}))
    return out
