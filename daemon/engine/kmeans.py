"""The k-means of one vocabulary: scaled frames -> word centroids, with the build's speed settings.

:func:`fit_centroids` is what ``Vocabulary.fit`` clusters with. With its defaults it is
scikit-learn's ``KMeans(n_clusters, n_init, random_state=seed)`` (Lloyd, k-means++ seeding
on every frame, ``max_iter`` 300), exactly as the build always fitted. Two settings trade a
little of the fit for time (``build.kmeans_init_frames``, ``build.kmeans_max_iter``;
docs/scaling.md measures both against retrieval quality):

- ``init_frames`` > 0 seeds each restart by k-means++ on a seeded random subset of that
  many frames (k-means++ costs about ``n_frames x n_clusters x (2 + ln n_clusters)`` distance
  evaluations, as much as about 20 Lloyd iterations on 100,000 frames), then runs Lloyd on every frame from there;
- ``max_iter`` caps the Lloyd iterations of each restart (they stop earlier once no frame
  changes its word, or the centroids move less than scikit-learn's ``tol``).

scikit-learn is imported lazily, so the live daemon never loads it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["fit_centroids", "KMeansFit", "distinct_rows", "DEFAULT_MAX_ITER"]

#: scikit-learn's own default number of Lloyd iterations per restart.
DEFAULT_MAX_ITER = 300


class KMeansFit:
    """The kept restart of :func:`fit_centroids`: ``centroids`` float64 (n_clusters, n_features),
    ``inertia`` (sum of squared distances to the nearest centroid) and ``n_iter`` (Lloyd iterations)."""

    __slots__ = ("centroids", "inertia", "n_iter")

    def __init__(self, centroids: NDArray[np.float64], inertia: float, n_iter: int) -> None:
        self.centroids = centroids
        self.inertia = inertia
        self.n_iter = n_iter


def fit_centroids(z: NDArray[np.float64], n_clusters: int, *, seed: int, n_init: int,
                  init_frames: int = 0, max_iter: int = DEFAULT_MAX_ITER) -> KMeansFit:
    """K-means of the rows of ``z`` (float64 (n_frames, n_features), at least ``n_clusters`` distinct rows).

    ``init_frames`` 0 (or at least ``n_frames``): scikit-learn's ``KMeans`` as it is, its
    ``n_init`` restarts each seeded by k-means++ on every row. Else each restart ``r`` draws
    ``init_frames`` rows (without replacement, ``np.random.default_rng([seed, r])``), seeds
    k-means++ on them and runs Lloyd on every row; the restart of lowest inertia is kept, the
    first on a tie, as scikit-learn does. A subset with fewer than ``n_clusters`` distinct rows
    is seeded on every row instead. The same arguments give the same centroids.
    """
    from sklearn.cluster import KMeans, kmeans_plusplus  # lazy: the live daemon never imports sklearn

    if not init_frames or init_frames >= z.shape[0]:
        km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed, max_iter=max_iter).fit(z)
        return KMeansFit(km.cluster_centers_, float(km.inertia_), int(km.n_iter_))

    best: KMeansFit | None = None
    for r in range(n_init):
        rows = np.sort(np.random.default_rng([seed, r]).choice(z.shape[0], size=init_frames, replace=False))
        subset = z[rows]
        if distinct_rows(subset, n_clusters) < n_clusters:
            subset = z
        centers, _ = kmeans_plusplus(subset, n_clusters, random_state=np.random.RandomState([seed, r]))
        km = KMeans(n_clusters=n_clusters, init=centers, n_init=1, max_iter=max_iter).fit(z)
        if best is None or km.inertia_ < best.inertia:
            best = KMeansFit(km.cluster_centers_, float(km.inertia_), int(km.n_iter_))
    assert best is not None  # n_init >= 1 (checked by Vocabulary)
    return best


def distinct_rows(z: NDArray[np.float64], enough: int) -> int:
    """The number of distinct rows of ``z`` when it is below ``enough``, else some number >= ``enough``.

    A hash of each row's bits is a cheap lower bound (equal rows hash alike; ``-0.0`` is
    folded into ``0.0`` first, as ``np.unique`` compares values): only a bound below
    ``enough`` pays for the exact count, a sort of the rows.

    >>> distinct_rows(np.array([[0.0, 1.0], [-0.0, 1.0], [2.0, 1.0]]), 3)
    2
    """
    bits = np.ascontiguousarray(z + 0.0).view(np.uint64)
    odd = np.random.default_rng(0).integers(1, 2**62, size=z.shape[1], dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    n_hashes = int(np.unique((bits * odd).sum(axis=1, dtype=np.uint64)).size)  # mod 2**64
    if n_hashes >= enough:
        return n_hashes
    return int(np.unique(z, axis=0).shape[0])
