"""Incremental scoring (scoring.py, scoring_tables.py): hand-worked cosine, tie-breaks, drift, table checks."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from motionwords.daemon.engine import scoring_tables as scoring_tables_module
from motionwords.daemon.engine.scoring import IncrementalScorer
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.protocol.errors import IndexFormatError


def random_tables(seed: int, n_words: int = 40, n_docs: int = 60, n_clips: int = 9,
                  n_stop: int = 4, clips_sorted: bool = True) -> tuple[ScoringTables, np.ndarray]:
    """Random tables plus their dense (n_docs, n_words) weight matrix as the reference.

    Word 0 appears in every document (idf 0: non-stop, no postings), the n_stop most
    frequent others are stop words, and the last word is never used by any document.
    """
    rng = np.random.default_rng(seed)
    tf = rng.integers(0, 4, size=(n_docs, n_words)) * (rng.random((n_docs, n_words)) < 0.3)
    tf[:, 0] = 1
    tf[:, -1] = 0
    df = (tf > 0).sum(axis=0)
    idf = np.log(n_docs / np.maximum(df, 1))
    stop = np.zeros(n_words, dtype=bool)
    stop[1 + np.argsort(-df[1:], kind="stable")[:n_stop]] = True
    w = tf * np.where(stop, 0.0, idf)
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    w = w.astype(np.float32).astype(np.float64)  # the index stores float32 weights
    indptr = np.concatenate(([0], np.cumsum((w.T > 0).sum(axis=1))))
    # Postings in a shuffled order within each word: the contract does not sort them.
    docs = np.concatenate([rng.permutation(np.flatnonzero(col)) for col in w.T])
    weights = np.concatenate([w[docs[indptr[j]:indptr[j + 1]], j] for j in range(n_words)])
    doc_clip = rng.integers(0, n_clips - 1, size=n_docs)  # the last clip has no document
    if clips_sorted:
        doc_clip = np.sort(doc_clip)
    tables = ScoringTables(idf=idf, stop=stop, indptr=indptr, docs=docs, weights=weights,
                           doc_clip=doc_clip, n_clips=n_clips)
    return tables, w


def dense_scores(w: np.ndarray, tables: ScoringTables, words: np.ndarray) -> np.ndarray:
    """Fresh recomputation: cosine of the window's tf-idf histogram with every document."""
    q = np.bincount(words, minlength=tables.n_words) * tables.idf
    norm = np.sqrt(np.sum(q[~tables.stop] ** 2))
    # Clipped to [0, 1] as the scorer documents (float32 weights reach 1 + 1e-7).
    return np.clip(w @ q / norm, 0.0, 1.0) if norm > 0 else np.zeros(tables.n_docs)


