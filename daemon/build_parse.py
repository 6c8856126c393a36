"""The build's parse stage: every file through the parse cache and the runner, cached clips read here first.

:func:`featurise_files` is ``build.load_clips``'s first step: it runs
``parse_files.featurise_batch`` over the files on a runner (``cluster.open_runner``: this
process, the process pool or Dask). With the automatic runner and a parse cache it first
reads, in this process and on a few threads, every file whose cache entry holds its features
(``parse_files.featurise_cached``; an unchanged file's SHA-256 comes from
``build_file_hashes.py`` without reading it), so that a cached build starts no worker and
ships no rows between processes; the others go to the runner. The results are the same
either way. Nothing here opens a socket.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TextIO

from motionwords.daemon import cluster
from motionwords.daemon.build_file_hashes import FileHashes
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.parse_files import default_cache_dir, feature_settings, featurise_batch, featurise_cached
from motionwords.daemon.progress import Progress
from motionwords.daemon.vocabulary_cache import FOLDER as VOCABULARY_FOLDER
from motionwords.daemon.vocabulary_threads import default_fit_workers

__all__ = ["PROBE_MISSES", "featurise_files", "fit_cache_folder"]


#: A build with the automatic runner first reads the parse cache in this process: the clips
#: whose features are cached cost a read and a hash there, far less than a worker's start and
#: the trip of their rows back; the others go to the runner. When this many files at the start
#: all miss, the build is taken as cold and every file goes to the runner.
PROBE_MISSES = 8


def featurise_files(files: list[str], config: BuildConfig, cache_dir: str | None, *,
                    progress: TextIO | None = sys.stderr, scheduler: str | None = None) -> dict[str, dict[str, Any]]:
    """Run ``parse_files.featurise_batch`` over ``files`` on a runner; its results keyed by file.

    Where the task runs (this process, the process pool or Dask) is the runner's choice
    (``cluster.open_runner``); the task and its result are the same everywhere. With the
    automatic runner (no ``scheduler``, no ``$MOTIONWORDS_SCHEDULER``) and a parse cache, the
    files whose cache entries hold their features are read here first
    (``parse_files.featurise_cached``, :data:`PROBE_MISSES`), with the same results.
    """
    results: dict[str, dict[str, Any]] = {}
    chosen = scheduler if scheduler is not None else os.environ.get(cluster.SCHEDULER_ENV, "")
    local = cache_dir is not None and chosen.strip() in ("", "auto")
    hashes = FileHashes(fit_cache_folder(config) if local else None)
    with Progress(len(files), "files parsed", progress) as bar:
        pending = _read_cached(files, config, cache_dir, hashes, results, bar) if local and cache_dir else files
        if pending:
            with cluster.open_runner(scheduler, n_jobs=config.n_jobs, n_tasks=len(pending),
                                     serial=cache_dir is None) as runner:
                for batch_results in runner.map(featurise_batch, cluster.batches_of(pending, runner.n_workers),
                                                config, cache_dir):
                    for r in batch_results:
                        results[r["file"]] = r
                        if "error" not in r:
                            hashes.record(r["file"], r.get("stat"), r["sha256"])
                    bar.advance(len(batch_results))
    hashes.save()
    return results


def _read_cached(files: list[str], config: BuildConfig, cache_dir: str, hashes: FileHashes,
                 results: dict[str, dict[str, Any]], bar: Progress) -> list[str]:
    """Put the results of the files whose cached features are usable in ``results``; the others, in order.

    A file whose SHA-256 ``hashes`` knows (its stat unchanged) is not read. The first
    :data:`PROBE_MISSES` files are read one by one (all of them missing: every file
    is returned); the rest on ``build.n_jobs`` threads (reads and hashes leave the GIL), the
    results taken in file order.
    """
    settings = feature_settings(config)
    head = files[:PROBE_MISSES]
    found = [featurise_cached(path, config, cache_dir, settings, hashes) for path in head]
    if len(files) > len(head) and len(head) == PROBE_MISSES and all(r is None for r in found):
        return files  # a cold build: the runner does them all
    rest = files[len(head):]
    workers = min(config.n_jobs or default_fit_workers(), max(1, len(rest)))
    with ThreadPoolExecutor(workers) as pool:
        found += pool.map(lambda path: featurise_cached(path, config, cache_dir, settings, hashes), rest)
    pending = []
    for path, r in zip(files, found):
        if r is None:
            pending.append(path)
        else:
            results[path] = r
            bar.advance(1)
    return pending


def fit_cache_folder(config: BuildConfig) -> Path:
    """The folder of the vocabulary, index and order caches and the file hashes: ``vocabularies`` in the cache."""
    return (Path(config.cache_dir) if config.cache_dir else default_cache_dir()) / VOCABULARY_FOLDER
