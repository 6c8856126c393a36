"""Offline retrieval evaluation of motion words (query by example), with a DTW baseline.

Each labelled clip queries a library and the ranking is scored against the labels (metrics in
``retrieval_metrics.py``, the printed table, plots and JSON in ``eval_report.py``): average
precision (AP) per query, its mean (MAP), precision at 10 and a top-10 error matrix, plus the
time of each query. Two protocols: leave-one-out (the index is built on every clip and each
query excludes its own clip) and hold-out by a metadata column (``style``: the library is the
clips of the other styles, vocabulary and index fitted on them alone, which is what a live
stage sees). Labels only decide relevance; they never reach the ranking. The DTW baseline
ranks the same clips by dynamic time warping over the same 41-D features. Parsing and feature
extraction come from ``motionwords.daemon.build``; nothing here opens a socket.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from motionwords.clients import command
from motionwords.clients.eval_dtw import evaluate_dtw
from motionwords.clients.eval_folds import Fold, Ranking, make_folds, run_folds, summarise
from motionwords.clients.eval_report import format_report, write_json, write_plots
from motionwords.clients.retrieval_metrics import (
    RECALL_LEVELS,
    average_precision,
    category_means,
    interpolated_precision,
    mean_average_precision,
    precision_at_k,
    precision_recall,
    top_k_error_matrix,
)
from motionwords.daemon.build import fit_library, word_counts
from motionwords.daemon.config import BuildConfig, config_to_dict
from motionwords.daemon.engine.order import RerankParams, make_reranker
from motionwords.protocol.errors import MotionwordsError, UsageError

__all__ = [
    "RECALL_LEVELS", "average_precision", "precision_at_k", "precision_recall",
    "interpolated_precision", "category_means", "mean_average_precision", "top_k_error_matrix",
    "evaluate_vsm", "evaluate_dtw", "run_eval", "format_report", "write_plots",
    "add_arguments", "run", "main",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- motion words

def evaluate_vsm(
    clips: Sequence[Any],
    config: BuildConfig | None = None,
    min_per_category: int = 3,
    top_k: int | None = None,
    *,
    holdout_column: str | None = None,
    progress: TextIO | None = None,
    runner: Any = None,
    rerank: RerankParams | None = None,
) -> dict[str, Any]:
    """Retrieval quality and query time of the motion-word index (query by example).

    Leave-one-out (``holdout_column=None``): one vocabulary and index over all clips; each
    clip of a category with at least ``min_per_category`` clips queries it with its own
    word sequence, its own clip excluded (``exclude_clip``), and the ranking runs over all
    other clips. Hold-out: for each value ``s`` of ``clip.meta[holdout_column]`` the
    vocabulary and index are fitted on the other clips only and the clips of ``s`` query
    them; MAP and P@10 are the mean over values of each value's mean.

    Parameters
    ----------
    clips : sequence of ClipData-like
        Objects with ``id``, ``label`` (str or None), ``meta`` (dict) and ``features``
        float32 (n_frames, 41) at ``config.rate_hz``.
    config : BuildConfig or None
        Vocabulary and index settings; defaults to ``BuildConfig()``.
    min_per_category : int
        Categories with fewer labelled clips (in the whole set) do not query.
    top_k : int or None
        Results per query; ``None`` ranks every other clip (clips scoring 0 follow the
        hits in clip order). With a cut-off, AP counts unreached relevant clips as misses.
    holdout_column : str or None
        Meta column held out (e.g. ``"style"``).
    progress : text stream or None
        Progress bar destination.
    runner : motionwords.daemon.cluster.Runner or None
        Where the folds run (one task per fold: its fit and its queries); ``None``: here.
    rerank : RerankParams or None
        ``[rerank]``: with a method other than ``"none"`` each fold also fits that re-ranker
        on its library and re-orders every query's top candidates, as ``motionwords query``
        does (the query time then includes the re-rank).

    Returns
    -------
    dict
        ``map``, ``p_at_10``, ``per_category_ap``, ``query_us`` (median, p95, mean
        microseconds of each ``MotionIndex.query`` call alone: words are computed before
        the clock starts, as for a live window), ``error_matrix``, ``pr_curve``, ``folds``,
        ``queries``.
    """
    config = config or BuildConfig()
    folds = make_folds(clips, min_per_category, holdout_column)
    result = summarise(clips, run_folds(clips, folds, _rank_vsm, (config, top_k, rerank), progress, "vsm", runner))
    result["settings"] = config_to_dict(config)
    result["rerank"] = rerank.method if rerank is not None else "none"
    return result


def _rank_vsm(fold: Fold, clips: Sequence[Any], config: BuildConfig,
              top_k: int | None, rerank: RerankParams | None = None) -> Ranking:
    """One fold by the motion-word index: fit on its library, rank its queries (a task)."""
    library = [clips[i] for i in fold.library]
    vocabulary, index, _ = fit_library(library, config)
    reranker = make_reranker(rerank, [c.features for c in library], config.rate_hz) if rerank else None
    position = {c: p for p, c in enumerate(fold.library)}
    out = []
    for q in fold.queries:
        exclude = position[q] if fold.leave_one_out else None
        counts = word_counts(vocabulary, clips[q].features, config)
        # The clock covers the index alone: words are known before a live window asks.
        t0 = time.perf_counter_ns()
        hits = index.hits_from_scores(index.score_counts(counts), top_k, exclude)
        order = [h.clip for h in hits]
        if reranker is not None and order:
            ranked, _ = reranker.rerank(clips[q].features, order, [h.score for h in hits])
            order = [int(c) for c in ranked]
        us = (time.perf_counter_ns() - t0) / 1e3
        if top_k is None:
            seen = set(order) | ({exclude} if exclude is not None else set())
            order += [p for p in range(len(library)) if p not in seen]
        out.append((q, np.asarray(order, dtype=np.int64), us))
    return out


# --------------------------------------------------------------------------- run and report

def run_eval(dataset_dir: str | os.PathLike[str], labels_csv: str | os.PathLike[str] | None = None, *,
             baseline: str | None = None, config: BuildConfig | None = None, min_per_category: int = 3,
             holdout_column: str | None = None, plots_dir: str | os.PathLike[str] | None = None,
             json_out: str | os.PathLike[str] | None = None, stream: TextIO | None = sys.stdout,
             progress: TextIO | None = sys.stderr, dtw_band: int | float | None = 0.1, dtw_step: int = 1,
             scheduler: str | None = None, rerank: RerankParams | None = None) -> dict[str, Any]:
    """Evaluate a labelled BVH folder: load, evaluate VSM (and DTW), print, plot, save.

    Parameters
    ----------
    dataset_dir : path
        Folder of BVH files (searched recursively).
    labels_csv : path or None
        ``file,label,...`` CSV; defaults to ``dataset_dir/labels.csv``.
    baseline : {None, "dtw"}
        Also rank by DTW (:func:`evaluate_dtw` with ``dtw_band`` and ``dtw_step``).
    config : BuildConfig or None
        Build settings (vocabulary, documents, parse cache); default ``BuildConfig()``.
    min_per_category, holdout_column
        As :func:`evaluate_vsm`.
    plots_dir, json_out : path or None
        Also write ``pr_curves.png`` and ``error_matrix.png`` there (when matplotlib is
        importable), and the returned dict as JSON (atomically).
    stream, progress : text stream or None
        Where the report table and the progress bars go (``None``: nowhere).
    scheduler : str or None
        Where the per-file work, the folds and the DTW queries run: a Dask scheduler address,
        ``local``, ``pool``, ``serial`` (``motionwords.daemon.cluster.open_runner``). Only
        the measured query times depend on it.
    rerank : RerankParams or None
        The ``[rerank]`` section (``--set rerank.method=order``): as :func:`evaluate_vsm`.

    Returns
    -------
    dict
        ``dataset``, ``protocol``, ``n_clips``, ``categories``, ``vsm`` (and ``dtw``,
        ``dtw_vsm_time_ratio``) as returned by the evaluators, ``plots``.

    Raises
    ------
    MotionwordsError
        Unreadable labels, no usable clip, or no category large enough.
    """
    if baseline not in (None, "dtw"):
        raise ValueError(f"baseline must be None or 'dtw'; got {baseline!r}")
    config = config or BuildConfig()
    dataset = Path(dataset_dir)
    labels_path = Path(labels_csv) if labels_csv is not None else dataset / "labels.csv"
    clips, n_files, result = _load_dataset(dataset, labels_path, config, progress, scheduler)
    result.update(protocol="leave-one-out" if holdout_column is None else f"hold-out by {holdout_column}",
                  min_per_category=min_per_category)
    result.update(_run_methods(clips, config, baseline, min_per_category, holdout_column, dtw_band, dtw_step,
                               progress, scheduler, n_files, rerank))
    result["plots"], result["plots_note"] = write_plots(result, plots_dir) if plots_dir else ([], "")
    if json_out is not None:
        write_json(Path(json_out), result)
    if stream is not None:
        stream.write(format_report(result))
        stream.flush()
    return result


def _run_methods(clips: list[Any], config: BuildConfig, baseline: str | None, min_per_category: int,
                 holdout_column: str | None, dtw_band: int | float | None, dtw_step: int,
                 progress: TextIO | None, scheduler: str | None, n_files: int,
                 rerank: RerankParams | None = None) -> dict[str, Any]:
    """``runner``, ``vsm`` (and ``dtw``, ``dtw_vsm_time_ratio``): each method over the same folds."""
    from motionwords.daemon.cluster import open_runner

    out: dict[str, Any] = {}
    # Folds and DTW queries are few and heavy: a runner is worth it only with several folds
    # (hold-out) or DTW; leave-one-out VSM alone is one fold, run here.
    n_tasks = n_files if (holdout_column is not None or baseline == "dtw") else 1
    with open_runner(scheduler, n_jobs=config.n_jobs, n_tasks=n_tasks) as runner:
        out["runner"] = runner.describe()
        out["vsm"] = evaluate_vsm(clips, config, min_per_category, holdout_column=holdout_column,
                                  progress=progress, runner=runner, rerank=rerank)
        if baseline == "dtw":
            out["dtw"] = evaluate_dtw(clips, min_per_category=min_per_category, band=dtw_band, step=dtw_step,
                                      holdout_column=holdout_column, progress=progress, runner=runner)
            out["dtw_vsm_time_ratio"] = out["dtw"]["query_us"]["median"] / max(out["vsm"]["query_us"]["median"], 1e-9)
    return out


def _load_dataset(dataset: Path, labels_path: Path, config: BuildConfig, progress: TextIO | None,
                  scheduler: str | None) -> tuple[list[Any], int, dict[str, Any]]:
    """The usable clips of ``dataset``, how many BVH files it holds, and the result's opening fields."""
    from motionwords.daemon.build import find_bvh_files, load_clips, read_labels

    labels = read_labels(labels_path)
    files = find_bvh_files([dataset])
    clips, failures = load_clips(files, config, labels=labels, progress=progress, scheduler=scheduler)
    if not clips:
        raise MotionwordsError(f"no usable BVH clip in {dataset} ({len(failures)} failed)")
    counts: dict[str, int] = {}
    for c in clips:
        if c.label is not None:
            counts[c.label] = counts.get(c.label, 0) + 1
    # Key order is the JSON file's: the protocol and min_per_category are filled in by the caller.
    head = {"dataset": str(dataset), "labels": str(labels_path), "protocol": None,
            "n_clips": len(clips), "failures": [{"file": f.file, "error": f.error} for f in failures],
            "categories": dict(sorted(counts.items())), "min_per_category": None, "rate_hz": config.rate_hz}
    return clips, len(files), head


