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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from motionwords.clients.eval_report import format_report, write_json, write_plots
from motionwords.clients.retrieval_metrics import (
    MISSING,
    RECALL_LEVELS,
    average_precision,
    category_means,
    interpolated_precision,
    mean_average_precision,
    precision_at_k,
    precision_recall,
    top_k_error_matrix,
)
from motionwords.daemon.build import fit_engine, word_counts
from motionwords.daemon.config import BuildConfig, config_to_dict
from motionwords.daemon.progress import Progress
from motionwords.protocol.errors import ConfigError, MotionwordsError

__all__ = [
    "RECALL_LEVELS", "average_precision", "precision_at_k", "precision_recall",
    "interpolated_precision", "category_means", "mean_average_precision", "top_k_error_matrix",
    "evaluate_vsm", "evaluate_dtw", "run_eval", "format_report", "write_plots",
    "add_arguments", "main",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- protocols

@dataclass(frozen=True, slots=True)
class _Fold:
    """One library and the clips that query it (positions into the clip list)."""

    name: str
    library: list[int]
    queries: list[int]
    leave_one_out: bool


@dataclass(frozen=True, slots=True)
class _Answer:
    """One query's outcome: the library labels in rank order and the query's time."""

    clip: int
    fold: str
    ranked_labels: NDArray[np.object_]
    n_relevant: int
    n_candidates: int
    query_us: float


def _folds(clips: Sequence[Any], min_per_category: int, holdout_column: str | None) -> list[_Fold]:
    labels = [c.label for c in clips]
    counts = {lab: labels.count(lab) for lab in set(labels) if lab is not None}
    eligible = {lab for lab, n in counts.items() if n >= min_per_category}
    if not eligible:
        raise MotionwordsError(
            f"no category has >= {min_per_category} labelled clips (categories: {counts or 'none'}); "
            "nothing to evaluate")
    everyone = list(range(len(clips)))
    if holdout_column is None:
        return [_Fold("all", everyone, [i for i in everyone if labels[i] in eligible], True)]
    groups = [c.meta.get(holdout_column) or MISSING for c in clips]
    if all(g == MISSING for g in groups):
        raise MotionwordsError(f"no clip has a {holdout_column!r} column in its labels; cannot hold it out")
    folds = []
    for name in sorted(set(groups)):
        library = [i for i in everyone if groups[i] != name]
        lib_labels = {labels[i] for i in library}
        queries = [i for i in everyone if groups[i] == name and labels[i] in eligible and labels[i] in lib_labels]
        if queries and library:
            folds.append(_Fold(name, library, queries, False))
    return folds


def _split(folds: list[_Fold], n_parts: int) -> list[_Fold]:
    """Each fold's queries dealt into up to ``n_parts`` folds of the same library (task sizes)."""
    out = []
    for fold in folds:
        n = max(1, min(n_parts, len(fold.queries)))
        out += [_Fold(fold.name, fold.library, fold.queries[i::n], fold.leave_one_out) for i in range(n)]
    return out


def _run(clips: Sequence[Any], folds: list[_Fold], rank: Callable[..., list[tuple[int, NDArray, float]]],
         args: tuple[Any, ...], progress: TextIO | None, label: str, runner: Any = None,
         split: bool = False) -> list[_Answer]:
    """Run ``rank(fold, clips, *args)`` -> [(query clip, library positions best first, microseconds)].

    ``rank`` is a module-level function, so ``runner`` (``motionwords.daemon.cluster``) may run
    each fold as a task elsewhere (``split``: each fold's queries in several tasks, for a
    ``rank`` whose cost is in the queries rather than in the fold's fit); answers are put
    back in fold and query order, so the figures do not depend on where the folds ran
    (only the measured times do).
    """
    bar = Progress(sum(len(f.queries) for f in folds), f"{label} queries", progress)
    ranked: dict[tuple[str, int], tuple[int, NDArray, float]] = {}
    if runner is None or runner.kind == "serial":
        results: Iterable[tuple[str, list[tuple[int, NDArray, float]]]] = (
            _rank_task(fold, rank, clips, args) for fold in folds)
    else:
        # About four tasks per worker in all: enough to balance, few enough that the clips
        # are not copied to the pool's processes once per query.
        tasks = _split(folds, -(-4 * runner.n_workers // len(folds))) if split else folds
        results = runner.map(_rank_task, tasks, rank, runner.share(list(clips)), args)
    for name, out in results:
        for q, order, us in out:
            ranked[(name, q)] = (q, order, us)
        bar.advance(len(out))
    answers = []
    for fold in folds:
        lib_labels = np.asarray([clips[i].label for i in fold.library], dtype=object)
        for q in fold.queries:
            q, order, us = ranked[(fold.name, q)]
            same = lib_labels == clips[q].label
            # In leave-one-out the query's own clip is in the library but never a candidate.
            n_rel = int(same.sum()) - int(fold.leave_one_out)
            n_candidates = len(fold.library) - int(fold.leave_one_out)
            answers.append(_Answer(q, fold.name, lib_labels[order], n_rel, n_candidates, us))
    bar.close()
    return answers


def _rank_task(fold: _Fold, rank: Callable[..., Any], clips: Sequence[Any],
               args: tuple[Any, ...]) -> tuple[str, list[tuple[int, NDArray, float]]]:
    """One fold's queries as a task: ``rank(fold, clips, *args)`` wherever the runner runs it."""
    return fold.name, rank(fold, clips, *args)


def _summarise(clips: Sequence[Any], answers: list[_Answer]) -> dict[str, Any]:
    """Metrics of one method; each fold's MAP and P@10 are averaged over folds (one fold in
    leave-one-out); per-category figures, curves and times pool every query."""
    k = 10
    labels = [clips[a.clip].label for a in answers]
    rel = [a.ranked_labels == clips[a.clip].label for a in answers]
    aps = np.array([average_precision(r, a.n_relevant) for r, a in zip(rel, answers)])
    pks = np.array([precision_at_k(r, k) for r in rel])
    pr = np.array([interpolated_precision(r, RECALL_LEVELS, a.n_relevant) for r, a in zip(rel, answers)])
    fold_names = sorted({a.fold for a in answers})
    fold_of = np.array([a.fold for a in answers], dtype=object)
    folds = {f: {"map": float(aps[fold_of == f].mean()), "p_at_10": float(pks[fold_of == f].mean()),
                 "n_queries": int((fold_of == f).sum())} for f in fold_names}
    us = np.array([a.query_us for a in answers])
    # A random ranking's expected AP is about the share of relevant candidates.
    chance = float(np.mean([a.n_relevant / a.n_candidates for a in answers]))
    every = {MISSING if c.label is None else c.label for c in clips}
    rows, cols, share = top_k_error_matrix(labels, [a.ranked_labels for a in answers], k, sorted(every))
    lab = np.asarray(labels, dtype=object)
    return {
        "map": float(np.mean([v["map"] for v in folds.values()])),
        "p_at_10": float(np.mean([v["p_at_10"] for v in folds.values()])),
        "chance": chance,
        "per_category_ap": category_means(labels, aps),
        "per_category_p_at_10": category_means(labels, pks),
        "query_us": {"median": float(np.median(us)), "p95": float(np.percentile(us, 95)),
                     "mean": float(us.mean())},
        "error_matrix": {"k": k, "rows": rows, "cols": cols, "share": share.tolist()},
        "pr_curve": {"recall": RECALL_LEVELS.tolist(), "all": pr.mean(axis=0).tolist(),
                     "per_category": {c: pr[lab == c].mean(axis=0).tolist() for c in sorted(set(labels))}},
        "folds": folds,
        "queries": [{"id": clips[a.clip].id, "label": clips[a.clip].label, "fold": a.fold,
                     "ap": float(ap), "p_at_10": float(pk)} for a, ap, pk in zip(answers, aps, pks)],
    }


def evaluate_vsm(
    clips: Sequence[Any],
    config: BuildConfig | None = None,
    min_per_category: int = 3,
    top_k: int | None = None,
    *,
    holdout_column: str | None = None,
    progress: TextIO | None = None,
    runner: Any = None,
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

    Returns
    -------
    dict
        ``map``, ``p_at_10``, ``per_category_ap``, ``query_us`` (median, p95, mean
        microseconds of each ``MotionIndex.query`` call alone: words are computed before
        the clock starts, as for a live window), ``error_matrix``, ``pr_curve``, ``folds``,
        ``queries``.
    """
    config = config or BuildConfig()
    folds = _folds(clips, min_per_category, holdout_column)
    result = _summarise(clips, _run(clips, folds, _rank_vsm, (config, top_k), progress, "vsm", runner))
    result["settings"] = config_to_dict(config)
    return result


def _rank_vsm(fold: _Fold, clips: Sequence[Any], config: BuildConfig,
              top_k: int | None) -> list[tuple[int, NDArray, float]]:
    """One fold by the motion-word index: fit on its library, rank its queries (a task)."""
    library = [clips[i] for i in fold.library]
    vocabulary, index, _ = fit_engine(library, config)
    position = {c: p for p, c in enumerate(fold.library)}
    out = []
    for q in fold.queries:
        exclude = position[q] if fold.leave_one_out else None
        counts = word_counts(vocabulary, clips[q].features, config)
        # The clock covers the index alone: words are known before a live window asks.
        t0 = time.perf_counter_ns()
        hits = index.hits_from_scores(index.score_counts(counts), top_k, exclude)
        us = (time.perf_counter_ns() - t0) / 1e3
        order = [h.clip for h in hits]
        if top_k is None:
            seen = set(order) | ({exclude} if exclude is not None else set())
            order += [p for p in range(len(library)) if p not in seen]
        out.append((q, np.asarray(order, dtype=np.int64), us))
    return out


def evaluate_dtw(
    clips: Sequence[Any],
    *,
    min_per_category: int = 3,
    band: int | float | None = 0.1,
    step: int = 1,
    normalise: bool = True,
    scaling: str = "zscore",
    holdout_column: str | None = None,
    progress: TextIO | None = None,
    runner: Any = None,
) -> dict[str, Any]:
    """The same protocol as :func:`evaluate_vsm`, ranking by DTW over the 41-D features.

    By default the features are z-scored per feature over the library's frames (mean and
    standard deviation floored at ``vocabulary.MIN_STD``), so velocities, whose raw spread
    is 2-10 times the poses', weigh alike with them and no single feature dominates the
    squared Euclidean frame cost. Clips rank by ``dtw^2 / (n + m)`` when ``normalise`` (the
    summed cost per step of a path, which is at most ``n + m - 1`` steps long, so long clips
    are not penalised for their length), else by ``dtw``; ties by clip order. A query's
    time is one ``dtw_matrix`` call against the whole library (scaling and decimation
    happen before the clock), i.e. one query by example of a linear-scan DTW retriever.

    Parameters
    ----------
    clips, min_per_category, holdout_column, progress
        As :func:`evaluate_vsm`.
    runner : motionwords.daemon.cluster.Runner or None
        Where the queries run (each fold's queries in several tasks); ``None``: here.
    band : int, float or None
        Sakoe-Chiba window (see ``dtw.band_frames``); the default allows 10% of the longer
        sequence beyond the length difference.
    step : int
        Every ``step`` frames are averaged into one (rate / step) before DTW, which costs
        O(n m d) per pair; 1 keeps the analysis rate.
    normalise : bool
        Rank by the length-normalised cost above rather than the raw DTW distance.
    scaling : {"zscore", "raw"}
        Per-feature standardisation over the library, or the features as they are.

    Returns
    -------
    dict
        As :func:`evaluate_vsm`, with ``settings`` describing the DTW choices.
    """
    from motionwords.daemon.engine.dtw import band_frames, has_fast_dtw

    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
        raise ValueError(f"step must be an int >= 1 (frames averaged into one); got {step!r}")
    band_frames(band, 1, 1)  # validate before the work starts
    if scaling not in ("zscore", "raw"):
        raise ValueError(f"scaling must be 'zscore' or 'raw'; got {scaling!r}")

    folds = _folds(clips, min_per_category, holdout_column)
    result = _summarise(clips, _run(clips, folds, _rank_dtw, (band, step, normalise, scaling), progress,
                                    "dtw", runner, split=True))
    result["settings"] = {"band": band, "step": step, "normalise": "dtw^2/(n+m)" if normalise else "none",
                          "scaling": "zscore over the library's frames" if scaling == "zscore" else "raw",
                          "implementation": "dtaidistance (C)" if has_fast_dtw() else "numpy reference"}
    return result


def _rank_dtw(fold: _Fold, clips: Sequence[Any], band: int | float | None, step: int, normalise: bool,
              scaling: str) -> list[tuple[int, NDArray, float]]:
    """Some of a fold's queries by DTW against its library (a task)."""
    from motionwords.daemon.engine.dtw import dtw_matrix
    from motionwords.daemon.engine.vocabulary import MIN_STD

    frames = np.concatenate([clips[i].features for i in fold.library]).astype(np.float64)
    if scaling == "zscore":
        shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), MIN_STD)
    else:
        shift, scale = np.zeros(frames.shape[1]), np.ones(frames.shape[1])
    prepared = {i: _decimate((np.asarray(clips[i].features, dtype=np.float64) - shift) / scale, step)
                for i in set(fold.library) | set(fold.queries)}
    position = {c: p for p, c in enumerate(fold.library)}
    out = []
    for q in fold.queries:
        others = [i for i in fold.library if i != q]
        t0 = time.perf_counter_ns()
        dist = dtw_matrix([prepared[q]], band, others=[prepared[i] for i in others])[0]
        us = (time.perf_counter_ns() - t0) / 1e3
        if normalise:
            dist = dist ** 2 / (prepared[q].shape[0] + np.array([prepared[i].shape[0] for i in others]))
        order = np.array([position[others[j]] for j in np.argsort(dist, kind="stable")], dtype=np.int64)
        out.append((q, order, us))
    return out


def _decimate(x: NDArray[np.float64], step: int) -> NDArray[np.float64]:
    """Mean of each run of ``step`` frames (the last run may be shorter)."""
    if step == 1 or x.shape[0] <= step:
        return np.ascontiguousarray(x) if step == 1 else x.mean(axis=0, keepdims=True)
    starts = np.arange(0, x.shape[0], step)
    sums = np.add.reduceat(x, starts, axis=0)
    return sums / np.diff(np.append(starts, x.shape[0]))[:, None]


# --------------------------------------------------------------------------- run and report

def run_eval(
    dataset_dir: str | os.PathLike[str],
    labels_csv: str | os.PathLike[str] | None = None,
    *,
    baseline: str | None = None,
    config: BuildConfig | None = None,
    min_per_category: int = 3,
    holdout_column: str | None = None,
    plots_dir: str | os.PathLike[str] | None = None,
    json_out: str | os.PathLike[str] | None = None,
    stream: TextIO | None = sys.stdout,
    progress: TextIO | None = sys.stderr,
    dtw_band: int | float | None = 0.1,
    dtw_step: int = 1,
    scheduler: str | None = None,
) -> dict[str, Any]:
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
    plots_dir : path or None
        Writes ``pr_curves.png`` and ``error_matrix.png`` when matplotlib is importable.
    json_out : path or None
        Writes the returned dict as JSON (atomically).
    stream : text stream or None
        Where the report table goes (``None``: nowhere).
    progress : text stream or None
        Progress bars.
    scheduler : str or None
        Where the per-file work, the folds and the DTW queries run: a Dask scheduler address,
        ``local``, ``pool``, ``serial`` (``motionwords.daemon.cluster.open_runner``). Only
        the measured query times depend on it.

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
    from motionwords.daemon.build import find_bvh_files, load_clips, read_labels

    if baseline not in (None, "dtw"):
        raise ValueError(f"baseline must be None or 'dtw'; got {baseline!r}")
    config = config or BuildConfig()
    dataset = Path(dataset_dir)
    labels_path = Path(labels_csv) if labels_csv is not None else dataset / "labels.csv"
    labels = read_labels(labels_path)
    files = find_bvh_files([dataset])
    clips, failures = load_clips(files, config, labels=labels, progress=progress, scheduler=scheduler)
    if not clips:
        raise MotionwordsError(f"no usable BVH clip in {dataset} ({len(failures)} failed)")
    counts: dict[str, int] = {}
    for c in clips:
        if c.label is not None:
            counts[c.label] = counts.get(c.label, 0) + 1
    result: dict[str, Any] = {
        "dataset": str(dataset), "labels": str(labels_path),
        "protocol": "leave-one-out" if holdout_column is None else f"hold-out by {holdout_column}",
        "n_clips": len(clips), "failures": [{"file": f.file, "error": f.error} for f in failures],
        "categories": dict(sorted(counts.items())), "min_per_category": min_per_category,
        "rate_hz": config.rate_hz,
    }
    from motionwords.daemon.cluster import open_runner

    # Folds and DTW queries are few and heavy: a runner is worth it only with several folds
    # (hold-out) or DTW; leave-one-out VSM alone is one fold, run here.
    n_tasks = len(files) if (holdout_column is not None or baseline == "dtw") else 1
    with open_runner(scheduler, n_jobs=config.n_jobs, n_tasks=n_tasks) as runner:
        result["runner"] = runner.describe()
        result["vsm"] = evaluate_vsm(clips, config, min_per_category, holdout_column=holdout_column,
                                     progress=progress, runner=runner)
        if baseline == "dtw":
            result["dtw"] = evaluate_dtw(clips, min_per_category=min_per_category, band=dtw_band, step=dtw_step,
                                         holdout_column=holdout_column, progress=progress, runner=runner)
            result["dtw_vsm_time_ratio"] = result["dtw"]["query_us"]["median"] / max(
                result["vsm"]["query_us"]["median"], 1e-9)
    result["plots"], result["plots_note"] = write_plots(result, plots_dir) if plots_dir else ([], "")
    if json_out is not None:
        write_json(Path(json_out), result)
    if stream is not None:
        stream.write(format_report(result))
        stream.flush()
    return result


# --------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``motionwords eval`` options to ``parser`` (a subcommand parser)."""
    parser.add_argument("dataset", metavar="DATASET_DIR", help="folder of BVH files with a labels CSV")
    parser.add_argument("--labels", metavar="CSV", help="labels CSV (default DATASET_DIR/labels.csv)")
    parser.add_argument("--baseline", choices=["dtw"], help="also rank by dynamic time warping")
    parser.add_argument("--min-per-category", type=int, default=3, metavar="N",
                        help="categories with fewer clips do not query (default 3)")
    parser.add_argument("--holdout", metavar="COLUMN",
                        help="hold out each value of a labels column (e.g. style) instead of leave-one-out")
    parser.add_argument("--plots", metavar="DIR", help="write precision-recall and error-matrix PNGs here")
    parser.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    parser.add_argument("--dtw-band", default="0.1", metavar="B",
                        help="DTW Sakoe-Chiba band: share of the longer clip (0.1) or frames (12), 'none'")
    parser.add_argument("--dtw-step", type=int, default=1, metavar="N", help="average N frames into one for DTW")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(parser)
    parser.add_argument("--config", metavar="FILE", help="TOML configuration; its [build] table is used")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                        help="override a build setting, e.g. --set n_words=128 --set scaling=zscore")


def _parse_band(text: str) -> int | float | None:
    if text.strip().lower() in ("none", "off", ""):
        return None
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"must be a share in (0, 1], a frame count or 'none'; got {text!r}",
                              key="--dtw-band") from None


