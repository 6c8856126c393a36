"""The build's per-file task: one BVH file -> canonical positions (through the parse cache) -> features.

:func:`featurise_batch` is what a runner (``daemon/cluster.py``) runs, in this process, a
process pool or a Dask worker: for each file it reads the bytes (a regular file of bounded
size), parses and maps them through the parse cache (:func:`parse_batch`, entries keyed by
the file's sha256 and the settings that change them, stored by ``parse_cache.py``), then
computes the relational features at the analysis rate (:func:`clip_features`) and the view's
drawing poses, so that the full-rate positions never leave the worker. The features and poses
are kept in the same cache entry with :func:`feature_settings` (every setting and code version
they depend on): a rebuild whose settings match reads them back instead of computing them, and
any other setting recomputes them from the cached positions. A file that fails is a
result with an ``error`` line naming it, never an exception. Turning the results into clips
(labels, ids, checks) is ``build.load_clips``'s; nothing here opens a socket.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from motionwords.daemon import parse_cache
from motionwords.daemon.build_file_hashes import FileHashes, stable_stat
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.features import relational_features, resample
from motionwords.daemon.engine.root_smoothing import smooth_frames, smooth_root_motion
from motionwords.daemon.vocabulary_cache import source_hash
from motionwords.protocol import rigs
from motionwords.protocol.bvh import MAX_BVH_BYTES, parse_bvh, parse_bvh_bytes
from motionwords.protocol.errors import BvhError, MotionwordsError
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.safe_files import read_regular

__all__ = [
    "CACHE_VERSION", "FEATURE_CACHE_VERSION", "FIT_ONLY_SETTINGS", "MAX_ANALYSIS_FRAMES", "default_cache_dir",
    "parse_batch", "read_cached", "naming_file", "clip_features", "feature_settings", "featurise_batch",
    "featurise_cached", "worker_cache_dir",
]

#: Bump when the reader, FK or rig mapping change what a cached clip holds.
CACHE_VERSION = 1
#: Bump when cached features must be recomputed for a reason :func:`feature_settings` cannot see.
FEATURE_CACHE_VERSION = 1
#: ``[build]`` settings that only shape the vocabularies, the index or the run, never a clip's
#: features or poses. Every other setting (including any added later) is part of
#: :func:`feature_settings`, so a new setting can only make the cache miss, never serve stale rows.
FIT_ONLY_SETTINGS = frozenset({
    "n_words", "scaling", "root_weight", "limb_words", "limb_vocab_weight", "root_words", "root_vocab_weight",
    "soft_words", "soft_width", "seed", "max_fit_frames", "kmeans_n_init", "kmeans_init_frames",
    "kmeans_max_iter", "minibatch_above_frames",
    "stop_share", "doc_tf", "segment_window_s", "segment_hop_s", "n_jobs", "strict", "cache_dir",
})
#: Modules whose code computes the cached features and poses: their source is hashed into
#: :func:`feature_settings`, so editing them recomputes the rows instead of serving old ones.
FEATURE_MODULES = ("motionwords.daemon.engine.features", "motionwords.daemon.engine.resample",
                   "motionwords.daemon.engine.root_smoothing", "motionwords.daemon.engine.poses", __name__)
#: Most analysis-rate frames one clip may resample to (about 27 hours at 30 Hz): bounds the
#: memory of a clip whatever its header and ``build.rate_hz`` say.
MAX_ANALYSIS_FRAMES = 3_000_000


def default_cache_dir() -> Path:
    """``$MOTIONWORDS_CACHE``, else ``$XDG_CACHE_HOME/motionwords``, else ``~/.cache/motionwords``."""
    env = os.environ.get("MOTIONWORDS_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "motionwords"


# --------------------------------------------------------------------------- parse

def _cache_key(sha: str, config: BuildConfig) -> str:
    return f"{sha[:32]}-{_settings_key(json.dumps(config.joint_map, sort_keys=True), config.up)}"


@functools.lru_cache(maxsize=64)
def _settings_key(joint_map: str, up: str) -> str:
    """The cache key's settings part (computed once per settings, not once per file)."""
    settings = json.dumps({"v": CACHE_VERSION, "map": json.loads(joint_map), "up": up}, sort_keys=True)
    return hashlib.sha256(settings.encode()).hexdigest()[:12]