def dense_clip_best(tables: ScoringTables, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    best = np.zeros(tables.n_clips)
    best_doc = np.full(tables.n_clips, -1)
    for c in range(tables.n_clips):
        members = np.flatnonzero(tables.doc_clip == c)
        if members.size:
            best[c] = scores[members].max()
            best_doc[c] = members[np.argmax(scores[members])]
    return best, best_doc


def toy_tables() -> ScoringTables:
    """Three words, three documents, two clips, small enough to work scores out by hand."""
    # Words 0, 1, 2 with idf 1, 2, 0.5; word 2 is a stop word (no postings).
    # doc 0 (clip 0): W = (0.6, 0.8, 0); doc 1 (clip 0): (1, 0, 0); doc 2 (clip 1): (0, 1, 0).
    return ScoringTables(idf=[1.0, 2.0, 0.5], stop=[False, False, True], indptr=[0, 2, 4, 4],
                         docs=[0, 1, 0, 2], weights=[0.6, 1.0, 0.8, 1.0], doc_clip=[0, 0, 1], n_clips=2)


@pytest.fixture
def toy() -> ScoringTables:
    return toy_tables()


def test_hand_worked_cosine(toy: ScoringTables) -> None:
    # Window [0, 1, 1, 2]: c = (1, 2, 1), q = c * idf = (1, 4, stop).
    # sq_norm = 1^2 + 4^2 = 17 (the stop word is left out).
    # dot = (1*0.6 + 4*0.8, 1*1, 4*1) = (3.8, 1, 4); scores = dot / sqrt(17)
    #     = (0.92165, 0.24254, 0.97014). Clip 0's best is doc 0, clip 1's is doc 2.
    scorer = IncrementalScorer(toy)
    scorer.update([0, 1, 1, 2], [])
    assert scorer.counts.tolist() == [1, 2, 1]
    assert scorer.sq_norm == 17.0
    assert scorer.n_weighted == 3
    np.testing.assert_allclose(scorer.dot, [3.8, 1.0, 4.0], rtol=1e-6)
    np.testing.assert_allclose(scorer.scores(), np.array([3.8, 1.0, 4.0]) / np.sqrt(17), rtol=1e-6)
    best, best_doc = scorer.clip_scores()
    np.testing.assert_allclose(best, [3.8 / np.sqrt(17), 4.0 / np.sqrt(17)], rtol=1e-6)
    assert best_doc.tolist() == [0, 2]
    top = scorer.top(5)
    assert top.clips.tolist() == [1, 0]
    assert top.docs.tolist() == [2, 0]
    # Removing one word 1: c = (1, 1, 1), q = (1, 2), sq_norm = 1 + 4 = 5, dot = (2.2, 1, 2).
    scorer.remove(1)
    assert scorer.sq_norm == 5.0
    np.testing.assert_allclose(scorer.scores(), np.array([2.2, 1.0, 2.0]) / np.sqrt(5), rtol=1e-6)


def test_only_stop_words_score_zero(toy: ScoringTables) -> None:
    scorer = IncrementalScorer(toy)
    scorer.add(2)
    assert scorer.n_weighted == 0
    assert np.array_equal(scorer.scores(), np.zeros(3))
    assert scorer.clip_scores()[0].tolist() == [0.0, 0.0]


def test_entering_and_leaving_same_word_cancels(toy: ScoringTables) -> None:
    scorer = IncrementalScorer(toy, resync_every=None)
    scorer.update([0, 1], [])
    before = scorer.dot.copy()
    scorer.update([1, 0, 0], [0, 1, 0])
    assert np.array_equal(scorer.dot, before)  # bit-identical: nothing was touched
    assert scorer.counts.tolist() == [1, 1, 0]


def test_update_rejects_bad_input_without_changing_state(toy: ScoringTables) -> None:
    scorer = IncrementalScorer(toy)
    scorer.update([0, 1], [])
    with pytest.raises(ValueError, match="cannot remove word 2"):
        scorer.update([1], [2])
    with pytest.raises(ValueError, match="vocabulary has 3 words"):
        scorer.update([3], [])
    with pytest.raises(ValueError, match="integer"):
        scorer.update([0.5], [])
    with pytest.raises(ValueError, match="holds none"):
        scorer.remove(2)
    assert scorer.counts.tolist() == [1, 1, 0]


def test_clip_scores_match_dense_reference_exactly_on_ties() -> None:
    tables, _ = random_tables(seed=3, clips_sorted=False)
    scores = np.round(np.random.default_rng(0).random(tables.n_docs), 1)  # many ties
    best, best_doc = scoring_tables_module.clip_best(tables, scores)
    ref_best, ref_doc = dense_clip_best(tables, scores)
    assert np.array_equal(best, ref_best)
    assert np.array_equal(best_doc, ref_doc)  # lowest doc id wins a tie


def test_top_breaks_ties_by_clip_id_and_drops_zero_scores() -> None:
    best = np.array([0.5, 0.9, 0.5, 0.5, 0.1, 0.9, 0.0])
    docs = np.arange(7) * 10
    top = scoring_tables_module.top_k(best, docs, 3)
    assert top.clips.tolist() == [1, 5, 0]  # 0.9 tie -> 1 then 5; 0.5 tie at the boundary -> 0
    assert top.scores.tolist() == [0.9, 0.9, 0.5]
    assert top.docs.tolist() == [10, 50, 0]
    assert scoring_tables_module.top_k(best, docs, 10).clips.tolist() == [1, 5, 0, 2, 3, 4]  # clip 6 scores 0
    assert scoring_tables_module.top_k(np.array([0.0, 0.0, 0.3]), docs[:3], 2).clips.tolist() == [2]


def test_resync_repairs_drift(toy: ScoringTables) -> None:
    scorer = IncrementalScorer(toy, resync_every=4)
    scorer.update([0, 1], [])  # 2 words since the last resync
    scorer._dot += 1.0  # simulate accumulated float error
    scorer._sq_norm += 1.0
    scorer.add(0)  # 3
    assert scorer.sq_norm != pytest.approx(8.0)
    scorer.add(1)  # 4 -> resync: c = (2, 2), sq_norm = 2^2 + 4^2 = 20, dot = (1.2 + 3.2, 2, 4)
    assert scorer.sq_norm == 20.0
    np.testing.assert_allclose(scorer.dot, [4.4, 2.0, 4.0], rtol=1e-6)


def test_emptied_scorer_scores_exactly_zero() -> None:
    tables, _ = random_tables(seed=5)
    rng = np.random.default_rng(5)
    scorer = IncrementalScorer(tables, resync_every=None)
    words = rng.integers(0, tables.n_words, size=3000)
    for w in words.tolist():
        scorer.add(w)
    for w in rng.permutation(words).tolist():
        scorer.remove(w)
    assert scorer.n_weighted == 0
    assert np.array_equal(scorer.scores(), np.zeros(tables.n_docs))
    scorer.reset()
    assert np.array_equal(scorer.dot, np.zeros(tables.n_docs)) and scorer.sq_norm == 0.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"indptr": [0, 2, 4]}, "n_words"),
        ({"docs": [0, 1, 0, 3]}, r"\[0, 3\)"),
        ({"docs": [0, 0, 0, 2]}, "twice"),
        ({"stop": [True, False, False]}, "stop words"),
        ({"weights": [0.6, np.nan, 0.8, 1.0]}, "finite"),
        ({"doc_clip": [0, 0, 2]}, "n_clips"),
        ({"idf": [1.0, -2.0, 0.5]}, ">= 0"),
    ],
)
def test_tables_validation(change: dict, message: str) -> None:
    args = dict(idf=[1.0, 2.0, 0.5], stop=[False, False, True], indptr=[0, 2, 4, 4],
                docs=[0, 1, 0, 2], weights=[0.6, 1.0, 0.8, 1.0], doc_clip=[0, 0, 1], n_clips=2)
    args.update(change)
    with pytest.raises(IndexFormatError, match=message):
        ScoringTables(**args)