def main(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """Run ``motionwords eval``; returns 0, 1 (runtime failure) or 2 (usage or config error).

    ``args`` is the namespace of a parser set up by :func:`add_arguments`, or an argv list
    (parsed here, so tests and scripts can call it in-process).
    """
    if not isinstance(args, argparse.Namespace):
        parser = argparse.ArgumentParser(prog="motionwords eval", description=__doc__.split("\n\n")[0])
        add_arguments(parser)
        args = parser.parse_args(args)
    from motionwords.daemon.config import load_config, parse_overrides

    try:
        overrides = {k if k.startswith("build.") else f"build.{k}": v
                     for k, v in parse_overrides(args.overrides).items()}
        config = load_config(args.config, overrides).build
        band = _parse_band(args.dtw_band)
        if not Path(args.dataset).is_dir():
            raise ConfigError(f"DATASET_DIR {args.dataset!r} is not a folder")
        labels = Path(args.labels) if args.labels else Path(args.dataset) / "labels.csv"
        if not labels.is_file():
            raise ConfigError(f"labels CSV {str(labels)!r} not found (pass --labels)")
    except ConfigError as exc:
        print(f"motionwords eval: error: {exc}", file=sys.stderr)
        return 2
    try:
        run_eval(args.dataset, labels, baseline=args.baseline, config=config,
                 min_per_category=args.min_per_category, holdout_column=args.holdout,
                 plots_dir=args.plots, json_out=args.json, dtw_band=band, dtw_step=args.dtw_step,
                 stream=sys.stdout, progress=None if args.quiet else sys.stderr, scheduler=args.scheduler)
    except (MotionwordsError, ValueError, OSError) as exc:
        print(f"motionwords eval: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