def _parse_one(path: str, config: BuildConfig, cache_dir: str | None) -> dict[str, Any]:
    """Parse, map and cache one file; returns metadata and the arrays.

    The file must be a regular file (a FIFO or a device is refused, never waited on) of at
    most ``MAX_BVH_BYTES``. A cache entry is used only if it reads back intact
    (:func:`parse_cache.read_entry`); a cache that cannot be written is skipped.
    """
    r = _read_or_parse(path, config, cache_dir)
    if not r["cached"] and r["cache"]:
        parse_cache.write_entry(r["cache"], r["arrays"])
    return r


def _read_or_parse(path: str, config: BuildConfig, cache_dir: str | None) -> dict[str, Any]:
    """:func:`_parse_one` without writing the entry: ``cache`` names it ("" without a cache)."""
    taken_ns = time.time_ns()
    before = os.stat(path)
    data = read_regular(path, MAX_BVH_BYTES)
    sha = hashlib.sha256(data).hexdigest()
    stat = stable_stat(before, path, taken_ns)  # for build_file_hashes.py: this stat is that of these bytes
    cache_file = Path(cache_dir) / f"{_cache_key(sha, config)}.npz" if cache_dir else None
    if cache_file is not None:
        cached = parse_cache.read_entry(cache_file)
        if cached is not None:
            return {"file": path, "sha256": sha, "stat": stat, "cache": str(cache_file), "arrays": cached,
                    "cached": True}
    if data.isascii():  # every BVH file seen so far: parsed as bytes, no decode and re-encode
        motion = parse_bvh_bytes(data, path=path)
    else:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
        motion = parse_bvh(text, path=path)
    positions = forward_kinematics(motion)
    mapping = rigs.map_joints(motion.skeleton.names, overrides=config.joint_map or None, path=path)
    canonical = positions[:, mapping.indices]
    up = rigs.detect_up_axis(canonical) if config.up == "auto" else config.up
    canonical = rigs.to_y_up(canonical, up).astype(np.float32)
    arrays = {
        "positions": canonical,
        "frame_time_s": np.float64(motion.frame_time_s),
        "rig": np.str_(mapping.scheme),
        "up": np.str_(up),
        "n_source_frames": np.int64(motion.n_frames),
    }
    return {"file": path, "sha256": sha, "stat": stat, "cache": str(cache_file or ""), "arrays": arrays,
            "cached": False}


def parse_batch(paths: list[str], config: BuildConfig, cache_dir: str | None) -> list[dict[str, Any]]:
    """Parse each path through the cache; a file that fails gives ``{"file", "error"}``."""
    return [_guarded(_parse_one, path, config, cache_dir) for path in paths]


def _guarded(parse: Any, path: str, config: BuildConfig, cache_dir: str | None) -> dict[str, Any]:
    """``parse(path, config, cache_dir)``, or ``{"file", "error"}`` naming the file when it fails."""
    try:
        result: dict[str, Any] = parse(path, config, cache_dir)
        return result
    except OSError as exc:
        return {"file": path, "error": naming_file(path, f"cannot read the file: {exc.strerror or exc}")}
    except (MotionwordsError, ValueError) as exc:
        return {"file": path, "error": naming_file(path, str(exc))}


def naming_file(path: str, message: str) -> str:
    """``message`` as a one-line error that names ``path`` (prefixed unless it already starts with it)."""
    message = " ".join(str(message).split())
    return message if message.startswith(str(path)) else f"{path}: {message}"


def read_cached(result: dict[str, Any]) -> dict[str, Any]:
    """The arrays of a :func:`parse_batch` result (they travel with it; the cache was read there)."""
    if "arrays" in result:
        return result["arrays"]
    cached = parse_cache.read_entry(result["cache"])
    if cached is None:
        raise BvhError(f"parse cache entry {result['cache']} is missing or damaged; build again",
                       path=result["file"])
    return cached