# --------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``motionwords eval`` options to ``parser`` (a subcommand parser)."""
    parser.add_argument("dataset", metavar="DATASET_DIR", help="folder of BVH files with a labels CSV")
    parser.add_argument("--labels", metavar="CSV", help="labels CSV (default DATASET_DIR/labels.csv)")
    parser.add_argument("--baseline", choices=["dtw"], help="also rank by dynamic time warping")
    parser.add_argument("--min-per-category", type=command.positive_int, default=3, metavar="N",
                        help="categories with fewer clips do not query (default 3)")
    parser.add_argument("--holdout", metavar="COLUMN",
                        help="hold out each value of a labels column (e.g. style) instead of leave-one-out")
    parser.add_argument("--plots", metavar="DIR", help="write precision-recall and error-matrix PNGs here")
    parser.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    parser.add_argument("--dtw-band", default="0.1", metavar="B",
                        help="DTW Sakoe-Chiba band: share of the longer clip (0.1, the default) or frames (12), "
                        "'none'")
    parser.add_argument("--dtw-step", type=command.positive_int, default=1, metavar="N",
                        help="average N frames into one for DTW (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    from motionwords.daemon.cli import add_config_arguments
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(parser)
    add_config_arguments(parser, config_help="TOML configuration; its [build] table is used",
                         set_help="override a build setting, e.g. --set n_words=128 --set scaling=zscore "
                         "(the build. prefix may be left out)")


def _parse_band(text: str) -> int | float | None:
    """``--dtw-band``: ``none``, a frame count or a share, checked before any work."""
    from motionwords.daemon.engine.dtw import band_frames

    if text.strip().lower() in ("none", "off", ""):
        return None
    try:
        band: int | float = int(text)
    except ValueError:
        try:
            band = float(text)
        except ValueError:
            raise UsageError(f"--dtw-band must be a share in (0, 1], a frame count or 'none'; got {text!r}") from None
    try:
        band_frames(band, 1, 1)
    except ValueError as exc:
        raise UsageError(f"--dtw-band: {exc}") from None
    return band


def main(argv: list[str] | None = None) -> int:
    """``motionwords eval`` on its own; exit 0, 1 (the evaluation failed: no such folder, no labels,
    no usable clip) or 2 (usage or configuration)."""
    return command.run_main("motionwords eval", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the report (``--json``, ``--plots``: also write them); 0, or raise."""
    from motionwords.daemon.config import load_config, parse_overrides

    overrides = {k if k.startswith(("build.", "rerank.")) else f"build.{k}": v
                 for k, v in parse_overrides(args.overrides).items()}
    loaded = load_config(args.config, overrides)
    config = loaded.build
    band = _parse_band(args.dtw_band)
    if not Path(args.dataset).is_dir():
        raise MotionwordsError(f"DATASET_DIR {args.dataset!r} is not a folder")
    labels = Path(args.labels) if args.labels else Path(args.dataset) / "labels.csv"
    if not labels.is_file():
        raise MotionwordsError(f"labels CSV {str(labels)!r} not found (pass --labels)")
    try:
        run_eval(args.dataset, labels, baseline=args.baseline, config=config,
                 min_per_category=args.min_per_category, holdout_column=args.holdout,
                 plots_dir=args.plots, json_out=args.json, dtw_band=band, dtw_step=args.dtw_step,
                 stream=sys.stdout, progress=None if args.quiet else sys.stderr, scheduler=args.scheduler,
                 rerank=loaded.rerank)
    except ValueError as exc:  # a setting the evaluators refuse, from a library below
        raise MotionwordsError(str(exc)) from exc
    return 0


if __name__ == "__main__":
    sys.exit(main())
