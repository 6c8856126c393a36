"""The query kernels rewritten for speed (engine/assign_runs.py, FusedKernel.soft, ClipRanker.rank_scores)
against the plain formulas they replace: the same words, weights, scores and order, bit for bit, ties included."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.daemon.engine import index_ranking, index_scoring
from motionwords.daemon.engine.assign import (
    MIN_SOFT_WEIGHT,
    FusedKernel,
    VocabularyKernel,
    as_features,
    checked_features,
)
from motionwords.daemon.engine.assign_runs import (
    PANEL_WORDS,
    SEQUENTIAL_SUM_BELOW,
    augmented_rows,
    bias_columns,
    folds_exactly,
    nearest_ranks,
    smallest,
    soft_weights,
)
from motionwords.daemon.engine.index_ranking import ClipRanker, Ranking

# ---------------------------------------------------------------------- the plain formulas


def _plain_soft(kernel: FusedKernel, x: np.ndarray, n_nearest: int, width: float,
                block_weights: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Soft words as the kernel computed them before: the full score matrix (``scores``: the product,
    then the bias subtracted), each block copied and searched by argmin, the weights written out whole."""
    flat = kernel.scores(np.asarray(x, dtype=np.float64))
    n_frames = flat.shape[0]
    near = np.empty((n_frames, kernel.n_blocks, n_nearest), dtype=np.int64)
    near_scores = np.empty((n_frames, kernel.n_blocks, n_nearest))
    for b in range(kernel.n_blocks):
        lo, hi = int(kernel.offsets[b]), int(kernel.offsets[b + 1])
        work = flat[:, lo:hi].copy()
        for j in range(n_nearest):
            col = work.argmin(axis=1)
            near[:, b, j] = col + lo
            near_scores[:, b, j] = work[np.arange(n_frames), col]
            work[np.arange(n_frames), col] = np.inf
    tau = np.array([v.soft_tau for v in kernel.kernels])[None, :, None]
    w = np.exp(-2.0 * (near_scores - near_scores[:, :, :1]) / (width * tau))
    w[w < MIN_SOFT_WEIGHT] = 0.0
    w *= np.array(block_weights)[None, :, None] / w.sum(axis=2, keepdims=True)
    return near.reshape(n_frames, -1).astype(np.int32), w.reshape(n_frames, -1).astype(np.float32)


