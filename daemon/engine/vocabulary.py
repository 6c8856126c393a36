"""The motion-word vocabulary: k-means over per-frame features, frame -> nearest word.

:class:`Vocabulary` scales and weighs the 41-D per-frame features (19 relational
features and their velocities, Zhang 2008, plus root motion) and clusters them with
k-means; each centroid is one "motion word" and every frame maps to the id of its
nearest centroid. Fitting uses scikit-learn's ``KMeans`` (through ``kmeans.py``, which imports
it lazily so the live daemon never loads it); mapping frames to words is
numpy only, in ``assign.py``. Computing the features lives in ``features.py``, counting words into
documents in ``index.py`` and saving a fitted vocabulary in ``store.py``.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.assign import MIN_SOFT_WEIGHT, VocabularyKernel, as_features, check_soft
from motionwords.daemon.engine.kmeans import DEFAULT_MAX_ITER, distinct_rows, fit_centroids

__all__ = ["Vocabulary", "SCALINGS", "MIN_STD", "MIN_SOFT_WEIGHT"]

log = logging.getLogger(__name__)

#: Accepted values of ``Vocabulary(scaling=...)``.
SCALINGS: tuple[str, ...] = ("raw", "zscore")

#: Floor on a feature's standard deviation under ``scaling="zscore"``. Features are
#: in body units (or body units per second), so a spread below a thousandth of a
#: body unit is sensor noise; without the floor a feature that is constant in the
#: training clips would turn that noise into huge z-scores and swamp the distance.
MIN_STD = 1e-3


class Vocabulary:
    """K-means vocabulary of motion words over scaled per-frame features.

    A frame ``x`` (one row of features) is scaled to ``z = (x - shift_) / scale_``
    and mapped to ``argmin_k ||z - centroids_[k]||^2``. With ``scaling="raw"``
    ``shift_ = 0`` and ``scale_ = 1 / weights``; with ``scaling="zscore"`` they are the
    per-feature mean and ``sigma / weights``, ``sigma`` the standard deviation of the
    training frames floored at :data:`MIN_STD`. A column's weight ``w`` thus multiplies
    its scaled value, so k-means sees its spread ``w`` times larger (``w^2`` in the
    squared distance); being folded into ``scale_``, weights need no storage of their
    own and a loaded vocabulary applies them without knowing them.

    Parameters
    ----------
    n_words : int, default 200
        Number of motion words (k-means clusters).
    scaling : {"raw", "zscore"}, default "zscore"
        ``"raw"`` uses the features as they come (already body-size normalised);
        ``"zscore"`` standardises each feature over the training frames.
    seed : int, default 0
        Seed of the training-frame subsample and of ``KMeans(random_state=seed)``;
        the same features and seed give the same words.
    max_fit_frames : int, default 100_000
        At most this many frames, drawn without replacement, are clustered (the
        scaling statistics always use every frame).
    n_init : int, default 3
        k-means restarts; the run with the lowest inertia is kept.
    init_frames : int, default 0
        0 seeds each restart by k-means++ on every clustered frame; else on a seeded random
        subset of this many of them (at least ``n_words``), Lloyd then running on all
        (``kmeans.fit_centroids``).
    max_iter : int, default 300
        At most this many Lloyd iterations per restart.
    weights : float (n_features,) or None, default None
        Per-column weights, each finite and > 0; ``None`` weighs every column 1
        (see ``features.column_weights`` for the motion features' groups).

    Attributes
    ----------
    shift_ : float32 (n_features,)
        Subtracted from each feature before clustering.
    scale_ : float32 (n_features,)
        Divides each shifted feature; always > 0.
    centroids_ : float32 (n_words, n_features)
        Word centroids in the scaled space.
    kernel : VocabularyKernel
        The nearest-word search over them (``assign.py``), which :meth:`transform` and
        :meth:`transform_soft` call after validating.

    Examples
    --------
    >>> import numpy as np
    >>> features = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [5.1, 5.0]])
    >>> vocab = Vocabulary(n_words=2, scaling="raw").fit(features)
    >>> words = vocab.transform(features)
    >>> bool(words[0] == words[1] and words[2] == words[3] and words[0] != words[2])
    True
    """

    def __init__(
        self,
        n_words: int = 200,
        scaling: str = "zscore",
        seed: int = 0,
        max_fit_frames: int = 100_000,
        n_init: int = 3,
        weights: ArrayLike | None = None,
        init_frames: int = 0,
        max_iter: int = DEFAULT_MAX_ITER,
    ) -> None:
        self.n_words = n_words
        self.scaling = scaling
        self.seed = seed
        self.max_fit_frames = max_fit_frames
        self.n_init = n_init
        self.weights = weights
        self.init_frames = init_frames
        self.max_iter = max_iter

    # ------------------------------------------------------------------ fitting

    def fit(self, features: ArrayLike) -> Vocabulary:
        """Learn the scaling and the word centroids from training frames.

        Parameters
        ----------
        features : float (n_frames, n_features)
            Per-frame features of every training clip, stacked. Must be finite.

        Returns
        -------
        self : Vocabulary

        Raises
        ------
        ValueError
            On a bad parameter (``weights`` of another width than the features
            included), non-finite or wrongly shaped features, or fewer distinct
            (scaled) frames in the clustered sample than ``n_words``.
        """
        self._check_params()
        x = as_features(features, "features")
        n_frames, n_features = x.shape

        weights = self._check_weights(n_features)
        if self.scaling == "zscore":
            shift = x.mean(axis=0)
            scale = np.maximum(x.std(axis=0), MIN_STD) / weights
        else:
            shift = np.zeros(n_features)
            scale = 1.0 / weights
        shift32 = shift.astype(np.float32)
        scale32 = scale.astype(np.float32)

        if n_frames > self.max_fit_frames:
            rng = np.random.default_rng(self.seed)
            rows = np.sort(rng.choice(n_frames, size=self.max_fit_frames, replace=False))
            x = x[rows]
        # Scale with the float32 statistics that are stored, so the centroids live
        # in exactly the space that transform() maps frames into.
        z = (x - shift32.astype(np.float64)) / scale32.astype(np.float64)

        n_distinct = distinct_rows(z, self.n_words)
        if n_distinct < self.n_words:
            raise ValueError(
                f"Vocabulary.fit needs at least n_words={self.n_words} distinct frames to "
                f"build {self.n_words} motion words; the {z.shape[0]} frames clustered hold "
                f"only {n_distinct} distinct ones. Use fewer words or more training clips."
            )

        kmeans = fit_centroids(z, self.n_words, seed=self.seed, n_init=self.n_init,
                               init_frames=self.init_frames, max_iter=self.max_iter)
        log.debug(
            "k-means: %d words over %d frames x %d features, inertia %.4g, %d iterations",
            self.n_words, z.shape[0], n_features, kmeans.inertia, kmeans.n_iter,
        )
        self._set_state(shift32, scale32, kmeans.centroids.astype(np.float32))
        return self

    def fit_transform(self, features: ArrayLike) -> NDArray[np.int32]:
        """:meth:`fit` on ``features``, then :meth:`transform` them; int32 (n_frames,)."""
        return self.fit(features).transform(features)

    @classmethod
    def from_arrays(
        cls, shift: ArrayLike, scale: ArrayLike, centroids: ArrayLike, **params: Any
    ) -> Vocabulary:
        """Rebuild a fitted vocabulary from its learned arrays (used when loading).

        Parameters
        ----------
        shift, scale : float (n_features,)
            As :attr:`shift_` and :attr:`scale_`; ``scale`` must be > 0.
        centroids : float (n_words, n_features)
            As :attr:`centroids_`.
        **params
            Constructor parameters (``scaling``, ``seed``, ...). ``n_words``, when
            given, must equal the number of centroids; it defaults to it.

        Raises
        ------
        ValueError
            On inconsistent shapes, non-finite values, a non-positive scale or an
            unknown parameter.
        """
        c = np.asarray(centroids)
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
            raise ValueError(f"centroids must be 2-D (n_words, n_features); got shape {c.shape}")
        n_words, n_features = c.shape
        if params.setdefault("n_words", n_words) != n_words:
            raise ValueError(f"n_words={params['n_words']!r} but {n_words} centroids were given")
        try:
            vocab = cls(**params)
        except TypeError as exc:
            raise ValueError(f"Vocabulary.from_arrays: {exc}") from exc
        vocab._check_params()
        arrays = {}
        for name, value in (("shift", shift), ("scale", scale), ("centroids", c)):
            a = np.asarray(value)
            if a.dtype.kind not in "fiu":
                raise ValueError(f"{name} must be numeric; got dtype {a.dtype}")
            a = a.astype(np.float32)
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds non-finite values")
            arrays[name] = a
        for name in ("shift", "scale"):
            if arrays[name].shape != (n_features,):
                raise ValueError(
                    f"{name} must have shape ({n_features},) to match the centroids; "
                    f"got {arrays[name].shape}"
                )
        if not (arrays["scale"] > 0).all():
            raise ValueError("scale must be > 0 for every feature")
        vocab._set_state(arrays["shift"], arrays["scale"], arrays["centroids"])
        return vocab

    # ---------------------------------------------------------------- transform

    def transform(self, features: ArrayLike) -> NDArray[np.int32]:
        """Map each frame to the id of its nearest word.

        Parameters
        ----------
        features : float (n_frames, n_features)
            Per-frame features, finite, with the width seen in :meth:`fit`.

        Returns
        -------
        words : int32 (n_frames,)
            Word ids in ``[0, n_words)``; ties go to the lower id.

        Raises
        ------
        ValueError
            If the vocabulary is not fitted or the features are malformed.
        """
        self._check_fitted()
        x = as_features(features, "features", allow_empty=True)
        if x.shape[1] != self.n_features_in_:
            raise ValueError(
                f"features have {x.shape[1]} columns; this vocabulary was fitted on "
                f"{self.n_features_in_}"
            )
        return self.kernel.nearest(x)

    def transform_soft(
        self, features: ArrayLike, n_nearest: int = 3, width: float = 1.5
    ) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
        """Map each frame to its ``n_nearest`` words, weighted by distance (soft assignment).

        With ``d_k`` the squared distance of the scaled frame to word ``k`` and ``k_1``
        its nearest word, word ``k`` of the ``n_nearest`` nearest gets
        ``exp(-(d_k - d_{k_1}) / tau)`` (0 below :data:`MIN_SOFT_WEIGHT`), normalised to
        sum 1 over them, where
        ``tau = width * median_k (min_{j != k} |c_k - c_j| / 2)^2``: ``width`` times the
        median squared distance from a word to the boundary with its nearest neighbour,
        a scale learned from the centroids alone (so a loaded vocabulary has it too).

        Parameters
        ----------
        features : float (n_frames, n_features)
            As :meth:`transform`.
        n_nearest : int, default 3
            Words per frame, ``1 <= n_nearest <= n_words``; 1 is :meth:`transform`.
        width : float, default 1.5
            Softness, finite and > 0 (larger spreads the weight more evenly).

        Returns
        -------
        words : int32 (n_frames, n_nearest)
            Nearest first; column 0 equals :meth:`transform`.
        weights : float32 (n_frames, n_nearest)
            In ``[0, 1]``, each row summing to 1 (to float32 rounding).

        Raises
        ------
        ValueError
            If not fitted, malformed features, or a bad ``n_nearest`` or ``width``.
        """
        self._check_fitted()
        x = as_features(features, "features", allow_empty=True)
        if x.shape[1] != self.n_features_in_:
            raise ValueError(
                f"features have {x.shape[1]} columns; this vocabulary was fitted on "
                f"{self.n_features_in_}"
            )
        check_soft(n_nearest, width, self.n_words, "n_words")
        return self.kernel.soft(x, int(n_nearest), float(width))

    # --------------------------------------------------------------- properties

    @property
    def n_features_in_(self) -> int:
        """Number of features per frame seen in :meth:`fit`."""
        self._check_fitted()
        return int(self.centroids_.shape[1])

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` or :meth:`from_arrays` has set the learned state."""
        return hasattr(self, "centroids_")

    def __repr__(self) -> str:
        return (
            f"Vocabulary(n_words={self.n_words!r}, scaling={self.scaling!r}, seed={self.seed!r}, "
            f"max_fit_frames={self.max_fit_frames!r}, n_init={self.n_init!r})"
        )

    # ---------------------------------------------------------------- internals

    def _check_params(self) -> None:
        for name in ("n_words", "seed", "max_fit_frames", "n_init", "init_frames", "max_iter"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"Vocabulary {name} must be an int; got {value!r}")
        if self.n_words < 1:
            raise ValueError(f"Vocabulary n_words must be >= 1; got {self.n_words}")
        if self.n_init < 1:
            raise ValueError(f"Vocabulary n_init must be >= 1; got {self.n_init}")
        if self.max_iter < 1:
            raise ValueError(f"Vocabulary max_iter must be >= 1; got {self.max_iter}")
        if self.init_frames != 0 and self.init_frames < self.n_words:
            raise ValueError(
                f"Vocabulary init_frames must be 0 (seed on every frame) or >= n_words={self.n_words}; "
                f"got {self.init_frames}"
            )
        if self.seed < 0:
            raise ValueError(f"Vocabulary seed must be >= 0; got {self.seed}")
        if self.max_fit_frames < self.n_words:
            raise ValueError(
                f"Vocabulary max_fit_frames must be >= n_words={self.n_words}; "
                f"got {self.max_fit_frames}"
            )
        if self.scaling not in SCALINGS:
            raise ValueError(f"Vocabulary scaling must be one of {SCALINGS}; got {self.scaling!r}")

    def _check_weights(self, n_features: int) -> NDArray[np.float64]:
        if self.weights is None:
            return np.ones(n_features)
        w = np.asarray(self.weights)
        if w.dtype.kind not in "fiu" or w.shape != (n_features,):
            raise ValueError(
                f"Vocabulary weights must be {n_features} numbers, one per feature column; "
                f"got {w.dtype} of shape {w.shape}"
            )
        w = w.astype(np.float64)
        if not (np.isfinite(w).all() and (w > 0).all()):
            bad = int(np.flatnonzero(~(np.isfinite(w) & (w > 0)))[0])
            raise ValueError(f"Vocabulary weights must be finite and > 0; weights[{bad}] = {float(w[bad])!r}")
        return w

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise ValueError(
                "this Vocabulary is not fitted; call fit() or build it with Vocabulary.from_arrays()"
            )

    def _set_state(
        self, shift: NDArray[np.float32], scale: NDArray[np.float32], centroids: NDArray[np.float32]
    ) -> None:
        for a in (shift, scale, centroids):
            a.flags.writeable = False
        self.shift_ = shift
        self.scale_ = scale
        self.centroids_ = centroids
        self.n_words = int(centroids.shape[0])
        # The nearest-word search (float64 copies for the hot path), made once here.
        self.kernel = VocabularyKernel(shift, scale, centroids)
