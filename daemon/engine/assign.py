"""Word assignment: scaled feature rows -> their nearest motion words, hard or soft.

The one kernel both paths call: the build counting a library's documents, a query by
example and the live window all map frames to words through :class:`VocabularyKernel`
(one vocabulary) or :class:`FusedKernel` (several vocabularies over column blocks, a matrix
product per run of equal-sized blocks; its array passes are in ``assign_runs.py``), and
:class:`WordAssigner` applies the rule of how a library counts its words
(``VocabularySet.uses_weighted_words``: hard words of one plain vocabulary, else the soft
words of every block). The kernels trust their input: rows ``(n_frames, n_features)``,
finite, of the right width (float64; :class:`FusedKernel` takes any real dtype and converts
once); ``Vocabulary.transform`` validates with :func:`as_features`, ``VocabularySet`` with
:func:`checked_features`, and they call them. Fitting the
vocabularies (k-means) lives in ``vocabulary.py`` and ``vocabularies.py``; this module is numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.assign_runs import (
    PANEL_WORDS,
    augmented_rows,
    bias_columns,
    folds_exactly,
    nearest_ranks,
    smallest,
    soft_weights,
)

if TYPE_CHECKING:
    from motionwords.daemon.engine.vocabularies import VocabularySet

__all__ = ["CHUNK_FRAMES", "MIN_SOFT_WEIGHT", "VocabularyKernel", "FusedKernel", "WordAssigner",
           "as_features", "checked_features", "check_soft"]

#: Relative soft-assignment weight (against the nearest word's) below which a word gets 0.
MIN_SOFT_WEIGHT = 1e-3

#: Frames mapped per block: bounds the (frames, n_words) float64 score matrix (16 MB at 200 words).
CHUNK_FRAMES = 10_000

Words = NDArray[np.int32]
SoftWords = tuple[NDArray[np.int32], NDArray[np.float32]]


class VocabularyKernel:
    """One fitted vocabulary's nearest-word search: float64 copies made once, for the hot path.

    A row ``x`` is scaled to ``z = (x - shift) / scale``; its squared distance to word ``k``
    is ``d_k = |z|^2 + 2 s_k`` with ``s_k = |c_k|^2 / 2 - z . c_k`` (``|z|^2`` is the same
    for every ``k``, so only ``s_k`` is computed, in float64: in float32 the two terms nearly
    cancel for frames far from the origin and nearby words would swap).

    Parameters
    ----------
    shift, scale : float32 (n_features,)
        The vocabulary's ``shift_`` and ``scale_``.
    centroids : float32 (n_words, n_features)
        Its ``centroids_``.

    Attributes
    ----------
    shift64, scale64 : float64 (n_features,)
    centroids64_t : float64 (n_features, n_words), C-contiguous
    half_sq_norms : float64 (n_words,)
        ``|c_k|^2 / 2``.
    soft_tau : float
        Soft-assignment scale: the median over words of the squared half-gap to the nearest
        other word, ``(min_{j != k} |c_k - c_j| / 2)^2``; 1 for a single word (or a 0 median).
    """

    __slots__ = ("shift64", "scale64", "centroids64_t", "half_sq_norms", "soft_tau", "n_words")

    def __init__(self, shift: NDArray[np.float32], scale: NDArray[np.float32],
                 centroids: NDArray[np.float32]) -> None:
        c64 = centroids.astype(np.float64)
        self.n_words = int(c64.shape[0])
        self.shift64 = shift.astype(np.float64)
        self.scale64 = scale.astype(np.float64)
        self.centroids64_t = np.ascontiguousarray(c64.T)
        self.half_sq_norms = 0.5 * np.einsum("kf,kf->k", c64, c64)
        if c64.shape[0] > 1:
            gaps = 2.0 * (self.half_sq_norms[:, None] + self.half_sq_norms[None, :]) - 2.0 * c64 @ c64.T
            np.fill_diagonal(gaps, np.inf)
            tau = float(np.median(np.maximum(gaps.min(axis=1), 0.0))) / 4.0
        else:
            tau = 1.0
        self.soft_tau = tau if tau > 0.0 else 1.0
        for a in (self.shift64, self.scale64, self.centroids64_t, self.half_sq_norms):
            a.flags.writeable = False

    def nearest(self, x: NDArray[np.floating]) -> Words:
        """Nearest word of each row: int32 (n_frames,), ties to the lower id."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] <= CHUNK_FRAMES:
            return self._nearest(x)
        return np.concatenate([self._nearest(x[i:i + CHUNK_FRAMES]) for i in range(0, x.shape[0], CHUNK_FRAMES)])

    def soft(self, x: NDArray[np.floating], n_nearest: int, width: float) -> SoftWords:
        """The ``n_nearest`` nearest words of each row and their weights (``Vocabulary.transform_soft``)."""
        parts = [self._soft(x[i:i + CHUNK_FRAMES], n_nearest, width)
                 for i in range(0, max(x.shape[0], 1), CHUNK_FRAMES)]
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _nearest(self, x: NDArray[np.floating]) -> Words:
        z = (x - self.shift64) / self.scale64
        scores = _product(z, self.centroids64_t)
        np.subtract(self.half_sq_norms, scores, out=scores)
        return scores.argmin(axis=1).astype(np.int32, copy=False)

    def _soft(self, x: NDArray[np.floating], n_nearest: int, width: float) -> SoftWords:
        z = (x - self.shift64) / self.scale64
        # scores = (d_k - |z|^2) / 2, so d_k - d_j = 2 (scores_k - scores_j).
        scores = self.half_sq_norms - _product(z, self.centroids64_t)
        # Nearest first; ties go to the lower id, as in nearest().
        near, near_scores = smallest(scores[:, None, :], n_nearest)
        near, near_scores = near[:, 0], near_scores[:, 0]
        w = np.exp(-2.0 * (near_scores - near_scores[:, :1]) / (width * self.soft_tau))
        # A negligible tail would still count as an occurrence in the index's document
        # frequencies (and push common words over the stop share): drop it.
        w[w < MIN_SOFT_WEIGHT] = 0.0
        w /= w.sum(axis=1, keepdims=True)
        return near.astype(np.int32), w.astype(np.float32)


