"""Order-aware re-ranking (engine/rerank.py) and the documents' tf variants (index.py)."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine import rerank
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.dtw import dtw_distance
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.rerank import DtwReranker, _aggregate, _dtw_batch, dtw_batch, fuse


@pytest.mark.parametrize("band", [None, 0.1, 1, 3])
def test_batched_dtw_equals_the_reference_for_every_candidate(band):
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.normal(size=(int(rng.integers(1, 25)), 3))
        cands = [rng.normal(size=(int(rng.integers(1, 30)), 3)) for _ in range(4)]
        expected = [dtw_distance(q, c, band) for c in cands]
        np.testing.assert_allclose(dtw_batch(q, cands, band), expected, rtol=1e-9, atol=1e-9)


def test_batched_dtw_hand_worked():
    # a = [0, 2], b = [1, 3]: best path cost 1 + 1 = 2 (see test_dtw); a against itself: 0.
    a, b = np.array([[0.0], [2.0]]), np.array([[1.0], [3.0]])
    np.testing.assert_allclose(dtw_batch(a, [b, a]), [np.sqrt(2.0), 0.0])


def test_batched_dtw_refuses_mismatched_widths():
    with pytest.raises(ValueError, match=r"candidates\[1\]"):
        dtw_batch(np.zeros((3, 2)), [np.zeros((3, 2)), np.zeros((3, 4))])


def test_rank_fusion_hand_worked():
    # Cosine ranks 0 1 2, DTW ranks (costs 3, 1, 2) 2 0 1: sums 1.0, 0.5, 1.5 at alpha 0.5.
    assert fuse([0.9, 0.8, 0.7], [3.0, 1.0, 2.0], "rank", 0.5).tolist() == [1, 0, 2]
    assert fuse([0.9, 0.8, 0.7], [3.0, 1.0, 2.0], "rank", 1.0).tolist() == [0, 1, 2]
    assert fuse([0.9, 0.8, 0.7], [3.0, 1.0, 2.0], "rank", 0.0).tolist() == [1, 2, 0]


def test_minmax_fusion_hand_worked():
    # Scaled cosines 1, 0.5, 0; scaled closeness (costs 4, 0, 2) 0, 1, 0.5: sums 0.5, 0.75, 0.25.
    assert fuse([0.9, 0.8, 0.7], [4.0, 0.0, 2.0], "minmax", 0.5).tolist() == [1, 0, 2]


def test_aggregate_averages_equal_shares():
    x = np.arange(6.0)[:, None]
    np.testing.assert_allclose(_aggregate(x, 3).ravel(), [0.5, 2.5, 4.5])
    np.testing.assert_allclose(_aggregate(x, 4).ravel(), [1 / 3, 5 / 3, 10 / 3, 14 / 3])
    np.testing.assert_allclose(_aggregate(np.array([[1.0], [3.0]]), 4).ravel(), [1, 1, 3, 3])


def _ramp(n: int, reverse: bool = False) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    t = t[::-1] if reverse else t
    return np.stack([t, 1.0 - t], axis=1)


def test_reranker_puts_the_candidate_in_the_queries_order_first():
    # Two candidates hold the same frames (one bag of words), one in the query's order and one
    # reversed: only the order tells them apart, and the re-ranker moves the right one up.
    library = [_ramp(40, reverse=True), _ramp(40), np.zeros((10, 2))]
    r = DtwReranker(n_candidates=2, step=1, alpha=0.0).fit(library)
    clips, scores = r.rerank(_ramp(36), [0, 1, 2], [0.9, 0.8, 0.1])
    assert clips.tolist() == [1, 0, 2]
    assert scores.tolist() == [0.8, 0.9, 0.1]  # the cosines travel with their clips


def test_reranker_leaves_order_alone_at_alpha_one_and_checks_params():
    library = [_ramp(40, reverse=True), _ramp(40)]
    r = DtwReranker(n_candidates=2, step=2, alpha=1.0).fit(library)
    assert r.rerank(_ramp(36), [0, 1], [0.9, 0.8])[0].tolist() == [0, 1]
    with pytest.raises(ValueError, match="fusion"):
        DtwReranker(fusion="mean").fit(library)
    with pytest.raises(ValueError, match="n_candidates"):
        DtwReranker(n_candidates=0).fit(library)


def test_reranker_numpy_path_equals_the_c_path(monkeypatch):
    rng = np.random.default_rng(3)
    library = [rng.normal(size=(int(n), 5)) for n in rng.integers(20, 60, size=6)]
    r = DtwReranker(step=2, columns=(0, 2, 4)).fit(library)
    q = r.prepare(rng.normal(size=(45, 5)))
    assert q.shape == (23, 3)
    fast = r.costs(q, [0, 1, 2, 3, 4, 5])
    monkeypatch.setattr(rerank, "has_fast_dtw", lambda: False)
    np.testing.assert_allclose(r.costs(q, [0, 1, 2, 3, 4, 5]), fast, rtol=1e-9)
    expected = np.array([dtw_distance(q, s, 0.1) ** 2 / (23 + s.shape[0]) for s in r.sequences_])
    np.testing.assert_allclose(_dtw_batch(q, r.sequences_, 0.1) ** 2 / (23 + np.array(
        [s.shape[0] for s in r.sequences_])), expected, rtol=1e-9)


# --------------------------------------------------------------------------- tf variants

def _index(tf: str) -> MotionIndex:
    # Three clips of 4, 4 and 8 frames over 3 words, whole clips only.
    words = [np.array([0, 0, 0, 1]), np.array([1, 1, 2, 2]), np.array([0, 2, 2, 2, 2, 2, 2, 2])]
    return MotionIndex(stop_share=1.0, tf=tf).fit(words, 3, make_documents([4, 4, 8], 1.0, None, 1.0), 1.0)


def _weight(index: MotionIndex, word: int, doc: int) -> float:
    lo, hi = index.indptr_[word], index.indptr_[word + 1]
    hit = np.flatnonzero(index.docs_[lo:hi] == doc)
    return float(index.weights_[lo + hit[0]]) if hit.size else 0.0


def test_tf_variants_hand_worked():
    # df = 2 for every word, N = 3: idf = ln 1.5 everywhere, so it cancels in each document's
    # normalisation. Document 0 counts word 0 three times and word 1 once.
    # linear: (3/4, 1/4) -> word 0 weighs 3 / sqrt(10).
    assert _weight(_index("linear"), 0, 0) == pytest.approx(3 / np.sqrt(10), rel=1e-6)
    # sublinear: (ln 4, ln 2) = (2 ln 2, ln 2) -> 2 / sqrt(5).
    assert _weight(_index("sublinear"), 0, 0) == pytest.approx(2 / np.sqrt(5), rel=1e-6)
    # bm25, |d| = 4, mean |d| = 16/3: K = 1.2 (0.25 + 0.75 * 0.75) = 0.975;
    # tf = n 2.2 / (n + K): word 0 6.6 / 3.975, word 1 2.2 / 1.975.
    a, b = 6.6 / 3.975, 2.2 / 1.975
    assert _weight(_index("bm25"), 0, 0) == pytest.approx(a / np.hypot(a, b), rel=1e-6)


def test_unknown_tf_variant_is_refused():
    with pytest.raises(ValueError, match="tf must be one of"):
        _index("cubic")


def test_build_doc_tf_reaches_the_index():
    from motionwords.daemon.build import fit_library
    from motionwords.daemon.config import BuildConfig

    class Clip:
        def __init__(self, features):
            self.features = features

    rng = np.random.default_rng(5)
    # Each clip dwells near its own two of four centres, for a different share of its frames.
    centres = rng.normal(scale=4.0, size=(4, 41))
    clips = [Clip((centres[np.where(np.arange(n) < n * share, c % 4, (c + 1) % 4)]
                   + rng.normal(size=(n, 41))).astype(np.float32))
             for c, (n, share) in enumerate(zip((40, 60, 80, 50), (0.2, 0.5, 0.8, 0.9)))]
    small = dict(n_words=4, limb_words=4, root_words=4, soft_words=1, stop_share=1.0, segment_window_s=10.0)
    _, linear, _ = fit_library(clips, BuildConfig(**small))
    _, bm25, _ = fit_library(clips, BuildConfig(doc_tf="bm25", **small))
    assert (linear.tf, bm25.tf) == ("linear", "bm25")
    assert np.array_equal(linear.docs_, bm25.docs_)  # same postings, other weights
    assert not np.allclose(linear.weights_, bm25.weights_)