def _kernel(rng: np.random.Generator, sizes: tuple[int, ...], columns: tuple[tuple[int, ...], ...],
            n_features: int, twins: bool, weights: list[float]) -> FusedKernel:
    kernels = []
    for size, cols in zip(sizes, columns):
        c = (rng.normal(size=(size, len(cols))) * 2).astype(np.float32)
        if twins:
            c[size // 2:] = c[: size - size // 2]  # every word has a twin: exact ties
        shift = rng.normal(size=len(cols)).astype(np.float32)
        scale = rng.uniform(0.3, 3.0, size=len(cols)).astype(np.float32)
        kernels.append(VocabularyKernel(shift, scale, c))
    return FusedKernel(kernels, columns, weights, n_features)


def _rows(rng: np.random.Generator, n: int, width: int) -> np.ndarray:
    x = rng.normal(size=(n, width)) * rng.choice([0.1, 1.0, 30.0], size=(n, 1))  # some frames far out
    if n > 12:
        x[5:9] = x[4]        # repeated frames
        x[10:12] = 0.0       # constant frames
    return x


# The real layout: 41 columns, all of them (200 words), the 38 limb columns (200), the 3 root columns (32).
REAL = ((200, 200, 32), (tuple(range(41)), tuple(range(38)), (38, 39, 40)), 41, [1.0, 0.5, 0.7])
SMALL = ((12, 12, 5), ((0, 1, 2, 3, 4, 5), (0, 1, 2), (3, 4, 5)), 6, [0.5, 1.0, 2.0])
WIDE = ((9, 11, 10), ((0, 1), (1, 2, 3), (2, 4)), 5, [1.0, 1.5, 0.25])   # 9+ words: the pairwise sums


@pytest.mark.parametrize("layout", [REAL, SMALL, WIDE], ids=["real", "small", "unequal"])
@pytest.mark.parametrize("twins", [False, True])
def test_fused_soft_words_equal_the_plain_formulas(layout, twins: bool) -> None:
    sizes, columns, n_features, weights = layout
    rng = np.random.default_rng(7 + len(sizes) + int(twins) + n_features)
    kernel = _kernel(rng, sizes, columns, n_features, twins, weights)
    plain_kernel = FusedKernel(kernel.kernels, columns, weights, n_features, fold=False)
    x = _rows(rng, 160, n_features)
    for n_nearest in sorted({1, 2, 3, 5, min(sizes), min(9, min(sizes))}):
        for rows in (x, x[:1], x[:2], x[7:10], x[:0]):
            if rows.shape[0] == 0:
                words, w = kernel.soft(rows, n_nearest, 1.5)
                assert words.shape == (0, len(sizes) * n_nearest) == w.shape
                continue
            ref_words, ref_w = _plain_soft(kernel, rows, n_nearest, 1.5, weights)
            for k in (kernel, plain_kernel):
                words, w = k.soft(rows, n_nearest, 1.5)
                np.testing.assert_array_equal(words, ref_words)
                np.testing.assert_array_equal(w, ref_w)
                assert words.dtype == np.int32 and w.dtype == np.float32


def test_float32_int_and_float64_rows_give_the_same_words() -> None:
    sizes, columns, n_features, weights = REAL
    rng = np.random.default_rng(3)
    kernel = _kernel(rng, sizes, columns, n_features, False, weights)
    x32 = _rows(rng, 90, n_features).astype(np.float32)
    as64 = kernel.soft(x32.astype(np.float64), 3, 1.5)
    for got in (kernel.soft(x32, 3, 1.5), _plain_soft(kernel, x32, 3, 1.5, weights)):
        np.testing.assert_array_equal(got[0], as64[0])
        np.testing.assert_array_equal(got[1], as64[1])
    xi = np.round(x32 * 10).astype(np.int64)
    np.testing.assert_array_equal(kernel.soft(xi, 3, 1.5)[1], kernel.soft(xi.astype(np.float64), 3, 1.5)[1])


def test_a_row_alone_gets_the_words_it_gets_among_others() -> None:
    sizes, columns, n_features, weights = REAL
    rng = np.random.default_rng(11)
    kernel = _kernel(rng, sizes, columns, n_features, True, weights)
    x = _rows(rng, 40, n_features)
    words, w = kernel.soft(x, 3, 1.5)
    for i in range(x.shape[0]):
        one_words, one_w = kernel.soft(x[i:i + 1], 3, 1.5)
        np.testing.assert_array_equal(one_words[0], words[i])
        np.testing.assert_array_equal(one_w[0], w[i])


# ---------------------------------------------------------------------- the folded bias


@settings(max_examples=80, deadline=None)
@given(width=st.integers(1, 50), panels=st.integers(1, 30), cut=st.floats(0.0, 1.0), first=st.integers(0, 49),
       seed=st.integers(0, 2**32 - 1))
def test_a_folded_run_gives_the_plain_bits(width: int, panels: int, cut: float, first: int, seed: int) -> None:
    # The kernel's conditions: the plain product has whole panels of words, a run is a range of
    # them (any length), its fold starts at the first column it reads.
    rng = np.random.default_rng(seed)
    first = min(first, width - 1)
    n_words = panels * PANEL_WORDS
    lo = int(cut * (n_words - 1))
    hi = lo + 1 + int(rng.integers(0, n_words - lo))
    a = rng.normal(size=(width, n_words)) * rng.choice([0.01, 1.0, 100.0])
    a[:first, lo:hi] = 0.0                               # the rows the run's blocks do not read
    bias = rng.normal(size=n_words) * rng.choice([0.01, 1.0, 1e4])

    def plain(x: np.ndarray) -> np.ndarray:              # as FusedKernel.scores: a lone row comes twice
        full = bias - (np.concatenate((x, x)) @ a)[:1] if x.shape[0] == 1 else bias - x @ a
        return full[:, lo:hi]

    folded = bias_columns(a[first:, lo:hi], bias[lo:hi])
    assert folded.shape[1] % PANEL_WORDS == 0 and folded.shape[1] >= hi - lo
    if not folds_exactly(plain, folded, first, width):   # this BLAS: the kernel keeps the plain formula
        pytest.skip("this BLAS does not sum a product's elements as single chains")
    for n in (1, 2, 4, 9, 77, 300, 1000):
        x = rng.normal(size=(n, width)) * rng.choice([0.01, 1.0, 100.0], size=(n, 1))
        np.testing.assert_array_equal((augmented_rows(x)[:, first:] @ folded)[:n, :hi - lo], plain(x))


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.integers(1, 40), min_size=1, max_size=4), width=st.integers(1, 12),
       n_nearest=st.integers(1, 9), twins=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_any_layout_gives_the_plain_soft_words_folded_or_not(sizes: list[int], width: int, n_nearest: int,
                                                             twins: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    if rng.random() < 0.5 and sum(sizes) % PANEL_WORDS:
        sizes = [*sizes, PANEL_WORDS - sum(sizes) % PANEL_WORDS]   # whole panels: the folded path
    columns = tuple(tuple(sorted(rng.choice(width, size=int(rng.integers(1, width + 1)), replace=False).tolist()))
                    for _ in sizes)
    weights = rng.uniform(0.2, 2.0, size=len(sizes)).tolist()
    kernel = _kernel(rng, tuple(sizes), columns, width, twins, weights)
    plain_kernel = FusedKernel(kernel.kernels, columns, weights, width, fold=False)
    assert not any(plain_kernel.folded)
    n_nearest = min(n_nearest, min(sizes))
    for n in (1, 2, 37, 300):
        x = _rows(rng, n, width)
        expected = _plain_soft(kernel, x, n_nearest, 1.5, weights)
        for k in (kernel, plain_kernel):
            words, w = k.soft(x, n_nearest, 1.5)
            np.testing.assert_array_equal(words, expected[0])
            np.testing.assert_array_equal(w, expected[1])


def test_augmented_rows_repeat_a_lone_row_and_end_in_ones() -> None:
    x = np.arange(6, dtype=np.float32).reshape(2, 3)
    np.testing.assert_array_equal(augmented_rows(x), [[0, 1, 2, 1], [3, 4, 5, 1]])
    np.testing.assert_array_equal(augmented_rows(x[:1]), [[0, 1, 2, 1], [0, 1, 2, 1]])
    assert augmented_rows(x[:0]).shape == (0, 4)
    assert augmented_rows(x).dtype == np.float64


# ---------------------------------------------------------------------- nearest words and weights


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 40), groups=st.integers(1, 4), columns=st.integers(1, 60), n_nearest=st.integers(1, 12),
       levels=st.sampled_from([3, 10, 10_000]), seed=st.integers(0, 2**32 - 1))