# --------------------------------------------------------------------------- features

def clip_features(positions: np.ndarray, frame_time_s: float, rate_hz: float) -> np.ndarray:
    """Relational features of canonical positions sampled every ``frame_time_s``, at ``rate_hz``.

    Parameters
    ----------
    positions : float (n_frames, 15, 3)
        Canonical joints, Y-up, any unit.
    frame_time_s : float
        Seconds between source frames.
    rate_hz : float
        Analysis rate.

    Returns
    -------
    float32 (n_out, n_features)

    Raises
    ------
    ValueError
        The clip would resample to more than ``MAX_ANALYSIS_FRAMES`` frames (checked
        before any work), or the resampler's own checks.
    """
    n_out = math.floor(max(positions.shape[0] - 1, 0) * float(frame_time_s) * float(rate_hz)) + 1
    if not math.isfinite(frame_time_s) or n_out > MAX_ANALYSIS_FRAMES:
        raise ValueError(f"{positions.shape[0]} frames every {frame_time_s!r} s would resample to "
                         f"{n_out} frames at {rate_hz} Hz; at most {MAX_ANALYSIS_FRAMES} are allowed")
    times = np.arange(positions.shape[0], dtype=np.float64) * frame_time_s
    grid, _ = resample(positions, times, rate_hz)
    return relational_features(grid, rate_hz)


def featurise_batch(paths: list[str], config: BuildConfig, cache_dir: str | None) -> list[dict[str, Any]]:
    """Parse (through the parse cache), map and featurise files: the build's per-file task.

    Runs wherever the runner puts it. ``cache_dir`` is the client's; with the default
    ``build.cache_dir = ""`` each worker uses its own default cache folder instead. An entry
    whose ``feature_settings`` equal :func:`feature_settings` gives its features and poses
    as they are; otherwise they are computed and stored in the entry (one write per file).

    Returns
    -------
    list of dict
        Per file: ``file``, ``sha256``, ``stat`` (the file's stat key, unchanged across the
        read that hashed it, or None: ``build_file_hashes.py``), ``cached`` (positions from the cache),
        ``features_cached`` (features and poses too), ``arrays`` (``frame_time_s``, ``rig``,
        ``up``, ``n_source_frames``), ``features`` float32 (n_frames, 41) at
        ``config.rate_hz``, ``poses`` (or None) and ``seconds`` (``parse``: read, hash and
        parse or cache read; ``features``: features and poses, and the entry's write; this
        worker's wall time); or ``file`` and ``error`` (a message) for a file that failed.
    """
    cache_dir = worker_cache_dir(config, cache_dir)
    settings = feature_settings(config)
    out = []
    for path in paths:
        t_start = time.perf_counter()
        r = _guarded(_read_or_parse, path, config, cache_dir)
        t_parsed = time.perf_counter()
        if "error" in r:
            out.append(r)
            continue
        arrays = r["arrays"]
        reuse = str(arrays.get("feature_settings", "")) == settings
        try:
            features, poses = _cached_rows(arrays, config) if reuse else _feature_rows(arrays, config)
        except (MotionwordsError, ValueError) as exc:
            out.append({"file": r["file"], "error": str(exc)})
            continue
        if r["cache"] and not reuse:
            parse_cache.write_entry(r["cache"], {
                **{k: arrays[k] for k in parse_cache.ENTRY_KEYS}, "features": features,
                "poses": np.zeros((0, 15, 3), np.float16) if poses is None else poses,
                "feature_settings": np.str_(settings)})
        out.append(_result(r, features, poses, reuse, t_parsed - t_start, time.perf_counter() - t_parsed))
    return out


def worker_cache_dir(config: BuildConfig, cache_dir: str | None) -> str | None:
    """The parse cache folder a task uses: the client's, or with ``build.cache_dir = ""`` this machine's default."""
    return str(default_cache_dir() / "clips") if cache_dir is not None and not config.cache_dir else cache_dir