def test_from_index_reads_learned_arrays(toy: ScoringTables) -> None:
    index = SimpleNamespace(idf_=toy.idf, stop_=toy.stop, indptr_=toy.indptr, docs_=toy.docs,
                            weights_=toy.weights, doc_clip_=toy.doc_clip, n_clips_=2, n_docs_=3,
                            doc_start_s_=np.zeros(3, np.float32), doc_end_s_=np.ones(3, np.float32))
    tables = ScoringTables.from_index(index)
    assert (tables.n_words, tables.n_docs, tables.n_clips) == (3, 3, 2)
    assert tables.doc_end_s.tolist() == [1.0, 1.0, 1.0]
    assert not tables.idf.flags.writeable


def dense_scores_soft(w: np.ndarray, tables: ScoringTables, words: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Fresh recomputation for weighted entries: c_w is the summed weight of word w."""
    q = np.bincount(words.ravel(), weights=weights.ravel(), minlength=tables.n_words) * tables.idf
    norm = np.sqrt(np.sum(q[~tables.stop] ** 2))
    return np.clip(w @ q / norm, 0.0, 1.0) if norm > 0 else np.zeros(tables.n_docs)


def test_hand_worked_soft_cosine(toy: ScoringTables) -> None:
    # Entries (word, weight): (0, .5), (1, .5), (1, .75), (2, .25): c = (0.5, 1.25, 0.25),
    # q = c * idf = (0.5, 2.5, stop); sq_norm = 0.25 + 6.25 = 6.5;
    # dot = (0.5*0.6 + 2.5*0.8, 0.5*1, 2.5*1) = (2.3, 0.5, 2.5); word 2 is a stop word,
    # so n_weighted = 3.
    scorer = IncrementalScorer(toy, resync_every=None)
    scorer.update([[0, 1], [1, 2]], [], entering_weights=[[0.5, 0.5], [0.75, 0.25]])
    np.testing.assert_allclose(scorer.counts, [0.5, 1.25, 0.25], rtol=0, atol=1e-15)
    assert scorer.sq_norm == pytest.approx(6.5, abs=1e-12)
    assert scorer.n_weighted == 3
    np.testing.assert_allclose(scorer.dot, [2.3, 0.5, 2.5], rtol=1e-6)
    np.testing.assert_allclose(scorer.scores(), np.array([2.3, 0.5, 2.5]) / np.sqrt(6.5), rtol=1e-6)
    # The first frame leaves and (2, 1.0), (0, 0.0) enter: c = (0, 0.75, 1.25), q = (0, 1.5),
    # sq_norm = 2.25, dot = (1.5*0.8, 0, 1.5) = (1.2, 0, 1.5), scores = (0.8, 0, 1);
    # the weight-0 entry of word 0 does not count, so n_weighted = 1.
    scorer.update([[2, 0]], [[0, 1]], entering_weights=[[1.0, 0.0]], leaving_weights=[[0.5, 0.5]])
    assert scorer.n_weighted == 1
    assert scorer.sq_norm == pytest.approx(2.25, abs=1e-12)
    np.testing.assert_allclose(scorer.scores(), [0.8, 0.0, 1.0], rtol=1e-6, atol=1e-12)
    # Word 1 leaves too: only stop-word and weight-0 entries remain -> exactly 0.
    scorer.update([], [1], leaving_weights=[0.75])
    assert scorer.n_weighted == 0
    assert np.array_equal(scorer.scores(), np.zeros(3))


def test_hard_weights_equal_unweighted_path(toy: ScoringTables) -> None:
    # Weight 1 given explicitly takes the soft code path and must land on the same state.
    hard, soft = IncrementalScorer(toy), IncrementalScorer(toy)
    hard.update([0, 1, 1, 2, 0], [])
    hard.update([1], [0])
    soft.update([0, 1, 1, 2, 0], [], entering_weights=np.ones(5))
    soft.update([1], [0], entering_weights=[1.0], leaving_weights=[1.0])
    assert np.array_equal(hard.counts, soft.counts)
    assert hard.sq_norm == soft.sq_norm and hard.n_weighted == soft.n_weighted == 4
    np.testing.assert_allclose(hard.dot, soft.dot, rtol=0, atol=1e-15)


def test_soft_update_rejects_bad_weights_without_changing_state(toy: ScoringTables) -> None:
    scorer = IncrementalScorer(toy)
    scorer.update([[0, 1]], [], entering_weights=[[0.6, 0.4]])
    with pytest.raises(ValueError, match="shape of its word ids"):
        scorer.update([[0, 1]], [], entering_weights=[0.5, 0.5])
    with pytest.raises(ValueError, match="finite and >= 0"):
        scorer.update([0], [], entering_weights=[-0.1])
    with pytest.raises(ValueError, match="finite and >= 0"):
        scorer.update([0], [], entering_weights=[np.nan])
    with pytest.raises(ValueError, match="cannot remove word 1"):
        scorer.update([], [1], leaving_weights=[0.5])  # holds 0.4
    with pytest.raises(ValueError, match="1-D or 2-D"):
        scorer.update(np.zeros((1, 1, 1), dtype=int), [])
    np.testing.assert_allclose(scorer.counts, [0.6, 0.4, 0.0], rtol=0, atol=1e-15)


def test_resync_rebuilds_from_contents_not_drifting_counts(toy: ScoringTables) -> None:
    held = (np.array([[0, 1]]), np.array([[0.25, 0.75]]))
    scorer = IncrementalScorer(toy, resync_every=None, contents=lambda: held)
    scorer.update(*held[:1], [], entering_weights=held[1])
    scorer._counts += 1e-3  # simulate drift of the summed float weights
    scorer._n_weighted = 7
    scorer.resync()
    # From the contents: c = (0.25, 0.75, 0), q = (0.25, 1.5), sq_norm = 0.0625 + 2.25 = 2.3125,
    # dot = (0.25*0.6 + 1.5*0.8, 0.25, 1.5) = (1.35, 0.25, 1.5).
    assert scorer.counts.tolist() == [0.25, 0.75, 0.0]
    assert scorer.n_weighted == 2
    assert scorer.sq_norm == 2.3125
    np.testing.assert_allclose(scorer.dot, [1.35, 0.25, 1.5], rtol=1e-6)
