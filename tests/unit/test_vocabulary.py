"""Vocabulary: k-means motion words, scaling, nearest-centroid mapping, rebuild from arrays."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine.vocabulary import MIN_STD, Vocabulary


def _blobs(n_per: int = 50, n_features: int = 38, n_centres: int = 6, seed: int = 1) -> np.ndarray:
    """Well-separated Gaussian blobs: unambiguous clusters for k-means."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=10.0, size=(n_centres, n_features))
    points = centres[:, None, :] + rng.normal(scale=0.1, size=(n_centres, n_per, n_features))
    return points.reshape(-1, n_features)


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two labelings group the frames identically (up to renaming the labels)."""
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def test_toy_two_words_hand_worked() -> None:
    # Raw scaling, two 1-D clusters {0, 0.2} and {10, 10.2}: k-means centroids are
    # the cluster means 0.1 and 10.1; 4.0 is nearer 0.1 (3.9 < 6.1), 6.0 nearer 10.1.
    x = np.array([[0.0], [0.2], [10.0], [10.2]])
    vocab = Vocabulary(n_words=2, scaling="raw", seed=0).fit(x)
    np.testing.assert_allclose(np.sort(vocab.centroids_[:, 0]), [0.1, 10.1], rtol=1e-6)
    words = vocab.transform(np.array([[4.0], [6.0]]))
    low = int(np.argmin(vocab.centroids_[:, 0]))
    assert words.tolist() == [low, 1 - low]
    assert vocab.shift_.tolist() == [0.0] and vocab.scale_.tolist() == [1.0]


def test_fit_state_dtypes_shapes_and_properties() -> None:
    x = _blobs()
    vocab = Vocabulary(n_words=6, seed=3, n_init=1).fit(x)
    assert vocab.centroids_.dtype == np.float32 and vocab.centroids_.shape == (6, 38)
    assert vocab.shift_.dtype == np.float32 and vocab.shift_.shape == (38,)
    assert vocab.scale_.dtype == np.float32 and vocab.scale_.shape == (38,)
    assert vocab.n_words == 6 and vocab.n_features_in_ == 38
    words = vocab.transform(x)
    assert words.dtype == np.int32 and words.shape == (x.shape[0],)
    # Six separated blobs, six words: each blob is exactly one word.
    assert _same_partition(words, np.repeat(np.arange(6), 50))


def test_determinism_with_a_seed() -> None:
    x = _blobs(n_centres=4) + np.random.default_rng(9).normal(scale=3.0, size=(200, 38))
    a = Vocabulary(n_words=12, seed=5, n_init=2).fit(x)
    b = Vocabulary(n_words=12, seed=5, n_init=2).fit(x)
    np.testing.assert_array_equal(a.centroids_, b.centroids_)
    np.testing.assert_array_equal(a.transform(x), b.transform(x))


def test_subsample_is_seeded_and_used() -> None:
    x = _blobs(n_per=100, n_centres=3)
    a = Vocabulary(n_words=3, seed=2, max_fit_frames=30, n_init=1).fit(x)
    b = Vocabulary(n_words=3, seed=2, max_fit_frames=30, n_init=1).fit(x)
    np.testing.assert_array_equal(a.centroids_, b.centroids_)
    # zscore statistics use every frame, not just the sample.
    np.testing.assert_allclose(a.shift_, x.mean(axis=0), rtol=1e-5, atol=1e-5)
    assert _same_partition(a.transform(x), np.repeat(np.arange(3), 100))


def test_transform_equals_sklearn_predict_on_the_same_centroids() -> None:
    from sklearn.cluster import KMeans

    rng = np.random.default_rng(4)
    x = rng.normal(size=(500, 38))
    vocab = Vocabulary(n_words=20, seed=0, n_init=1).fit(x)
    z = (x - vocab.shift_.astype(np.float64)) / vocab.scale_.astype(np.float64)
    km = KMeans(n_clusters=20, n_init=1, random_state=0).fit(z)
    km.cluster_centers_ = vocab.centroids_.astype(np.float64)
    np.testing.assert_array_equal(vocab.transform(x), km.predict(z))
    np.testing.assert_array_equal(vocab.kernel.nearest(x), vocab.transform(x))


def test_transform_is_exact_far_from_the_origin() -> None:
    # Raw features offset by 1e4: the ||x||^2 - 2x.c + ||c||^2 trick in float32 would
    # lose the 1e-3 differences between these centroids; brute force in float64 is truth.
    rng = np.random.default_rng(6)
    centroids = 1e4 + rng.normal(scale=1e-2, size=(30, 5))
    x = 1e4 + rng.normal(scale=1e-2, size=(400, 5))
    vocab = Vocabulary.from_arrays(np.zeros(5), np.ones(5), centroids, scaling="raw")
    c = vocab.centroids_.astype(np.float64)
    brute = ((x[:, None, :] - c[None]) ** 2).sum(axis=2).argmin(axis=1)
    np.testing.assert_array_equal(vocab.transform(x), brute)


def test_zscore_versus_raw() -> None:
    # Column 0 is uniform on [-100, 100] (no clusters, huge variance); column 1 is two
    # tight modes at -1 and +1. Raw 2-means splits on the big column 0. Standardised,
    # splitting on column 1 leaves within-cluster variance 1 (all of column 0) + ~0,
    # splitting column 0 at its median leaves 3/12 * 1 + 1 = 1.25, so zscore splits on
    # column 1.
    rng = np.random.default_rng(7)
    col0 = rng.uniform(-100, 100, size=400)
    col1 = np.where(rng.random(400) < 0.5, -1.0, 1.0) + rng.normal(scale=0.01, size=400)
    x = np.stack([col0, col1], axis=1)
    raw = Vocabulary(n_words=2, scaling="raw", seed=0).fit(x)
    zs = Vocabulary(n_words=2, scaling="zscore", seed=0).fit(x)
    assert _same_partition(raw.transform(x), col0 > np.median(raw.centroids_[:, 0]))
    assert _same_partition(zs.transform(x), col1 > 0)
    np.testing.assert_allclose(zs.shift_, x.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(zs.scale_, x.std(axis=0), rtol=1e-5)
    assert raw.shift_.tolist() == [0.0, 0.0] and raw.scale_.tolist() == [1.0, 1.0]


def test_constant_feature_std_is_floored() -> None:
    x = _blobs(n_features=3, n_centres=3)
    x[:, 1] = 0.25
    vocab = Vocabulary(n_words=3, seed=0, n_init=1).fit(x)
    assert vocab.scale_[1] == np.float32(MIN_STD)
    words = vocab.transform(x + np.array([0.0, 0.01, 0.0]))
    assert _same_partition(words, np.repeat(np.arange(3), 50))


def test_fewer_distinct_frames_than_words_raises() -> None:
    x = np.repeat(np.eye(3), 10, axis=0)
    with pytest.raises(ValueError, match="only 3 distinct"):
        Vocabulary(n_words=4, scaling="raw").fit(x)


def test_fit_transform_and_from_arrays_round_trip() -> None:
    x = _blobs()
    vocab = Vocabulary(n_words=6, seed=1, n_init=1)
    words = vocab.fit_transform(x)
    again = Vocabulary.from_arrays(vocab.shift_, vocab.scale_, vocab.centroids_, scaling="zscore", seed=1)
    assert again.n_words == 6 and again.seed == 1 and again.n_features_in_ == 38
    np.testing.assert_array_equal(again.transform(x), words)
    assert not again.centroids_.flags.writeable


@pytest.mark.parametrize(
    "shift, scale, centroids, params, match",
    [
        (np.zeros(3), np.ones(3), np.zeros((2, 4)), {}, "shift must have shape"),
        (np.zeros(4), np.zeros(4), np.zeros((2, 4)), {}, "scale must be > 0"),
        (np.zeros(4), np.ones(4), np.full((2, 4), np.nan), {}, "non-finite"),
        (np.zeros(4), np.ones(4), np.zeros(4), {}, "2-D"),
        (np.zeros(4), np.ones(4), np.zeros((2, 4)), {"n_words": 3}, "n_words=3"),
        (np.zeros(4), np.ones(4), np.zeros((2, 4)), {"scaling": "minmax"}, "scaling"),
        (np.zeros(4), np.ones(4), np.zeros((2, 4)), {"colour": 1}, "colour"),
    ],
)
def test_from_arrays_rejects_inconsistent_state(shift, scale, centroids, params, match) -> None:
    with pytest.raises(ValueError, match=match):
        Vocabulary.from_arrays(shift, scale, centroids, **params)


def test_transform_validates_input() -> None:
    vocab = Vocabulary(n_words=3, n_init=1).fit(_blobs(n_features=4, n_centres=3))
    with pytest.raises(ValueError, match="4"):
        vocab.transform(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="finite"):
        vocab.transform(np.array([[0.0, np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="2-D"):
        vocab.transform(np.zeros(4))
    assert vocab.transform(np.zeros((0, 4))).shape == (0,)
    with pytest.raises(ValueError, match="not fitted"):
        Vocabulary().transform(np.zeros((1, 4)))


@pytest.mark.parametrize(
    "params, match",
    [({"n_words": 0}, "n_words"), ({"scaling": "std"}, "scaling"), ({"n_init": 0}, "n_init"),
     ({"max_fit_frames": 1}, "max_fit_frames"), ({"seed": 1.5}, "seed")],
)
def test_fit_validates_parameters(params, match) -> None:
    with pytest.raises(ValueError, match=match):
        Vocabulary(**{"n_words": 3, **params}).fit(_blobs(n_features=2, n_centres=3))


def test_transform_in_blocks_equals_one_block(monkeypatch) -> None:
    from motionwords.daemon.engine import assign

    rng = np.random.default_rng(11)
    x = rng.normal(size=(100, 5))
    vocab = Vocabulary(n_words=9, n_init=1).fit(x)
    whole = vocab.transform(x)
    soft_words, soft_weights = vocab.transform_soft(x, n_nearest=3)
    monkeypatch.setattr(assign, "CHUNK_FRAMES", 7)  # 100 = 14 blocks of 7 + 2
    np.testing.assert_array_equal(vocab.transform(x), whole)
    words, weights = vocab.transform_soft(x, n_nearest=3)
    np.testing.assert_array_equal(words, soft_words)
    np.testing.assert_array_equal(weights, soft_weights)


def test_weights_fold_into_the_scale_by_hand() -> None:
    # raw: scale_ = 1 / w = (0.5, 2); zscore: scale_ = std / w, std of (0, 2) = 1 per column.
    x = np.array([[0.0, 0.0], [2.0, 2.0], [0.0, 2.0], [2.0, 0.0]])
    raw = Vocabulary(n_words=2, scaling="raw", weights=[2.0, 0.5]).fit(x)
    np.testing.assert_array_equal(raw.scale_, [0.5, 2.0])
    np.testing.assert_array_equal(raw.shift_, [0.0, 0.0])
    zs = Vocabulary(n_words=2, scaling="zscore", weights=[2.0, 0.5]).fit(x)
    np.testing.assert_allclose(zs.scale_, [0.5, 2.0], rtol=1e-6)
    np.testing.assert_allclose(zs.shift_, [1.0, 1.0], rtol=1e-6)


def test_a_weight_decides_which_axis_the_words_split() -> None:
    # Corners (0,0), (0,1), (3,0), (3,1) with two words: unweighted, the x gap of 3 beats
    # the y gap of 1 (inertia 4 * 0.5^2 = 1 against 4 * 1.5^2 = 9), so words split by x.
    # Weighting y by 10 makes its gap 10 > 3: the words now split by y.
    x = np.array([[0.0, 0.0], [0.0, 1.0], [3.0, 0.0], [3.0, 1.0]])
    plain = Vocabulary(n_words=2, scaling="raw", seed=0).fit_transform(x)
    tall = Vocabulary(n_words=2, scaling="raw", seed=0, weights=[1.0, 10.0]).fit_transform(x)
    assert plain[0] == plain[1] != plain[2] == plain[3]
    assert tall[0] == tall[2] != tall[1] == tall[3]


@pytest.mark.parametrize(
    "weights, match",
    [([1.0], "2 numbers"), ([1.0, 0.0], r"weights\[1\] = 0.0"), ([np.nan, 1.0], "finite"),
     (["a", "b"], "2 numbers")],
)
def test_bad_weights_are_refused(weights, match) -> None:
    x = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    with pytest.raises(ValueError, match=match):
        Vocabulary(n_words=2, scaling="raw", weights=weights).fit(x)


def test_soft_assignment_hand_worked() -> None:
    # Words at 0, 2 and 10 (1-D, raw): nearest-neighbour gaps 2, 2, 8, squared half-gaps
    # 1, 1, 16, median tau = 1. Frame 0.5: d = 0.25 to word 0, 2.25 to word 1, so with
    # width 1 the weights are 1 : exp(-(2.25 - 0.25)) = 1 : e^-2 -> 0.8808, 0.1192.
    vocab = Vocabulary.from_arrays([0.0], [1.0], [[0.0], [2.0], [10.0]], scaling="raw")
    words, weights = vocab.transform_soft([[0.5]], n_nearest=2, width=1.0)
    assert words.tolist() == [[0, 1]] and words.dtype == np.int32 and weights.dtype == np.float32
    np.testing.assert_allclose(weights, [[1 / (1 + np.exp(-2)), np.exp(-2) / (1 + np.exp(-2))]], rtol=1e-6)
    # A wider width spreads the weight: e^-1 instead of e^-2.
    _, wide = vocab.transform_soft([[0.5]], n_nearest=2, width=2.0)
    np.testing.assert_allclose(wide[0, 1], np.exp(-1) / (1 + np.exp(-1)), rtol=1e-6)


def test_soft_assignment_first_column_is_the_hard_word() -> None:
    x = _blobs(n_centres=6) + np.random.default_rng(3).normal(scale=2.0, size=(300, 38))
    vocab = Vocabulary(n_words=6, seed=0).fit(x)
    words, weights = vocab.transform_soft(x, n_nearest=3)
    assert words.shape == weights.shape == (300, 3)
    np.testing.assert_array_equal(words[:, 0], vocab.transform(x))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-6)
    assert (np.diff(weights, axis=1) <= 0).all()  # nearer words weigh more
    one, w1 = vocab.transform_soft(x, n_nearest=1)
    np.testing.assert_array_equal(one[:, 0], vocab.transform(x))
    assert (w1 == 1.0).all()
    every, _ = vocab.transform_soft(x[:5], n_nearest=6)
    assert sorted(every[0].tolist()) == list(range(6))


@pytest.mark.parametrize("kwargs, match", [({"n_nearest": 0}, "n_nearest"), ({"n_nearest": 7}, "n_nearest"),
                                           ({"width": 0.0}, "width"), ({"width": np.nan}, "width")])
def test_soft_assignment_validates(kwargs, match) -> None:
    vocab = Vocabulary(n_words=6, seed=0).fit(_blobs(n_centres=6))
    with pytest.raises(ValueError, match=match):
        vocab.transform_soft(_blobs(n_centres=6)[:3], **kwargs)
