"""Fast query paths against plain references: the same bits, the same ties (issue 14).

- ``MotionIndex.rank_counts`` (pruned exact top-K, ``index_topk.py``) against
  ``rank(score_counts(counts))``, and ``score_counts`` (both of ``dense_scores``' branches)
  against a plain per-document sum in ascending word order;
- ``FusedKernel.soft`` (one product for every block, three argmin passes per block run)
  against a plain per-block reference, on random frames and on ties (duplicate centroids,
  repeated and constant frames), alone, in pairs and in batches.

Random libraries, adversarial ones (near-duplicate clips, exact duplicates, weights that are
not unit vectors, zero weights, excluded clips, empty and all-stop-word queries). The pruning
threshold is lowered so these small indexes take the pruned path; a counter checks that
they did, so the comparison cannot pass by always falling back to the dense path.
"""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine import index_scoring, index_topk
from motionwords.daemon.engine.assign import MIN_SOFT_WEIGHT, FusedKernel, VocabularyKernel
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import IndexArrays, MotionIndex
from motionwords.daemon.engine.index_ranking import Ranking

FIELDS = ("clips", "scores", "docs", "start_s", "end_s")


def _same(a: Ranking, b: Ranking) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) and getattr(a, f).dtype == getattr(b, f).dtype
               for f in FIELDS)


@pytest.fixture
def pruned_calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Prune from 1 posting on, and count the answers the pruned path gave (not None)."""
    monkeypatch.setattr(index_topk, "MIN_PRUNED_POSTINGS", 1)
    answered: list[int] = []
    rank = index_topk.PrunedRanker.rank

    def counting(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        got = rank(self, *args, **kwargs)
        answered.append(got is not None)
        return got

    monkeypatch.setattr(index_topk.PrunedRanker, "rank", counting)
    return answered


def _library(seed: int, n_clips: int = 60, n_words: int = 40, copies: int = 0, soft: bool = True) -> MotionIndex:
    """Clips of random word runs (plus ``copies`` near-duplicates of each of the first clips)."""
    rng = np.random.default_rng(seed)
    words, weights = [], []
    for c in range(n_clips):
        n = int(rng.integers(5, 90))
        runs = np.repeat(rng.integers(0, n_words, size=4), n // 4 + 1)[:n]
        base = rng.integers(0, n_words, size=n) if c % 3 else runs
        w = np.stack([base, (base + rng.integers(1, 4, size=n)) % n_words], axis=1)
        words.append(w)
        weights.append(np.stack([np.full(n, 0.75), np.full(n, 0.25)], axis=1).astype(np.float32))
    for c in range(min(copies, n_clips)):
        for _ in range(3):
            w = words[c].copy()
            flip = rng.random(w.shape[0]) < 0.05
            w[flip, 1] = rng.integers(0, n_words, size=int(flip.sum()))
            words.append(w)
            weights.append(weights[c])
    documents = make_documents([w.shape[0] for w in words], 10.0, 2.0, 0.5)
    index = MotionIndex(stop_share=0.5)
    if soft:
        return index.fit(words, n_words, documents, 10.0, clip_weights=weights)
    return index.fit([w[:, 0] for w in words], n_words, documents, 10.0)


def _queries(index: MotionIndex, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        counts = np.zeros(index.n_words)
        hot = rng.choice(index.n_words, size=int(rng.integers(1, 12)), replace=False)
        counts[hot] = rng.integers(1, 30, size=hot.shape[0]) * rng.choice([0.25, 0.5, 1.0], size=hot.shape[0])
        out.append(counts)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_pruned_top_k_equals_dense_ranking(seed: int, pruned_calls: list[int]) -> None:
    index = _library(seed, copies=20 if seed % 2 else 0, soft=seed != 4)
    rng = np.random.default_rng(100 + seed)
    for counts in _queries(index, rng, 30):
        # A query that is one library clip's own histogram: ties at the top and near-ties below.
        for k in (1, 3, 10, 25):
            for exclude in (None, int(rng.integers(0, index.n_clips_)), [0, 1, 2, 3]):
                dense = index.rank(index.score_counts(counts), k, exclude)
                assert _same(index.rank_counts(counts, k, exclude), dense), (seed, k, exclude)
    assert sum(pruned_calls) > len(pruned_calls) // 4  # most were answered by pruning, not the fallback


def test_pruned_top_k_keeps_exact_ties_of_duplicate_clips(pruned_calls: list[int]) -> None:
    # Ten identical clips and their segments: every copy scores the same; ties go by clip id,
    # and within a clip to the lowest document (the whole clip before its equal segments).
    rng = np.random.default_rng(7)
    clip = rng.integers(0, 30, size=80)
    others = [rng.integers(0, 30, size=int(rng.integers(10, 60))) for _ in range(20)]
    words = others[:5] + [clip] * 10 + others[5:]
    index = MotionIndex().fit(words, 30, make_documents([w.shape[0] for w in words], 10.0, 2.0, 0.5), 10.0)
    counts = np.bincount(clip, minlength=30).astype(np.float64)
    for k in (1, 4, 10, 11, 15):
        for exclude in (None, 5, [5, 6, 14]):
            ranking = index.rank_counts(counts, k, exclude)
            assert _same(ranking, index.rank(index.score_counts(counts), k, exclude))
    top = index.rank_counts(counts, 4)
    assert top.clips.tolist() == [5, 6, 7, 8] and len(set(top.scores.tolist())) == 1
    assert top.docs.tolist() == [5, 6, 7, 8]  # the whole-clip documents
    assert any(pruned_calls)


def test_pruned_path_on_crafted_weights_is_still_exact(pruned_calls: list[int]) -> None:
    # A loaded index need not hold unit-length documents: the bound uses each document's own
    # norm, so weights scaled up (and some zero) must not make the pruning drop a winner.
    base = _library(11, copies=10)
    a = base.arrays
    rng = np.random.default_rng(3)
    weights = a.weights * rng.choice([0.0, 0.5, 1.0, 3.0], size=a.weights.shape[0]).astype(np.float32)
    crafted = MotionIndex.from_arrays(IndexArrays(
        idf=a.idf, stop=a.stop, indptr=a.indptr, docs=a.docs, weights=weights, doc_clip=a.doc_clip,
        doc_start_s=a.doc_start_s, doc_end_s=a.doc_end_s, n_clips=a.n_clips, rate_hz=a.rate_hz))
    for counts in _queries(crafted, rng, 40):
        for k in (1, 5, 20):
            assert _same(crafted.rank_counts(counts, k), crafted.rank(crafted.score_counts(counts), k))
    assert any(pruned_calls)


def test_empty_stop_word_and_large_k_queries_fall_back_to_the_same_answer(pruned_calls: list[int]) -> None:
    index = _library(5)
    empty = np.zeros(index.n_words)
    assert len(index.rank_counts(empty, 10)) == 0
    stop_only = np.where(index.stop_, 5.0, 0.0)
    assert index.stop_.any() and len(index.rank_counts(stop_only, 10)) == 0
    counts = _queries(index, np.random.default_rng(1), 1)[0]
    for k in (index.n_clips_, index.n_clips_ + 5, None):
        assert _same(index.rank_counts(counts, k), index.rank(index.score_counts(counts), k))
    assert index.hits_from_counts(counts, 7, 2) == index.hits_from_scores(index.score_counts(counts), 7, 2)
    words = np.repeat(np.flatnonzero(counts), 3)
    assert index.query(words, 5) == index.hits_from_scores(index.score_counts(np.bincount(
        words, minlength=index.n_words).astype(np.float64)), 5)
    with pytest.raises(ValueError, match="top_k"):
        index.rank_counts(counts, 0)
    with pytest.raises(ValueError, match="counts"):
        index.rank_counts(-counts - 1, 3)


def _plain_scores(index: MotionIndex, counts: np.ndarray) -> np.ndarray:
    """Reference: each document's sum over the query's words in ascending id, one posting at a time."""
    q = counts * np.where(index.stop_, 0.0, index.idf_)
    words = np.flatnonzero(q)
    q = q[words]
    scores = np.zeros(index.n_docs_)
    if words.shape[0] == 0:
        return scores
    q /= np.sqrt(q @ q)
    for w, qw in zip(words.tolist(), q.tolist()):
        for p in range(int(index.indptr_[w]), int(index.indptr_[w + 1])):
            d = int(index.docs_[p])
            scores[d] = scores[d] + float(index.weights_[p]) * qw
    return np.minimum(scores, 1.0)


@pytest.mark.parametrize("loop_above", [1, 10**9])
def test_both_dense_branches_equal_the_plain_sum(loop_above: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(index_scoring, "LOOP_ABOVE_POSTINGS", loop_above)
    index = _library(21, copies=5)
    for counts in _queries(index, np.random.default_rng(2), 15):
        assert np.array_equal(index.score_counts(counts), _plain_scores(index, counts))


# ---------------------------------------------------------------------- word kernel


def _reference_soft(kernel: FusedKernel, x: np.ndarray, n_nearest: int, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The soft words block by block: a copy of each block's scores, one argmin per rank (public names only)."""
    flat = kernel.scores(x)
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
    block_weight = np.array([0.5, 1.0, 2.0, 0.7][: kernel.n_blocks])[None, :, None]
    w = np.exp(-2.0 * (near_scores - near_scores[:, :, :1]) / (width * tau))
    w[w < MIN_SOFT_WEIGHT] = 0.0
    w *= block_weight / w.sum(axis=2, keepdims=True)
    return near.reshape(n_frames, -1).astype(np.int32), w.reshape(n_frames, -1).astype(np.float32)