def test_smallest_is_a_stable_sort_by_score_then_column(n: int, groups: int, columns: int, n_nearest: int,
                                                        levels: int, seed: int) -> None:
    n_nearest = min(n_nearest, columns)
    rng = np.random.default_rng(seed)
    scores = rng.integers(0, levels, size=(n, groups, columns)).astype(np.float64) / 7.0  # many ties
    order = np.argsort(scores, axis=2, kind="stable")[:, :, :n_nearest]
    ids, values = smallest(scores.copy(), n_nearest)
    np.testing.assert_array_equal(ids, order)
    np.testing.assert_array_equal(values, np.take_along_axis(scores, order, axis=2))
    # A strided view is searched as its copy would be, and ranks come out one by one in that order.
    wide = np.concatenate((scores, scores), axis=2)[:, :, :columns]
    ranked = list(nearest_ranks(wide, n_nearest))
    np.testing.assert_array_equal(np.stack([c for c, _ in ranked], axis=2), order)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 50), groups=st.integers(1, 4), n_nearest=st.integers(1, 12), width=st.floats(0.05, 5.0),
       seed=st.integers(0, 2**32 - 1))
def test_soft_weights_equal_the_formulas_written_out(n: int, groups: int, n_nearest: int, width: float,
                                                     seed: int) -> None:
    rng = np.random.default_rng(seed)
    near = np.sort(rng.normal(size=(n, groups, n_nearest)) * rng.choice([0.01, 1.0, 10.0]), axis=2)
    near[:, :, 1:] = np.where(rng.random((n, groups, n_nearest - 1)) < 0.2, near[:, :, :1], near[:, :, 1:])  # ties
    tau = rng.uniform(0.1, 3.0, size=groups)
    block_weight = rng.uniform(0.2, 2.0, size=groups)
    w = np.exp(-2.0 * (near - near[:, :, :1]) / (width * tau[None, :, None]))
    w[w < MIN_SOFT_WEIGHT] = 0.0
    w *= block_weight[None, :, None] / w.sum(axis=2, keepdims=True)
    expected = w.reshape(n, -1).astype(np.float32)
    got = soft_weights(np.ascontiguousarray(near.transpose(2, 1, 0)), width * tau[:, None], block_weight[:, None],
                       MIN_SOFT_WEIGHT)
    np.testing.assert_array_equal(got, expected)
    assert got.dtype == np.float32


