"""Saving and loading one index directory: ``arrays.npz`` plus ``manifest.json``.

An index directory holds the fitted vocabularies (a
:class:`~motionwords.daemon.engine.vocabularies.VocabularySet`) and the
:class:`~motionwords.daemon.engine.index.MotionIndex` as plain numeric arrays in
``arrays.npz`` (``np.savez``, read back with ``allow_pickle=False``; no pickle, no
object arrays) and everything else as JSON in ``manifest.json``: the format name
and :data:`FORMAT_VERSION`, the tool version, every array's name, shape and dtype,
the SHA-256 of ``arrays.npz``, the model parameters, and the caller's feature
names, clip list and configuration. Saving is atomic and loading trusts nothing:
any file it cannot fully validate raises :class:`IndexFormatError` naming it.
Building the vocabulary and index lives in ``vocabularies.py`` and ``index.py``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.daemon.engine import index_checks
from motionwords.daemon.engine.index import IndexArrays, MotionIndex
from motionwords.daemon.engine.index_manifest import (
    ARRAYS_FILE,
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_FILE,
    array_specs,
    build_manifest,
    read_blocks,
    read_manifest,
    section,
    tool_version,
)
from motionwords.daemon.engine.poses import PoseSet, encode_poses, load_poses
from motionwords.daemon.engine.vocabularies import Block, VocabularySet
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.safe_files import read_regular

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "ARRAYS_FILE", "MANIFEST_FILE", "LoadedIndex",
           "save_index", "load_index", "tool_version"]

log = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class LoadedIndex:
    """Everything one index directory holds.

    Attributes
    ----------
    vocabulary : VocabularySet
    index : MotionIndex
    feature_names : tuple of str, length n_features
        Feature order of the vocabulary's columns.
    clips : tuple of dict, length n_clips
        The caller's per-clip records (id, file, sha256, label, n_frames, ...).
    config : dict
        The configuration the index was built with.
    manifest : dict
        The whole parsed manifest (tool version, ``extra``, ...).
    """

    vocabulary: VocabularySet
    index: MotionIndex
    feature_names: tuple[str, ...]
    clips: tuple[dict[str, Any], ...]
    config: dict[str, Any]
    manifest: dict[str, Any]
    #: The clips' poses (``poses.npz``) when loaded with ``poses=True`` and the index has them.
    poses: PoseSet | None = None


def save_index(
    path: str | os.PathLike[str],
    vocabulary: VocabularySet | Vocabulary,
    index: MotionIndex,
    *,
    feature_names: list[str] | tuple[str, ...],
    clips: list[dict[str, Any]] | tuple[dict[str, Any], ...],
    config: dict[str, Any],
    extra: dict[str, Any] | None = None,
    poses: PoseSet | None = None,
) -> Path:
    """Write a fitted vocabulary and index to the directory ``path`` (created if needed).

    Every file is first written in full to a temporary name in the directory (and fsync'd),
    then moved into place with ``os.replace``, ``arrays.npz`` first and ``manifest.json`` last.
    A reader therefore sees either the old pair, the new pair, or (after a crash between the
    two moves) a new ``arrays.npz`` whose SHA-256 the old manifest does not match, which
    :func:`load_index` refuses. Existing files are overwritten.

    Parameters
    ----------
    path : path-like
        The index directory.
    vocabulary, index : fitted VocabularySet (or one Vocabulary over every feature), MotionIndex
    feature_names : sequence of str, length n_features
    clips : sequence of dict, length n_clips
        JSON-able per-clip records.
    config : dict
        JSON-able build configuration.
    extra : dict, optional
        Any other JSON-able metadata, stored under ``"extra"``.

    Returns
    -------
    Path
        The index directory.

    Raises
    ------
    ValueError
        If the model is not fitted or the metadata disagree with it or are not JSON-able.
    OSError
        The disk refused (full, read-only): no temporary file is left, and if nothing was
        replaced yet (the usual case: every byte is written before the first replace) the
        old index is untouched.
    """
    directory = Path(path)
    vocabulary = _checked_model(vocabulary, index, feature_names, clips, config, extra)
    arrays, npz_bytes = _npz(vocabulary, index)
    manifest = build_manifest(vocabulary, index, arrays, npz_bytes)
    manifest.update(feature_names=list(feature_names), clips=list(clips), config=config, extra=extra)
    _write_all_atomic(directory, _index_files(directory, npz_bytes, manifest, poses, index.n_clips_))
    log.info("saved index %s: %d clips, %d documents, %d words", directory,
             index.n_clips_, index.n_docs_, index.n_words)
    return directory


def _npz(vocabulary: VocabularySet, index: MotionIndex) -> tuple[dict[str, np.ndarray], bytes]:
    """Every array of the format by its npz key, and ``arrays.npz``'s bytes."""
    arrays = {}
    for key, (_, attr) in array_specs(vocabulary.n_blocks).items():
        block, _, _ = key.partition("_")
        source = index if block == "index" else vocabulary.vocabularies[int(block[len("vocabulary"):] or 0)]
        arrays[key] = getattr(source, attr)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return arrays, buffer.getvalue()


def _index_files(directory: Path, npz_bytes: bytes, manifest: dict[str, Any], poses: PoseSet | None,
                 n_clips: int) -> list[tuple[Path, bytes]]:
    """Every file of the directory in the order they are moved into place: arrays, poses, manifest last."""
    # Optional drawing poses (engine/poses.py), written before the manifest that names them.
    pose_bytes = None
    if poses is not None:
        if poses.n_clips != n_clips:
            raise ValueError(f"poses hold {poses.n_clips} clips; the index {n_clips}")
        pose_bytes, manifest["poses"] = encode_poses(poses)
    try:
        manifest_text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ValueError(f"index metadata is not JSON-able (clips, config or extra): {exc}") from exc
    files = [(directory / ARRAYS_FILE, npz_bytes)]
    if pose_bytes is not None:
        files.append((directory / manifest["poses"]["file"], pose_bytes))
    files.append((directory / MANIFEST_FILE, manifest_text.encode("utf-8")))
    return files


def _checked_model(vocabulary: VocabularySet | Vocabulary, index: MotionIndex,
                   feature_names: list[str] | tuple[str, ...], clips: list[dict[str, Any]] | tuple[dict[str, Any], ...],
                   config: dict[str, Any], extra: dict[str, Any] | None) -> VocabularySet:
    """The vocabulary as a set, after checking that model and metadata agree (ValueError otherwise)."""
    if not (vocabulary.is_fitted and index.is_fitted):
        raise ValueError("save_index needs a fitted Vocabulary and MotionIndex")
    if isinstance(vocabulary, Vocabulary):
        vocabulary = VocabularySet([vocabulary], [Block("all", tuple(range(vocabulary.n_features_in_)))],
                                   vocabulary.n_features_in_)
    if not all(isinstance(n, str) for n in feature_names):
        raise ValueError("feature_names must all be strings")
    if len(feature_names) != vocabulary.n_features_in_:
        raise ValueError(f"{len(feature_names)} feature_names for a vocabulary of "
                         f"{vocabulary.n_features_in_} features")
    if vocabulary.n_words != index.n_words:
        raise ValueError(f"vocabulary has {vocabulary.n_words} words but the index {index.n_words}")
    if len(clips) != index.n_clips_ or not all(isinstance(c, dict) for c in clips):
        raise ValueError(f"clips must be {index.n_clips_} dicts, one per indexed clip; got {len(clips)}")
    if not isinstance(config, dict) or not (extra is None or isinstance(extra, dict)):
        raise ValueError("config (and extra, when given) must be dicts")
    return vocabulary


def _write_all_atomic(directory: Path, files: list[tuple[Path, bytes]]) -> None:
    """Write every file to a temporary name in ``directory`` (fsync'd), then ``os.replace`` each in order.

    Every byte is on disk before the first replace, so a full disk or a read-only folder
    fails before anything in place changes; whatever fails, no temporary file is left.

    Raises
    ------
    OSError
        ``strerror`` says what could not be written; ``filename`` is the target.
    """
    temps: list[tuple[str, Path]] = []
    target, n_replaced = directory, 0
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for target, data in files:
            fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{target.name}.", suffix=".tmp")
            temps.append((tmp, target))
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        for tmp, target in temps:
            os.replace(tmp, target)
            n_replaced += 1
    except OSError as exc:
        done = ("nothing in place was changed" if n_replaced == 0 else
                f"{n_replaced} file(s) were already replaced: the index is refused until it is written again")
        raise OSError(exc.errno, f"cannot write the index ({exc.strerror or exc}); {done}", str(target)) from exc
    finally:
        for tmp, _ in temps:
            Path(tmp).unlink(missing_ok=True)


def load_index(path: str | os.PathLike[str], *, poses: bool = False) -> LoadedIndex:
    """Read and validate an index directory written by :func:`save_index`.

    Checks, in order: both files are regular files of bounded size, opened without
    blocking (see :mod:`~motionwords.daemon.engine.index_checks` for every bound); the
    manifest parses as a JSON object; format name and version; the arrays' declared
    shapes and their total size, before ``arrays.npz`` is read; the SHA-256 of
    ``arrays.npz``; its members (exactly the format's arrays, uncompressed sizes and
    ``.npy`` headers agreeing with the manifest before anything is inflated, none an
    object array); the model parameters and the analysis rate; cross-consistency
    (centroid width equals the number of feature names, one ``n_words`` across
    centroids, idf, stop list and ``indptr``, ``indptr`` monotone ending at nnz, posting
    ids below ``n_docs``, ``doc_clip`` below ``n_clips`` which equals the number of clip
    records, finite values, idf >= 0, no postings for stop words, spans with
    ``0 <= start_s <= end_s``); the clip records (ids, labels, durations) by the wire's
    rules. No path inside the manifest is ever opened. With ``poses=True`` it also
    reads the optional ``poses.npz``
    (:func:`~motionwords.daemon.engine.poses.load_poses` checks it the same way) into
    ``LoadedIndex.poses``; an index without poses loads with ``poses`` None.

    Raises
    ------
    IndexFormatError
        Naming the offending file, for anything missing, corrupt, inconsistent or
        of another format version.
    """
    directory = Path(path)
    manifest_path = directory / MANIFEST_FILE
    manifest = read_manifest(manifest_path)

    def fail(message: str, where: Path | str = manifest_path) -> IndexFormatError:
        return IndexFormatError(message, path=str(where))

    vocab_meta = section(manifest, "vocabulary", fail)
    index_meta = section(manifest, "index", fail)
    feature_names = manifest.get("feature_names")
    if not (isinstance(feature_names, list) and all(isinstance(n, str) for n in feature_names)):
        raise fail("'feature_names' must be a list of strings")
    blocks = read_blocks(manifest, vocab_meta, len(feature_names), fail)
    arrays = _read_arrays(directory / ARRAYS_FILE, manifest, array_specs(len(blocks)), fail)
    clips = manifest.get("clips")
    config = manifest.get("config")
    if not (isinstance(clips, list) and all(isinstance(c, dict) for c in clips)):
        raise fail("'clips' must be a list of objects")
    if not isinstance(config, dict):
        raise fail("'config' must be an object")
    index_checks.check_clips(clips, fail)
    rate_hz = index_checks.check_rate(index_meta.get("rate_hz"), fail)
    prefixes = ["vocabulary_"] + [f"vocabulary{b}_" for b in range(1, len(blocks))]
    _check_consistency(arrays, blocks, prefixes, vocab_meta, index_meta, len(clips), fail)
    vocabulary, index = _model(arrays, blocks, prefixes, len(feature_names), len(clips), rate_hz, index_meta, fail)
    log.info("loaded index %s: %d clips, %d documents, %d words (%d stop words)", directory,
             index.n_clips_, index.n_docs_, index.n_words, int(index.stop_.sum()))
    # Drawing poses are read only on request (the view): the daemon never needs them.
    pose_set = None
    if poses and manifest.get("poses") is not None:
        pose_set = load_poses(directory, manifest["poses"], len(clips))
    return LoadedIndex(vocabulary=vocabulary, index=index, feature_names=tuple(feature_names),
                       clips=tuple(clips), config=config, manifest=manifest, poses=pose_set)


def _model(arrays: dict[str, np.ndarray], blocks: list[tuple[Block, dict[str, Any]]], prefixes: list[str],
           n_features: int, n_clips: int, rate_hz: float, index_meta: dict[str, Any],
           fail: index_checks.Fail) -> tuple[VocabularySet, MotionIndex]:
    """The vocabulary set and the index rebuilt from checked arrays (their own checks as IndexFormatError)."""
    try:
        vocabulary = VocabularySet(
            [Vocabulary.from_arrays(arrays[p + "shift"], arrays[p + "scale"], arrays[p + "centroids"], **params)
             for (_, params), p in zip(blocks, prefixes)],
            [b for b, _ in blocks], n_features)
        index = MotionIndex.from_arrays(
            IndexArrays(idf=arrays["index_idf"], stop=arrays["index_stop"], indptr=arrays["index_indptr"],
                        docs=arrays["index_docs"], weights=arrays["index_weights"],
                        doc_clip=arrays["index_doc_clip"], doc_start_s=arrays["index_doc_start_s"],
                        doc_end_s=arrays["index_doc_end_s"], n_clips=n_clips, rate_hz=rate_hz),
            stop_share=index_meta.get("stop_share", 0.5), idf_variant=index_meta.get("idf", "log"))
    except (ValueError, TypeError) as exc:
        raise fail(f"inconsistent index: {exc}") from exc
    return vocabulary, index


def _read_arrays(arrays_path: Path, manifest: dict[str, Any], specs: dict[str, tuple[str, str]],
                 fail: index_checks.Fail) -> dict[str, np.ndarray]:
    """``arrays.npz``: declared sizes bounded before reading, SHA-256 against the manifest, members checked."""
    declared = index_checks.declared_nbytes(manifest.get("arrays"), specs, fail)
    try:
        npz_bytes = read_regular(arrays_path, declared + index_checks.NPZ_OVERHEAD_BYTES * len(specs))
    except OSError as exc:
        raise fail(f"cannot read the arrays file: {exc.strerror or exc}", arrays_path) from exc
    digest = hashlib.sha256(npz_bytes).hexdigest()
    if digest != manifest.get("arrays_sha256"):
        raise fail(f"SHA-256 is {digest}, the manifest records {manifest.get('arrays_sha256')!r}; "
                   "the arrays file is corrupt or belongs to another manifest", arrays_path)
    return index_checks.read_npz(npz_bytes, manifest["arrays"], specs, fail, str(arrays_path))


def _check_consistency(arrays: dict[str, np.ndarray], blocks: list[tuple[Block, dict[str, Any]]],
                       prefixes: list[str], vocab_meta: dict[str, Any], index_meta: dict[str, Any],
                       n_clips: int, fail: index_checks.Fail) -> None:
    """Shapes across the vocabularies, the index and the records; the posting and span invariants."""
    for (block, _), prefix in zip(blocks, prefixes):
        shape = arrays[prefix + "centroids"].shape
        width = shape[1] if len(shape) == 2 else None
        if width != len(block.columns):
            raise fail(f"{prefix}centroids have {width} features but block {block.name!r} lists "
                       f"{len(block.columns)} columns")
    n_words = sum(arrays[p + "centroids"].shape[0] for p in prefixes)
    if vocab_meta.get("n_words") != n_words:
        raise fail(f"vocabulary n_words={vocab_meta.get('n_words')!r} disagrees with the centroids ({n_words})")
    for key in ("index_idf", "index_stop"):
        if arrays[key].shape != (n_words,):
            raise fail(f"{key} has shape {arrays[key].shape}; the vocabulary has {n_words} words")
    if arrays["index_indptr"].shape != (n_words + 1,):
        raise fail(f"index_indptr has shape {arrays['index_indptr'].shape}; expected ({n_words + 1},)")
    if index_meta.get("n_clips") != n_clips:
        raise fail(f"index has n_clips={index_meta.get('n_clips')!r} but {n_clips} clip records")
    n_docs = arrays["index_doc_clip"].shape[0]
    for key, value in (("n_words", n_words), ("n_docs", n_docs)):
        if index_meta.get(key) != value:
            raise fail(f"index {key}={index_meta.get(key)!r} disagrees with the arrays ({value})")
    index_checks.check_scoring(arrays["index_idf"], arrays["index_stop"], arrays["index_indptr"], fail)
    index_checks.check_spans(arrays["index_doc_start_s"], arrays["index_doc_end_s"], fail)
