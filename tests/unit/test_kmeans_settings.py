"""The k-means speed settings (issue 14, build): ``build.kmeans_init_frames`` seeds k-means++ on
a subset, ``build.kmeans_max_iter`` caps Lloyd; their defaults fit exactly scikit-learn's
``KMeans`` as the build always did, both reach every vocabulary of a build, and both are
range-checked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from sklearn.cluster import KMeans

from motionwords.daemon import build
from motionwords.daemon.config import BuildConfig, load_config
from motionwords.daemon.engine import kmeans
from motionwords.daemon.engine.features import N_FEATURES
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import ConfigError

SMALL = {"n_words": 12, "limb_words": 10, "root_words": 4}


@dataclass
class _Clip:
    """The part of ``build.ClipData`` that ``fit_library`` reads."""

    features: np.ndarray


def _blobs(n_frames: int = 1500, n_features: int = 5, seed: int = 0) -> np.ndarray:
    """Frames around 20 random centres: k-means has structure to find and restarts that differ."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=4.0, size=(20, n_features))
    return centres[rng.integers(0, 20, size=n_frames)] + rng.normal(size=(n_frames, n_features))


def test_the_build_defaults_are_the_fast_k_means() -> None:
    config = BuildConfig()
    assert (config.kmeans_n_init, config.kmeans_init_frames, config.kmeans_max_iter) == (3, 20000, 20)
    assert load_config(None, {}).build == config  # config/default.toml agrees


def test_the_functions_defaults_are_scikit_learns_kmeans_bit_for_bit() -> None:
    z = _blobs()
    reference = KMeans(n_clusters=15, n_init=3, random_state=4).fit(z)
    for init_frames in (0, z.shape[0], z.shape[0] + 1):  # a subset of every frame is every frame
        fit = kmeans.fit_centroids(z, 15, seed=4, n_init=3, init_frames=init_frames)
        np.testing.assert_array_equal(fit.centroids, reference.cluster_centers_)
        assert fit.inertia == reference.inertia_ and fit.n_iter == reference.n_iter_
    vocab = Vocabulary(n_words=15, scaling="raw", seed=4).fit(z)
    np.testing.assert_array_equal(vocab.centroids_, reference.cluster_centers_.astype(np.float32))


def test_init_frames_seeds_on_a_seeded_subset_then_runs_lloyd_on_every_frame(monkeypatch) -> None:
    from sklearn import cluster

    seen: list[int] = []
    original = cluster.kmeans_plusplus

    def spy(x, n_clusters, **kwargs):
        seen.append(x.shape[0])
        return original(x, n_clusters, **kwargs)

    monkeypatch.setattr(cluster, "kmeans_plusplus", spy)
    z = _blobs()
    fit = kmeans.fit_centroids(z, 15, seed=1, n_init=2, init_frames=300)
    assert seen == [300, 300]  # one seeding per restart, each on 300 frames
    again = kmeans.fit_centroids(z, 15, seed=1, n_init=2, init_frames=300)
    np.testing.assert_array_equal(fit.centroids, again.centroids)  # same arguments, same centroids
    other = kmeans.fit_centroids(z, 15, seed=2, n_init=2, init_frames=300)
    assert not np.array_equal(fit.centroids, other.centroids)
    # Lloyd ran on every frame: the kept centroids are the means of their frames over all of z.
    words = ((z[:, None, :] - fit.centroids[None]) ** 2).sum(-1).argmin(1)
    means = np.stack([z[words == k].mean(0) for k in range(15)])
    np.testing.assert_allclose(fit.centroids, means, atol=1e-3)
    assert fit.inertia == pytest.approx(float(((z - fit.centroids[words]) ** 2).sum()), rel=1e-3)


def test_init_frames_keeps_the_restart_of_lowest_inertia(monkeypatch) -> None:
    from sklearn import cluster

    restarts: list[float] = []

    class Recording(cluster.KMeans):
        def fit(self, *args, **kwargs):
            fitted = super().fit(*args, **kwargs)
            restarts.append(float(fitted.inertia_))
            return fitted

    monkeypatch.setattr(cluster, "KMeans", Recording)
    for data_seed in range(8):
        restarts.clear()
        best = kmeans.fit_centroids(_blobs(n_frames=600, seed=data_seed), 15, seed=0, n_init=4, init_frames=200)
        assert len(restarts) == 4 and best.inertia == min(restarts)
        if restarts.index(min(restarts)) not in (0, 3):
            break
    else:
        pytest.fail("no data where the best restart is neither the first nor the last")  # the test would be weak


def test_a_subset_of_too_few_distinct_frames_seeds_on_every_frame() -> None:
    rng = np.random.default_rng(0)
    z = np.repeat(rng.normal(size=(1, 3)), 995, axis=0)
    z = np.concatenate([z, rng.normal(size=(8, 3)) * 5])  # 9 distinct rows, 8 of them rare
    fit = kmeans.fit_centroids(z, 9, seed=0, n_init=1, init_frames=50)
    assert np.unique(fit.centroids, axis=0).shape[0] == 9  # every distinct row found its own word


def test_max_iter_caps_every_restart() -> None:
    z = _blobs(n_frames=3000, n_features=8)
    free = kmeans.fit_centroids(z, 40, seed=0, n_init=2)
    assert free.n_iter > 2
    for init_frames in (0, 500):
        capped = kmeans.fit_centroids(z, 40, seed=0, n_init=2, init_frames=init_frames, max_iter=2)
        assert capped.n_iter <= 2 and not np.array_equal(capped.centroids, free.centroids)


def test_both_settings_reach_every_vocabulary_of_a_build() -> None:
    rng = np.random.default_rng(0)
    clips = [_Clip(rng.normal(size=(120, N_FEATURES)).astype(np.float32)) for _ in range(5)]
    today, _, _ = build.fit_library(clips, BuildConfig(kmeans_init_frames=0, kmeans_max_iter=300, **SMALL))
    fast, _, _ = build.fit_library(clips, BuildConfig(kmeans_init_frames=100, kmeans_max_iter=3, **SMALL))
    assert [(v.init_frames, v.max_iter) for v in today.vocabularies] == [(0, 300)] * 3
    assert [(v.init_frames, v.max_iter) for v in fast.vocabularies] == [(100, 3)] * 3
    for a, b in zip(today.vocabularies, fast.vocabularies):
        np.testing.assert_array_equal(a.scale_, b.scale_)  # the scaling uses every frame in both
        assert not np.array_equal(a.centroids_, b.centroids_)


@pytest.mark.parametrize(("key", "bad"), [("kmeans_init_frames", -1), ("kmeans_init_frames", 199),
                                          ("kmeans_init_frames", 1.5), ("kmeans_max_iter", 0),
                                          ("kmeans_max_iter", True)])
def test_settings_are_range_checked(key: str, bad: object) -> None:
    with pytest.raises(ConfigError, match=f"build.{key}"):
        load_config(None, {f"build.{key}": bad})


def test_init_frames_may_equal_the_largest_vocabulary() -> None:
    assert load_config(None, {"build.kmeans_init_frames": 200}).build.kmeans_init_frames == 200
    with pytest.raises(ConfigError, match="largest vocabulary"):
        load_config(None, {"build.kmeans_init_frames": 100, "build.limb_words": 150, "build.n_words": 120})
    with pytest.raises(ValueError, match="init_frames"):
        Vocabulary(n_words=20, init_frames=10).fit(_blobs())
    with pytest.raises(ValueError, match="max_iter"):
        Vocabulary(n_words=20, max_iter=0).fit(_blobs())