class FusedKernel:
    """Several vocabularies over column blocks of the same rows, searched with a few matrix products.

    With ``z_b = (x[cols_b] - shift_b) / scale_b``, every block's ``s_k = |c_k|^2 / 2 - z_b . c_k``
    is ``bias_k - x . a_k`` where ``a_k = c_k / scale_b`` on the block's columns (0 elsewhere)
    and ``bias_k = |c_k|^2 / 2 + (shift_b / scale_b) . c_k``: :meth:`scores` is one
    (n_features, n_words) product for all blocks. The soft search takes consecutive blocks of
    as many words as one run and computes each run's scores with one product of its own, the
    bias folded in as a last column (``assign_runs.py``), where that gives :meth:`scores`'s bits
    (checked once here on probe rows); then one argmin per rank over the whole run. Word ``k``
    of block ``b`` has id ``offsets[b] + k``.

    Parameters
    ----------
    kernels : sequence of VocabularyKernel
        One per block.
    columns : sequence of int sequences
        The feature columns each block's vocabulary reads.
    block_weights : sequence of float
        Multiplies each block's soft weights.
    n_features : int
        Width of the rows.
    fold : bool, default True
        False searches every run in :meth:`scores`'s columns (the same answers, a pass more).

    Attributes
    ----------
    folded : tuple of bool
        Per run of equal-sized blocks, whether its scores come from its own folded product.
    """

    def __init__(self, kernels: Sequence[VocabularyKernel], columns: Sequence[Sequence[int]],
                 block_weights: Sequence[float], n_features: int, fold: bool = True) -> None:
        self.kernels = tuple(kernels)
        self.n_blocks = len(self.kernels)
        self.offsets = np.concatenate(([0], np.cumsum([k.n_words for k in self.kernels]))).astype(np.int64)
        self.n_words = int(self.offsets[-1])
        a = np.zeros((int(n_features), self.n_words))
        bias = np.zeros(self.n_words)
        for b, (v, cols) in enumerate(zip(self.kernels, columns)):
            lo, hi = self.offsets[b], self.offsets[b + 1]
            c_t = v.centroids64_t  # (n_columns, k)
            a[list(cols), lo:hi] = c_t / v.scale64[:, None]
            bias[lo:hi] = v.half_sq_norms + (v.shift64 / v.scale64) @ c_t
        self._a, self._bias = a, bias
        # Runs of consecutive blocks with as many words (first block, count, words): their
        # scores are one (n, count, words) array, searched in one pass for all of them.
        self._runs: list[tuple[int, int, int]] = []
        for b, v in enumerate(self.kernels):
            first, count, size = self._runs[-1] if self._runs else (0, 0, -1)
            if size == v.n_words:
                self._runs[-1] = (first, count + 1, size)
            else:
                self._runs.append((b, 1, v.n_words))
        # Per block, shaped for soft_weights' (rank, block, frame) arrays.
        self._tau = np.array([v.soft_tau for v in self.kernels])[:, None]
        self._block_weight = np.array([float(w) for w in block_weights])[:, None]
        self._offsets3 = self.offsets[:-1].astype(np.int32)[None, :, None]
        # Each run's scores in one product of augmented_rows(x), the bias folded in, from the
        # first column any of its blocks reads (the rows above are 0), where that product gives
        # scores()'s bits (assign_runs.py); None: the run's columns of scores(x).
        self._run_products: list[tuple[int, NDArray[np.float64] | None]] = []
        fold = fold and self.n_words % PANEL_WORDS == 0
        for first, count, size in self._runs:
            lo, hi = int(self.offsets[first]), int(self.offsets[first]) + count * size
            col = min(min(columns[b]) for b in range(first, first + count))
            folded = bias_columns(a[col:, lo:hi], bias[lo:hi])

            def plain(x: NDArray[np.float64], lo: int = lo, hi: int = hi) -> NDArray[np.float64]:
                return self.scores(x)[:, lo:hi]

            exact = fold and folds_exactly(plain, folded, col, self._a.shape[0])
            self._run_products.append((col, folded if exact else None))
        self.folded = tuple(p is not None for _, p in self._run_products)

    def nearest(self, x: NDArray[np.number]) -> NDArray[np.int32]:
        """Nearest word of every block for each row: int32 (n_frames, n_blocks), offset ids, ties to the lower id."""
        parts = [self._nearest(x[i:i + CHUNK_FRAMES]) for i in range(0, max(x.shape[0], 1), CHUNK_FRAMES)]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def soft(self, x: NDArray[np.number], n_nearest: int, width: float) -> SoftWords:
        """Soft words of every block side by side (``VocabularySet.transform_soft``)."""
        if x.shape[0] <= CHUNK_FRAMES:
            return self._soft(x, n_nearest, width)
        parts = [self._soft(x[i:i + CHUNK_FRAMES], n_nearest, width) for i in range(0, x.shape[0], CHUNK_FRAMES)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def scores(self, x: NDArray[np.number]) -> NDArray[np.float64]:
        """(n_frames, n_words): ``|c_k|^2 / 2 - z . c_k`` of every block's words, offset ids."""
        product = _product(np.asarray(x, dtype=np.float64), self._a)
        return np.subtract(self._bias, product, out=product)

    def _nearest(self, x: NDArray[np.number]) -> NDArray[np.int32]:
        flat = self.scores(x)
        near = np.empty((flat.shape[0], self.n_blocks), dtype=np.int32)
        for b in range(self.n_blocks):
            lo, hi = int(self.offsets[b]), int(self.offsets[b + 1])
            near[:, b] = flat[:, lo:hi].argmin(axis=1) + lo
        return near

    def _soft(self, x: NDArray[np.number], n_nearest: int, width: float) -> SoftWords:
        # VocabularyKernel.soft for every block at once (same weights, same tie rule): each
        # run's scores come straight from its own product (bias folded in), contiguous, and
        # are searched in place; the same values as scores(x)'s columns of the run.
        n_frames = x.shape[0]
        rows = augmented_rows(x) if any(self.folded) else None
        flat = None if all(self.folded) else self.scores(x)
        near = np.empty((n_frames, self.n_blocks, n_nearest), dtype=np.int32)
        near_scores = np.empty((n_nearest, self.n_blocks, n_frames))
        for (first, count, size), (col, a) in zip(self._runs, self._run_products):
            if a is not None and rows is not None:
                run = (rows[:, col:] @ a)[:n_frames, :count * size].reshape(n_frames, count, size)
            else:
                assert flat is not None
                lo = int(self.offsets[first])
                run = flat[:, lo:lo + count * size].reshape(n_frames, count, size)
            for j, (ids, values) in enumerate(nearest_ranks(run, n_nearest)):
                near[:, first:first + count, j] = ids
                near_scores[j, first:first + count] = values.T
        near += self._offsets3
        weights = soft_weights(near_scores, width * self._tau, self._block_weight, MIN_SOFT_WEIGHT)
        return near.reshape(n_frames, self.n_blocks * n_nearest), weights


def _product(x: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x @ a``, each row's result independent of the other rows of the call.

    BLAS computes a single row with gemv, whose sums round differently from gemm's in the
    last bit; a lone row therefore goes through gemm as two, so a frame gets the same
    words whether it comes alone (the live path), with a clip (the build) or with other
    streams' rows (:meth:`WordAssigner.assign_many`).
    """
    if x.shape[0] == 1:
        return (np.concatenate((x, x)) @ a)[:1]
    return x @ a


class WordAssigner:
    """Feature rows -> the words a library counted, as its build did (``VocabularySet.uses_weighted_words``).

    The build, a query by example and the live window all assign through this, so a frame
    gets the same words everywhere.

    Parameters
    ----------
    vocabulary : VocabularySet
    soft_words : int, default 1
        Nearest words per frame and block (``build.soft_words``), ``>= 1``.
    soft_width : float, default 1.5
        Softness (``build.soft_width``).

    Attributes
    ----------
    weighted : bool
        Soft words of every block (else one hard word of the full vocabulary per frame).
    n_words_per_frame : int
        Columns of :meth:`assign`'s words: ``soft_words * n_blocks`` when weighted, else 1.
    n_words : int
        The vocabulary's id space.
    """

    def __init__(self, vocabulary: VocabularySet, soft_words: int = 1, soft_width: float = 1.5) -> None:
        self.soft_words = int(soft_words)
        self.soft_width = float(soft_width)
        self.weighted = vocabulary.uses_weighted_words(self.soft_words)
        self.n_words = int(vocabulary.n_words)
        self.n_words_per_frame = self.soft_words * vocabulary.n_blocks if self.weighted else 1
        self._fused = vocabulary.kernel
        self._first = vocabulary.vocabularies[0].kernel

    def assign(self, features: NDArray[np.floating]) -> tuple[NDArray[np.int32], NDArray[np.float32] | None]:
        """Words of trusted rows (float (n_frames, n_features), finite, the vocabulary's width).

        Returns
        -------
        words : int32 (n_frames, n_words_per_frame)
        weights : float32 like ``words``, or None for hard words (weight 1 each)
        """
        if self.weighted:
            return self._fused.soft(features, self.soft_words, self.soft_width)
        return self._first.nearest(features).reshape(-1, 1), None

    def assign_many(self, parts: Sequence[NDArray[np.floating]]) -> list[
            tuple[NDArray[np.int32], NDArray[np.float32] | None]]:
        """:meth:`assign` of every part (e.g. the new rows of several streams) in one kernel call.

        Each part's result is identical to ``assign(part)``: a row's words never depend on the
        other rows of a call (see ``_product``). Parts may be empty.
        """
        if not parts:
            return []
        sizes = [int(p.shape[0]) for p in parts]
        words, weights = self.assign(np.concatenate(parts) if len(parts) > 1 else parts[0])
        bounds = np.cumsum(sizes)[:-1].tolist()
        word_parts = np.split(words, bounds)
        if weights is None:
            return [(w, None) for w in word_parts]
        return list(zip(word_parts, np.split(weights, bounds)))

    def counts(self, features: NDArray[np.floating]) -> NDArray[np.float64]:
        """The rows' word histogram, float64 (n_words,): what a query by example scores."""
        words, weights = self.assign(features)
        if weights is None:
            return np.bincount(words.ravel(), minlength=self.n_words).astype(np.float64)
        return np.asarray(np.bincount(words.ravel(), weights=weights.ravel(), minlength=self.n_words), dtype=np.float64)


def check_soft(n_nearest: object, width: object, max_nearest: int, what: str) -> None:
    """Validate soft-assignment arguments: ``1 <= n_nearest <= max_nearest`` (``what`` names the bound)."""
    if (isinstance(n_nearest, bool) or not isinstance(n_nearest, (int, np.integer))
            or not 1 <= n_nearest <= max_nearest):
        raise ValueError(f"n_nearest must be an int in [1, {max_nearest}] ({what}); got {n_nearest!r}")
    if isinstance(width, bool) or not isinstance(width, (int, float, np.number)) or not (
            np.isfinite(width) and width > 0):
        raise ValueError(f"width must be finite and > 0; got {width!r}")


def as_features(features: ArrayLike, name: str, allow_empty: bool = False) -> NDArray[np.float64]:
    """Validate a feature matrix and return it as float64 (n_frames, n_features)."""
    return checked_features(features, name, allow_empty).astype(np.float64, copy=False)


def checked_features(features: ArrayLike, name: str, allow_empty: bool = False) -> NDArray[np.number]:
    """:func:`as_features` without the conversion: the validated array in its own real dtype (ints or floats).

    Floats wider than float64 are converted first (a value beyond float64's range is not finite).
    """
    x = np.asarray(features)
    if x.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a float array; got dtype {x.dtype}")
    if x.dtype.kind == "f" and x.dtype.itemsize > 8:
        x = x.astype(np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name} must be 2-D (n_frames, n_features); got shape {x.shape}")
    if x.shape[1] < 1 or (x.shape[0] < 1 and not allow_empty):
        raise ValueError(f"{name} must hold at least one frame and one feature; got shape {x.shape}")
    if x.dtype.kind == "f" and not np.isfinite(x).all():
        bad = np.argwhere(~np.isfinite(x))[0]
        raise ValueError(
            f"{name} must be finite; frame {bad[0]}, feature {bad[1]} is {x[bad[0], bad[1]]}"
        )
    return x
