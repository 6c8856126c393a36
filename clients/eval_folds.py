"""The evaluation protocols: which clips form a library and which query it, and the figures of a run.

A :class:`Fold` is one library and the clips that query it: one fold of every clip for
leave-one-out, or one per value of a metadata column for hold-out (:func:`make_folds`).
:func:`run_folds` runs a ranking function over the folds (here or as tasks of a
``motionwords.daemon.cluster`` runner) and :func:`summarise` turns the rankings into MAP, P@10,
per-category AP, the top-10 error matrix, precision-recall curves and query times. The
ranking methods themselves are in ``evaluate.py`` (motion words) and ``eval_dtw.py`` (DTW).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from motionwords.clients.retrieval_metrics import (
    MISSING,
    RECALL_LEVELS,
    average_precision,
    category_means,
    interpolated_precision,
    precision_at_k,
    top_k_error_matrix,
)
from motionwords.daemon.progress import Progress
from motionwords.protocol.errors import MotionwordsError

__all__ = ["Fold", "Answer", "Ranking", "make_folds", "split_folds", "run_folds", "rank_task", "summarise"]

#: What a ranking function returns for a fold: (query clip, library positions best first, microseconds).
Ranking = list[tuple[int, NDArray[np.int64], float]]


@dataclass(frozen=True, slots=True)
class Fold:
    """One library and the clips that query it (positions into the clip list)."""

    name: str
    library: list[int]
    queries: list[int]
    leave_one_out: bool


@dataclass(frozen=True, slots=True)
class Answer:
    """One query's outcome: the library labels in rank order and the query's time."""

    clip: int
    fold: str
    ranked_labels: NDArray[np.object_]
    n_relevant: int
    n_candidates: int
    query_us: float


def make_folds(clips: Sequence[Any], min_per_category: int, holdout_column: str | None) -> list[Fold]:
    labels = [c.label for c in clips]
    counts = {lab: labels.count(lab) for lab in set(labels) if lab is not None}
    eligible = {lab for lab, n in counts.items() if n >= min_per_category}
    if not eligible:
        raise MotionwordsError(
            f"no category has >= {min_per_category} labelled clips (categories: {counts or 'none'}); "
            "nothing to evaluate")
    everyone = list(range(len(clips)))
    if holdout_column is None:
        return [Fold("all", everyone, [i for i in everyone if labels[i] in eligible], True)]
    groups = [c.meta.get(holdout_column) or MISSING for c in clips]
    if all(g == MISSING for g in groups):
        raise MotionwordsError(f"no clip has a {holdout_column!r} column in its labels; cannot hold it out")
    folds = []
    for name in sorted(set(groups)):
        library = [i for i in everyone if groups[i] != name]
        lib_labels = {labels[i] for i in library}
        queries = [i for i in everyone if groups[i] == name and labels[i] in eligible and labels[i] in lib_labels]
        if queries and library:
            folds.append(Fold(name, library, queries, False))
    return folds


def split_folds(folds: list[Fold], n_parts: int) -> list[Fold]:
    """Each fold's queries dealt into up to ``n_parts`` folds of the same library (task sizes)."""
    out = []
    for fold in folds:
        n = max(1, min(n_parts, len(fold.queries)))
        out += [Fold(fold.name, fold.library, fold.queries[i::n], fold.leave_one_out) for i in range(n)]
    return out


def run_folds(clips: Sequence[Any], folds: list[Fold], rank: Callable[..., Ranking],
         args: tuple[Any, ...], progress: TextIO | None, label: str, runner: Any = None,
         split: bool = False) -> list[Answer]:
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
        results: Iterable[tuple[str, Ranking]] = (
            rank_task(fold, rank, clips, args) for fold in folds)
    else:
        # About four tasks per worker in all: enough to balance, few enough that the clips
        # are not copied to the pool's processes once per query.
        tasks = split_folds(folds, -(-4 * runner.n_workers // len(folds))) if split else folds
        results = runner.map(rank_task, tasks, rank, runner.share(list(clips)), args)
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
            answers.append(Answer(q, fold.name, lib_labels[order], n_rel, n_candidates, us))
    bar.close()
    return answers


def rank_task(fold: Fold, rank: Callable[..., Any], clips: Sequence[Any],
               args: tuple[Any, ...]) -> tuple[str, Ranking]:
    """One fold's queries as a task: ``rank(fold, clips, *args)`` wherever the runner runs it."""
    return fold.name, rank(fold, clips, *args)


def summarise(clips: Sequence[Any], answers: list[Answer]) -> dict[str, Any]:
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
