"""Library build: BVH files -> clips -> vocabularies and index -> index directory.

This module composes the engine for offline work: it finds files, reads labels, runs the
per-file task (``parse_files.featurise_batch``: parse through the parse cache, map the rig,
compute relational features at the analysis rate) on a runner (``cluster.py``: this process,
a process pool or Dask), turns the results into :class:`ClipData` (labels, unique ids,
checks), fits the vocabularies and the index (:func:`fit_library`, ``build_fit.py``; read back from
the build cache when unchanged, ``fit_library_cached``) and saves them. The parse stage is
``build_parse.featurise_files``. A bad file is reported and skipped (``strict`` makes it
fatal). The numeric work itself lives in ``motionwords.daemon.engine``; nothing here opens a socket.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from motionwords.daemon.build_fit import fit_library, fit_library_cached, vocabulary_blocks, word_counts
from motionwords.daemon.build_order_cache import cached_order
from motionwords.daemon.build_parse import featurise_files, fit_cache_folder
from motionwords.daemon.config import BuildConfig, config_to_dict
from motionwords.daemon.engine.features import FEATURE_NAMES
from motionwords.daemon.engine.index_checks import MAX_CLIP_NAME_LEN
from motionwords.daemon.engine.order import OrderReranker, RerankParams
from motionwords.daemon.engine.order_store import ORDER_FILE, save_order
from motionwords.daemon.engine.poses import PoseSet
from motionwords.daemon.engine.store import save_index
from motionwords.daemon.parse_files import default_cache_dir, naming_file
from motionwords.protocol.bvh import find_bvh_files, scan_bvh_paths
from motionwords.protocol.errors import MotionwordsError
from motionwords.protocol.fields import NOT_PRINTABLE, is_printable

__all__ = ["ClipData", "BuildFailure", "BuildSummary", "find_bvh_files", "read_labels", "load_clips",
           "featurise_files", "vocabulary_blocks", "fit_library", "word_counts", "build_index"]


@dataclass(frozen=True, slots=True, eq=False)
class ClipData:
    """One library or query clip after parsing, mapping and feature extraction.

    Attributes
    ----------
    id : str
        Unique clip id (file stem, suffixed when two files share a stem).
    file : str
        Source path as given.
    sha256 : str
        Of the file's bytes.
    label : str or None
        From the labels CSV (metadata only: never used for ranking).
    meta : dict
        The other columns of the labels CSV for this file.
    rig : str
        Naming scheme detected (or "override").
    up : str
        Up axis of the file ("y", "z", ...).
    source_rate_hz : float
        1 / Frame Time of the file.
    n_source_frames : int
    features : float32 (n_frames, n_features)
        Relational features at the analysis rate.
    """

    id: str
    file: str
    sha256: str
    label: str | None
    meta: dict[str, str]
    rig: str
    up: str
    source_rate_hz: float
    n_source_frames: int
    features: np.ndarray
    #: float16 (n_poses, 15, 3) drawing poses (engine/poses.py), None when build.pose_rate_hz = 0.
    poses: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])

    def describe(self, rate_hz: float) -> dict[str, Any]:
        """JSON-able metadata stored in the index manifest."""
        return {
            "id": self.id, "file": self.file, "sha256": self.sha256, "label": self.label,
            "meta": self.meta, "rig": self.rig, "up": self.up, "source_rate_hz": self.source_rate_hz,
            "n_source_frames": self.n_source_frames, "n_frames": self.n_frames,
            "duration_s": self.n_frames / rate_hz,
        }


@dataclass(frozen=True, slots=True)
class BuildFailure:
    """A file (or a named path) that could not be used, and why.

    ``error`` is a whole one-line message that names the file (``"<file>: <reason>"``).
    """

    file: str
    error: str


@dataclass
class BuildSummary:
    """What a build did: counts and seconds per stage."""

    n_files: int = 0
    n_clips: int = 0
    n_frames: int = 0
    n_words: int = 0
    vocabularies: str = ""
    n_stop_words: int = 0
    n_docs: int = 0
    n_cached: int = 0
    #: Clips whose features and poses came from the parse cache too (``parse_files.feature_settings`` equal).
    n_features_cached: int = 0
    failures: list[BuildFailure] = field(default_factory=list)
    #: The fit stages read from the build cache: ``vocabulary`` (``daemon/vocabulary_cache.py``),
    #: ``index`` (``daemon/build_index_cache.py``), ``order`` (``daemon/build_order_cache.py``).
    cached_stages: list[str] = field(default_factory=list)
    #: Seconds per stage: ``parse+features``, ``vocabulary+index`` (split in :attr:`fit_seconds`),
    #: ``save``, ``order`` (the order re-ranker's fit, 0 without it).
    seconds: dict[str, float] = field(default_factory=dict)
    #: ``vocabulary+index`` split: ``vocabulary`` (k-means or the cache), ``words``, ``index``.
    fit_seconds: dict[str, float] = field(default_factory=dict)
    #: Seconds the workers spent, summed over files: ``parse`` (read + parse or cache read), ``features``.
    worker_seconds: dict[str, float] = field(default_factory=dict)

    def report(self) -> str:
        def stage(name: str, seconds: float) -> str:
            return f"{name} {seconds:.2f}s" + (" cached" if name in self.cached_stages else "")

        split = ", ".join(stage(k, v) for k, v in self.fit_seconds.items())
        stages = ", ".join(stage(k, v) + (f" ({split})" if k == "vocabulary+index" and split else "")
                           for k, v in self.seconds.items())
        lines = [
            f"clips {self.n_clips} (of {self.n_files} files; {self.n_cached} from cache), "
            f"frames {self.n_frames}, words {self.n_words}{self.vocabularies}, stop words {self.n_stop_words}, "
            f"documents {self.n_docs}",
            f"time: {stages}",
        ]
        if self.failures:
            lines.append(f"{len(self.failures)} file(s) skipped:")
            lines.extend(f"  {f.error}" for f in self.failures)
        return "\n".join(lines)


# --------------------------------------------------------------------------- inputs

def read_labels(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """Read a labels CSV (``file,label,...``) into ``{file name: {column: value}}``.

    The first column names the file (matched by its base name); ``label`` is the category.

    Raises
    ------
    MotionwordsError
        Missing file, no header, or no ``label`` column.
    """
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise MotionwordsError(f"cannot read labels {path}: {exc.strerror}") from exc
    if not rows or "label" not in rows[0]:
        raise MotionwordsError(f"labels {path}: the header must name a 'label' column, got {rows[:1]}")
    header = rows[0]
    out = {}
    for row in rows[1:]:
        if row:
            out[Path(row[0]).name] = dict(zip(header[1:], row[1:]))
    return out


# --------------------------------------------------------------------------- clips

def load_clips(
    paths: Iterable[str | os.PathLike[str]],
    config: BuildConfig,
    *,
    labels: dict[str, dict[str, str]] | None = None,
    progress: TextIO | None = sys.stderr,
    use_cache: bool = True,
    summary: BuildSummary | None = None,
    scheduler: str | None = None,
) -> tuple[list[ClipData], list[BuildFailure]]:
    """Parse, map and featurise files, in parallel; bad files are returned as failures.

    With ``config.strict`` the first failure raises instead. ``scheduler`` is a Dask
    scheduler address or ``local``/``pool``/``serial`` (see ``cluster.open_runner``).
    """
    files = [str(p) for p in paths]
    cache_dir = (str(Path(config.cache_dir) if config.cache_dir else default_cache_dir() / "clips")
                 if use_cache else None)
    results = featurise_files(files, config, cache_dir, progress=progress, scheduler=scheduler)
    clips: list[ClipData] = []
    failures: list[BuildFailure] = []
    used_ids: set[str] = set()
    for path in files:
        r = results[path]
        if summary is not None and "error" not in r:
            summary.n_cached += bool(r.get("cached"))
            summary.n_features_cached += bool(r.get("features_cached"))
            for stage, s in r.get("seconds", {}).items():
                summary.worker_seconds[stage] = summary.worker_seconds.get(stage, 0.0) + s
        row = dict((labels or {}).get(Path(path).name, {}))
        label = row.pop("label", None) or None
        problem = r.get("error") or _unusable(r["features"], label, config.rate_hz)
        if problem:
            failure = BuildFailure(path, naming_file(path, problem))
            if config.strict:
                raise MotionwordsError(failure.error)
            failures.append(failure)
            continue
        clip_id = _clip_id(Path(path).stem, used_ids)
        used_ids.add(clip_id)
        arrays = r["arrays"]
        clips.append(ClipData(
            id=clip_id, file=path, sha256=r["sha256"], label=label, meta=row,
            rig=str(arrays["rig"]), up=str(arrays["up"]),
            source_rate_hz=1.0 / float(arrays["frame_time_s"]),
            n_source_frames=int(arrays["n_source_frames"]), features=r["features"], poses=r.get("poses"),
        ))
    return clips, failures


def _unusable(features: np.ndarray, label: str | None, rate_hz: float) -> str:
    """Why a parsed clip cannot join the library ("" if it can): too short, or a label the wire refuses."""
    if features.shape[0] < 2:
        return f"too short: {features.shape[0]} frame(s) at {rate_hz} Hz"
    if label is not None and (len(label) > MAX_CLIP_NAME_LEN or not is_printable(label)):
        return (f"label {label!r:.60} must be printable and at most {MAX_CLIP_NAME_LEN} characters "
                "(the wire's names)")
    return ""


def _clip_id(stem: str, used: set[str]) -> str:
    """A unique id from a file stem, valid on the wire: printable, at most MAX_CLIP_NAME_LEN characters.

    >>> _clip_id("walk", {"walk", "walk~2"}), _clip_id("a\\nb", set()), len(_clip_id("x" * 300, set()))
    ('walk~3', 'a_b', 128)
    """
    base = NOT_PRINTABLE.sub("_", stem)[:MAX_CLIP_NAME_LEN] or "clip"
    clip_id, k = base, 2
    while clip_id in used:
        suffix = f"~{k}"
        clip_id, k = base[:MAX_CLIP_NAME_LEN - len(suffix)] + suffix, k + 1
    return clip_id


# --------------------------------------------------------------------------- fit and save
# vocabulary_blocks, fit_library and word_counts live in build_fit.py (imported above, and
# exported from here as before).

def build_index(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: BuildConfig,
    *,
    labels_csv: str | os.PathLike[str] | None = None,
    progress: TextIO | None = sys.stderr,
    use_cache: bool = True,
    scheduler: str | None = None,
    rerank: RerankParams | None = None,
) -> BuildSummary:
    """Build an index directory from BVH files and folders; returns what it did.

    ``rerank`` with ``method = "order"`` also writes the order re-ranker's ``order.npz``
    beside the index (``engine/order.py``); otherwise a stale one is removed.

    ``scheduler``: where the per-file work runs (a Dask address, ``local``, ``pool``,
    ``serial``; default ``$MOTIONWORDS_SCHEDULER`` or automatic, see ``cluster.open_runner``).
    """
    summary = BuildSummary()
    t0 = time.perf_counter()
    # A named path that yields no recording (missing, an empty folder, a looping link, a
    # FIFO) is reported and skipped like a bad file inside a folder (build.strict: fatal).
    files, problems = scan_bvh_paths(list(paths))
    if problems and config.strict:
        raise problems[0]
    labels = read_labels(labels_csv) if labels_csv else None
    summary.n_files = len(files)
    clips, failures = load_clips(files, config, labels=labels, progress=progress,
                                 use_cache=use_cache, summary=summary, scheduler=scheduler)
    summary.failures = [BuildFailure(p.path or "", str(p)) for p in problems] + failures
    if not clips and summary.failures:
        raise MotionwordsError(f"no usable clips to build an index from: {len(summary.failures)} skipped, "
                               f"the first {summary.failures[0].error}")
    t1 = time.perf_counter()
    stats: dict[str, Any] = {}
    vocabulary_cache = fit_cache_folder(config) if use_cache else None
    vocabulary, index = fit_library_cached(clips, config, vocabulary_cache, stats)
    t2 = time.perf_counter()
    poses = None
    clip_poses = [c.poses for c in clips if c.poses is not None]
    if config.pose_rate_hz and len(clip_poses) == len(clips):
        poses = PoseSet.from_clips(clip_poses, config.pose_rate_hz)
    save_index(out_dir, vocabulary, index, feature_names=list(FEATURE_NAMES),
               clips=[c.describe(config.rate_hz) for c in clips], config=config_to_dict(config), poses=poses)
    t3 = time.perf_counter()
    if _write_order(out_dir, clips, config.rate_hz, rerank, vocabulary_cache):
        stats["cached"].append("order")
    t4 = time.perf_counter()
    summary.n_clips = len(clips)
    summary.n_frames = int(sum(c.n_frames for c in clips))
    summary.n_words = vocabulary.n_words
    summary.vocabularies = " (" + " + ".join(
        f"{b.name} {v.n_words}" for b, v in zip(vocabulary.blocks, vocabulary.vocabularies)) + ")"
    summary.n_stop_words = int(np.count_nonzero(index.stop_))
    summary.n_docs = int(index.n_docs_)
    summary.cached_stages = stats.pop("cached")
    summary.fit_seconds = stats
    summary.seconds = {"parse+features": t1 - t0, "vocabulary+index": t2 - t1, "save": t3 - t2, "order": t4 - t3}
    return summary


def _write_order(out_dir: str | os.PathLike[str], clips: list[ClipData], rate_hz: float,
                 rerank: RerankParams | None, cache: Path | None) -> bool:
    """The order re-ranker's ``order.npz`` beside the index (``rerank.method = "order"``), else none.

    The same bytes come from the build cache when the rows, settings and index are unchanged
    (``build_order_cache.py``): True then.
    """
    if rerank is None or rerank.method != "order":
        (Path(out_dir) / ORDER_FILE).unlink(missing_ok=True)
        return False
    features = [c.features for c in clips]
    return cached_order(cache, out_dir, features, rerank, rate_hz,
                        lambda: save_order(out_dir, OrderReranker(rerank, rate_hz).fit(features)))
