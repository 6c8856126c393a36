"""The DTW baseline of ``motionwords eval --baseline dtw``: the same protocol, ranked by dynamic time warping.

Clips rank by DTW over the same 41-D features the motion words are made of (z-scored over
the library's frames by default, optionally averaged over runs of frames), with the folds,
figures and report of the motion-word evaluation (``eval_folds.py``). The DTW kernel itself is
``motionwords.daemon.engine.dtw``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, TextIO

import numpy as np

from motionwords.clients.eval_folds import Fold, Ranking, make_folds, run_folds, summarise
from motionwords.daemon.engine.rerank import decimate

__all__ = ["evaluate_dtw", "decimate"]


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

    folds = make_folds(clips, min_per_category, holdout_column)
    result = summarise(clips, run_folds(clips, folds, _rank_dtw, (band, step, normalise, scaling), progress,
                                    "dtw", runner, split=True))
    result["settings"] = {"band": band, "step": step, "normalise": "dtw^2/(n+m)" if normalise else "none",
                          "scaling": "zscore over the library's frames" if scaling == "zscore" else "raw",
                          "implementation": "dtaidistance (C)" if has_fast_dtw() else "numpy reference"}
    return result


def _rank_dtw(fold: Fold, clips: Sequence[Any], band: int | float | None, step: int, normalise: bool,
              scaling: str) -> Ranking:
    """Some of a fold's queries by DTW against its library (a task)."""
    from motionwords.daemon.engine.dtw import dtw_matrix
    from motionwords.daemon.engine.vocabulary import MIN_STD

    frames = np.concatenate([clips[i].features for i in fold.library]).astype(np.float64)
    if scaling == "zscore":
        shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), MIN_STD)
    else:
        shift, scale = np.zeros(frames.shape[1]), np.ones(frames.shape[1])
    prepared = {i: decimate((np.asarray(clips[i].features, dtype=np.float64) - shift) / scale, step)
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