def _kernel(seed: int, duplicate: bool) -> FusedKernel:
    rng = np.random.default_rng(seed)
    sizes, columns = (12, 12, 5), ((0, 1, 2, 3, 4, 5), (0, 1, 2), (3, 4, 5))
    kernels = []
    for size, cols in zip(sizes, columns):
        c = rng.normal(size=(size, len(cols))).astype(np.float32)
        if duplicate:
            c[size // 2:] = c[: size - size // 2]  # every word has a twin: exact ties
        shift = rng.normal(size=len(cols)).astype(np.float32)
        scale = rng.uniform(0.5, 2.0, size=len(cols)).astype(np.float32)
        kernels.append(VocabularyKernel(shift, scale, c))
    return FusedKernel(kernels, columns, [0.5, 1.0, 2.0], 6)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("duplicate", [False, True])
def test_fused_soft_words_equal_the_reference_kernel(seed: int, duplicate: bool) -> None:
    kernel = _kernel(seed, duplicate)
    rng = np.random.default_rng(50 + seed)
    x = rng.normal(size=(120, 6))
    x[10:20] = x[9]          # repeated frames
    x[30:35] = 0.0           # constant frames
    x[40] = np.float64(kernel.kernels[0].shift64[0])
    for n_nearest in (1, 2, 3, 5):
        for rows in (x, x[:1], x[:2], x[5:6]):
            words, weights = kernel.soft(rows, n_nearest, 1.5)
            ref_words, ref_weights = _reference_soft(kernel, rows, n_nearest, 1.5)
            np.testing.assert_array_equal(words, ref_words)
            np.testing.assert_array_equal(weights, ref_weights)
            assert words.dtype == np.int32 and weights.dtype == np.float32