def test_numpy_sums_few_values_one_after_the_other() -> None:
    # soft_weights relies on it below SEQUENTIAL_SUM_BELOW values per row (and sums itself).
    rng = np.random.default_rng(5)
    for k in range(1, SEQUENTIAL_SUM_BELOW):
        for n in (1, 2, 7, 151):
            w = rng.random((n, 3, k)) * rng.choice([1e-3, 1.0, 1e3], size=(n, 3, k))
            total = w[:, :, :1]
            for j in range(1, k):
                total = total + w[:, :, j:j + 1]
            np.testing.assert_array_equal(w.sum(axis=2, keepdims=True), total)


def test_checked_features_validates_as_as_features_without_converting() -> None:
    x32 = np.ones((3, 2), dtype=np.float32)
    assert checked_features(x32, "f") is x32
    assert as_features(x32, "f").dtype == np.float64
    bad = x32.copy()
    bad[1, 1] = np.nan
    for check in (checked_features, as_features):
        with pytest.raises(ValueError, match="frame 1, feature 1"):
            check(bad, "f")
        with pytest.raises(ValueError, match="float array"):
            check(np.array([["a"]]), "f")
        with pytest.raises(ValueError, match="2-D"):
            check(np.ones(3), "f")
    assert checked_features(np.zeros((0, 2)), "f", allow_empty=True).shape == (0, 2)
    if np.finfo(np.longdouble).max > np.finfo(np.float64).max:     # beyond float64: not finite there
        with pytest.raises(ValueError, match="finite"), np.errstate(over="ignore"):
            checked_features(np.full((1, 2), np.longdouble(1e300) * np.longdouble(1e300)), "f")


# ---------------------------------------------------------------------- ranking every clip


def _plain_ranking(doc_clip: np.ndarray, scores: np.ndarray, n_clips: int, top_k: int | None,
                   excluded: list[int]) -> list[tuple[int, float, int]]:
    rows = []
    for clip in range(n_clips):
        docs = np.flatnonzero(doc_clip == clip)
        if clip in excluded or docs.size == 0:
            continue
        best = scores[docs].max()
        if best > 0:
            rows.append((clip, float(best), int(docs[np.flatnonzero(scores[docs] == best)[0]])))
    rows.sort(key=lambda r: (-r[1], r[0]))
    return rows if top_k is None else rows[:top_k]


