"""Ranking clips from document scores (engine/index_ranking.py) and the two scoring paths of
``MotionIndex.score_counts``: the fast paths must give exactly the answers of a plain full sort."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine import index_scoring
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import Hit, MotionIndex, Ranking


def _index(seed: int, n_clips: int = 30, n_words: int = 25) -> MotionIndex:
    rng = np.random.default_rng(seed)
    clips = [rng.integers(0, n_words, size=int(n)) for n in rng.integers(3, 40, size=n_clips)]
    docs = make_documents([len(c) for c in clips], rate_hz=10.0, segment_window_s=0.8, segment_hop_s=0.3)
    return MotionIndex(stop_share=0.9).fit(clips, n_words, docs, rate_hz=10.0)


def _reference(index: MotionIndex, scores: np.ndarray, top_k: int | None, exclude: list[int]) -> list[Hit]:
    """The definition, one clip at a time: best document (lowest id on ties), then a full sort."""
    rows = []
    for clip in range(index.n_clips_):
        docs = np.flatnonzero(index.doc_clip_ == clip)
        if clip in exclude or docs.size == 0:
            continue
        best = scores[docs].max()
        doc = int(docs[np.flatnonzero(scores[docs] == best)[0]])
        if best > 0:
            rows.append(Hit(clip, float(best), float(index.doc_start_s_[doc]), float(index.doc_end_s_[doc]), doc))
    rows.sort(key=lambda h: (-h.score, h.clip))
    return rows if top_k is None else rows[:top_k]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("top_k", [None, 1, 3, 10, 29, 100])
def test_rank_equals_a_full_sort_with_ties_at_the_cut(seed: int, top_k: int | None) -> None:
    index = _index(seed)
    rng = np.random.default_rng(100 + seed)
    # Few distinct values: many clips tie, also exactly at the top_k boundary, and inside a
    # clip several documents share its best score.
    scores = rng.choice([0.0, 0.25, 0.5, 0.75, 1.0], size=index.n_docs_, p=[0.4, 0.2, 0.2, 0.15, 0.05])
    exclude = [int(c) for c in rng.choice(index.n_clips_, size=3, replace=False)]
    expected = _reference(index, scores, top_k, exclude)
    ranking = index.rank(scores, top_k, exclude)
    assert isinstance(ranking, Ranking) and len(ranking) == len(expected)
    assert ranking.hits() == expected
    assert index.hits_from_scores(scores, top_k, exclude) == expected
    np.testing.assert_array_equal(ranking.clips, [h.clip for h in expected])
    np.testing.assert_array_equal(ranking.docs, [h.doc for h in expected])


def test_rank_of_continuous_scores_matches_the_reference() -> None:
    index = _index(7, n_clips=60)
    scores = index.score_counts(np.bincount(np.arange(25) % 7, minlength=25))
    for top_k in (None, 5):
        assert index.rank(scores, top_k).hits() == _reference(index, scores, top_k, [])


@pytest.mark.parametrize("seed", range(4))
def test_word_by_word_scoring_gives_the_bincount_bits(monkeypatch, seed: int) -> None:
    index = _index(seed, n_clips=40)
    rng = np.random.default_rng(seed)
    queries = [rng.random(25) * (rng.random(25) < 0.6) for _ in range(5)]
    gathered = [index.score_counts(q) for q in queries]
    monkeypatch.setattr(index_scoring, "LOOP_ABOVE_POSTINGS", 0)
    for q, expected in zip(queries, gathered):
        np.testing.assert_array_equal(index.score_counts(q), expected)


def test_nbytes_counts_the_postings_and_the_ranking_caches() -> None:
    small, large = _index(1, n_clips=10), _index(1, n_clips=80)
    arrays = sum(getattr(small, n).nbytes for n in ("idf_", "stop_", "indptr_", "docs_", "weights_", "doc_clip_",
                                                      "doc_start_s_", "doc_end_s_"))
    # The arrays, the query weights (float64 per word) and the clip grouping (>= 12 bytes per document).
    assert small.nbytes >= arrays + 8 * small.n_words + 12 * small.n_docs_
    assert large.nbytes > small.nbytes