def featurise_cached(path: str, config: BuildConfig, cache_dir: str | None, settings: str,
                     hashes: FileHashes | None = None) -> dict[str, Any] | None:
    """:func:`featurise_batch`'s result for ``path`` when its cache entry holds the features of ``settings``, else None.

    ``settings`` is :func:`feature_settings` of ``config``. Nothing is parsed or written: a
    file that cannot be read, an absent or damaged entry (deleted, as every read does) or
    one with other feature settings is None, for :func:`featurise_batch` to do. ``hashes``:
    the files' known SHA-256s (``build_file_hashes.py``; an unchanged file is not read), and
    where this one's is recorded when it is read.
    """
    cache_dir = worker_cache_dir(config, cache_dir)
    if cache_dir is None:
        return None
    t_start = time.perf_counter()
    sha = hashes.known(path) if hashes is not None else None
    if sha is None:
        try:
            taken_ns = time.time_ns()
            before = os.stat(path)
            data = read_regular(path, MAX_BVH_BYTES)
        except OSError:
            return None
        sha = hashlib.sha256(data).hexdigest()
        if hashes is not None:
            hashes.record(path, stable_stat(before, path, taken_ns), sha)
    arrays = parse_cache.read_entry(Path(cache_dir) / f"{_cache_key(sha, config)}.npz")
    t_parsed = time.perf_counter()
    if arrays is None or str(arrays.get("feature_settings", "")) != settings:
        return None
    features, poses = _cached_rows(arrays, config)
    return _result({"file": path, "sha256": sha, "cached": True, "arrays": arrays}, features, poses, True,
                   t_parsed - t_start, time.perf_counter() - t_parsed)


def _result(r: dict[str, Any], features: np.ndarray, poses: np.ndarray | None, reuse: bool, parse_s: float,
            features_s: float) -> dict[str, Any]:
    """One file's entry of :func:`featurise_batch`'s list."""
    meta = {k: r["arrays"][k] for k in parse_cache.ENTRY_KEYS if k != "positions"}
    return {"file": r["file"], "sha256": r["sha256"], "stat": r.get("stat"), "cached": r["cached"],
            "features_cached": reuse, "arrays": meta, "features": features, "poses": poses,
            "seconds": {"parse": parse_s, "features": features_s}}


def _feature_rows(arrays: dict[str, Any], config: BuildConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """A parsed clip's features and drawing poses (None when ``build.pose_rate_hz`` is 0)."""
    from motionwords.daemon.engine.poses import clip_poses

    features = clip_features(arrays["positions"], float(arrays["frame_time_s"]), config.rate_hz)
    # build.root_smooth_s (engine/root_smoothing.py; 0 returns the features themselves).
    features = smooth_root_motion(features, smooth_frames(config.root_smooth_s, config.rate_hz))
    # The view's drawing poses (engine/poses.py, build.pose_rate_hz; 0 = none), made
    # here so the full-rate positions never leave the worker.
    poses = (clip_poses(arrays["positions"], float(arrays["frame_time_s"]), config.pose_rate_hz)
             if config.pose_rate_hz else None)
    return features, poses


def _cached_rows(arrays: dict[str, Any], config: BuildConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """The features and poses a cache entry holds (made with this ``config``'s feature settings)."""
    return arrays["features"], (arrays["poses"] if config.pose_rate_hz else None)


def feature_settings(config: BuildConfig) -> str:
    """Everything a clip's cached features and poses depend on besides the file, as JSON text.

    Every ``[build]`` setting but :data:`FIT_ONLY_SETTINGS`, :data:`FEATURE_CACHE_VERSION`,
    the numpy version and a hash of the source of :data:`FEATURE_MODULES`: an entry is reused
    only when all of it is equal, so a changed setting or feature code recomputes the rows.
    """
    settings: dict[str, Any] = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                                if f.name not in FIT_ONLY_SETTINGS}
    settings.update(v=FEATURE_CACHE_VERSION, numpy=np.__version__, code=_feature_code_hash())
    return json.dumps(settings, sort_keys=True)


@functools.cache
def _feature_code_hash() -> str:
    return source_hash(FEATURE_MODULES, ())