@settings(max_examples=120, deadline=None)
@given(n_clips=st.integers(1, 40), n_docs=st.integers(1, 200), grouped=st.booleans(),
       top_k=st.one_of(st.none(), st.integers(1, 45)), n_excluded=st.integers(0, 3),
       levels=st.sampled_from([2, 5, 1000]), seed=st.integers(0, 2**32 - 1))
def test_rank_scores_equals_the_definition(n_clips: int, n_docs: int, grouped: bool, top_k: int | None,
                                           n_excluded: int, levels: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    doc_clip = rng.integers(0, n_clips, size=n_docs).astype(np.int32)   # some clips may have no document
    if grouped:
        doc_clip.sort()
    start = rng.random(n_docs).astype(np.float32)
    end = start + 1
    ranker = ClipRanker(doc_clip, start, end, n_clips)
    scores = rng.integers(0, levels, size=n_docs) / float(levels - 1)   # ties and zeros
    excluded = sorted(set(rng.integers(0, n_clips, size=n_excluded).tolist()))
    ex = np.array(excluded, dtype=np.int64) if excluded else None
    got = ranker.rank_scores(scores, top_k, ex)
    expected = _plain_ranking(doc_clip, scores, n_clips, top_k, excluded)
    saved = index_ranking.ALL_DOCS_UP_TO
    try:
        index_ranking.ALL_DOCS_UP_TO = 0     # a large library's way: the ranked clips' documents only
        gathered = ranker.rank_scores(scores, top_k, ex)
    finally:
        index_ranking.ALL_DOCS_UP_TO = saved
    for name in ("clips", "scores", "docs", "start_s", "end_s"):
        np.testing.assert_array_equal(getattr(gathered, name), getattr(got, name))
    assert got.clips.tolist() == [r[0] for r in expected]
    assert got.scores.tolist() == [r[1] for r in expected]
    assert got.docs.tolist() == [r[2] for r in expected]
    np.testing.assert_array_equal(got.start_s, start[got.docs])
    np.testing.assert_array_equal(got.end_s, end[got.docs])
    # The two-step public form gives the same arrays.
    best = ranker.clip_best(scores)
    if ex is not None:
        best[ex] = 0.0
    two_step = ranker.rank(scores, best, top_k)
    for name in ("clips", "scores", "docs", "start_s", "end_s"):
        a, b = getattr(got, name), getattr(two_step, name)
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert isinstance(got, Ranking) and got.clips.dtype == np.int64 and got.docs.dtype == np.int64


# ---------------------------------------------------------------------- query argument checks


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -1.0, -1e-300])
def test_counts_must_be_finite_and_non_negative(bad: float) -> None:
    counts = np.array([0.0, 2.0, 1.0])
    counts[1] = bad
    with pytest.raises(ValueError, match="finite and non-negative"):
        index_scoring.checked_counts(counts, 3)
    np.testing.assert_array_equal(index_scoring.checked_counts(np.array([0, 2, 1]), 3), [0.0, 2.0, 1.0])


@pytest.mark.parametrize("exclude", [3, np.int64(3), np.uint8(3), [3], np.array([1, 3]), []])
def test_excluded_clips_are_int64_ids(exclude) -> None:
    k, excluded = index_scoring.checked_rank_args(5, exclude, 10)
    assert k == 5 and excluded is not None and excluded.dtype == np.int64
    np.testing.assert_array_equal(excluded, np.atleast_1d(np.asarray(exclude)).astype(np.int64))


@pytest.mark.parametrize("exclude", [True, np.bool_(False), -1, 10, 2**70, [0, 10], 1.0])
def test_excluded_clips_out_of_range_or_not_ids_are_refused(exclude) -> None:
    with pytest.raises(ValueError, match="exclude_clip"):
        index_scoring.checked_rank_args(None, exclude, 10)
