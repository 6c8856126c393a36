"""MotionIndex and its documents (index.py, documents.py): TF-IDF weights, stop list, postings-only scoring, ranking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import Hit, IndexArrays, MotionIndex

# Toy corpus: three clips, four words, whole clips only (rate 1 Hz, 1 frame = 1 s).
TOY_CLIPS = [np.array([0, 0, 1, 3]), np.array([1, 2, 2, 3]), np.array([2, 3])]


def _toy_index(stop_share: float = 0.9) -> MotionIndex:
    docs = make_documents([len(c) for c in TOY_CLIPS], rate_hz=1.0, segment_window_s=None, segment_hop_s=1)
    return MotionIndex(stop_share=stop_share).fit(TOY_CLIPS, 4, docs, rate_hz=1.0)


def _random_corpus(seed: int, n_clips: int = 12, n_words: int = 15):
    """Seeded clips of skewed random words (some words common, some rare), with segments."""
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(n_words, 0.4))
    clips = [rng.choice(n_words, size=int(rng.integers(3, 60)), p=p) for _ in range(n_clips)]
    docs = make_documents([len(c) for c in clips], rate_hz=10.0, segment_window_s=1.5, segment_hop_s=0.7)
    return clips, docs


def _dense_reference(clips, docs, n_words: int, stop_share: float):
    """Straightforward dense TF-IDF matrix (n_docs, n_words), L2-normalised rows, and the query weights."""
    n_docs = docs.n_docs
    counts = np.zeros((n_docs, n_words))
    for d in range(n_docs):
        for w in clips[docs.doc_clip[d]][docs.doc_start[d]:docs.doc_end[d]]:
            counts[d, w] += 1
    tf = counts / counts.sum(axis=1, keepdims=True)
    df = (counts > 0).sum(axis=0)
    idf = np.array([math.log(n_docs / f) if f else 0.0 for f in df])
    scored = ~(df / n_docs > stop_share)
    v = tf * idf * scored
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0), idf * scored, idf


def test_toy_idf_weights_and_cosine_hand_worked() -> None:
    # N = 3 documents (the clips). df = [1, 2, 2, 3] (word 3 is in every clip).
    # idf = [ln 3, ln 1.5, ln 1.5, 0] = [1.098612, 0.405465, 0.405465, 0].
    # stop_share 0.9: only word 3 (df/N = 1 > 0.9) is a stop word.
    # doc 0 = [0,0,1,3], tf = [2/4, 1/4, 0, 1/4] -> v = [0.549306, 0.101366, 0, 0],
    #   ||v|| = 0.558581, weights w0 = 0.983396, w1 = 0.181471.
    # doc 1 = [1,2,2,3] -> v = [0, 0.101366, 0.202733, 0] -> weights 1/sqrt5 = 0.447214, 2/sqrt5 = 0.894427.
    # doc 2 = [2,3]     -> v = [0, 0, 0.202733, 0]        -> weight w2 = 1.
    index = _toy_index()
    np.testing.assert_allclose(index.idf_, [math.log(3), math.log(1.5), math.log(1.5), 0.0])
    assert index.stop_.tolist() == [False, False, False, True]
    assert index.indptr_.tolist() == [0, 1, 3, 5, 5]  # word 3 has no postings
    assert index.docs_.tolist() == [0, 0, 1, 1, 2]
    np.testing.assert_allclose(index.weights_, [0.983396, 0.181471, 0.447214, 0.894427, 1.0], atol=2e-6)
    # Query [0, 1]: counts [1, 1, 0, 0] -> q = [ln 3, ln 1.5, 0, 0], ||q|| = 1.171047.
    # score0 = (1.098612 * 0.983396 + 0.405465 * 0.181471) / 1.171047 = 0.985402
    # score1 = (0.405465 * 0.447214) / 1.171047 = 0.154844;  score2 = 0 (no shared word).
    scores = index.score_counts(np.array([1, 1, 0, 0]))
    np.testing.assert_allclose(scores, [0.985402, 0.154844, 0.0], atol=2e-6)
    hits = index.query(np.array([0, 1]))
    assert [(h.clip, h.doc) for h in hits] == [(0, 0), (1, 1)]  # clip 2 shares no word: no hit
    assert hits[0] == Hit(clip=0, score=hits[0].score, start_s=0.0, end_s=4.0, doc=0)
    assert hits[0].score == pytest.approx(0.985402, abs=2e-6)


def test_query_of_a_document_itself_scores_one() -> None:
    index = _toy_index()
    # Query counts equal to doc 1's counts give q parallel to v_1: cosine 1.
    assert index.score_counts(np.array([0, 1, 2, 1]))[1] == pytest.approx(1.0, abs=1e-6)
    # A query of stop words only scores nothing.
    assert index.score_counts(np.array([0, 0, 0, 5])).tolist() == [0.0, 0.0, 0.0]


def test_stop_list_default_and_disabled() -> None:
    # Default stop_share 0.5: words 1 and 2 (df/N = 2/3) and 3 (3/3) are stop words;
    # only word 0 is scored, so doc 0's vector is [1, 0, 0, 0] and docs 1, 2 have none.
    index = _toy_index(stop_share=0.5)
    assert index.stop_.tolist() == [False, True, True, True]
    np.testing.assert_allclose(index.idf_[1:3], math.log(1.5))  # idf still stored for stop words
    assert index.docs_.tolist() == [0] and index.weights_.tolist() == [1.0]
    assert index.score_counts(np.array([1, 1, 0, 0])).tolist() == [1.0, 0.0, 0.0]
    # stop_share 1.0 drops nothing; word 3 (idf 0) still gets no postings.
    index = _toy_index(stop_share=1.0)
    assert not index.stop_.any()
    assert index.indptr_[3] == index.indptr_[4] == index.docs_.shape[0]


def test_best_document_per_clip_and_ties_to_the_whole_clip() -> None:
    # clip 0 = [0,0,0,0,1,1,1,1], clip 1 = [2,2,3,3]; window 4, hop 2 at 1 Hz.
    # docs: 0 = clip0 [0,8), 1 = clip1 [0,4), 2 = clip0 [0,4), 3 = clip0 [2,6), 4 = clip0 [4,8).
    # df = [3, 3, 1, 1] of N = 5, stop_share 1.0. idf(0) = idf(1) = ln(5/3).
    clips = [np.array([0] * 4 + [1] * 4), np.array([2, 2, 3, 3])]
    docs = make_documents([8, 4], rate_hz=1.0, segment_window_s=4, segment_hop_s=2)
    assert docs.doc_start.tolist() == [0, 0, 0, 2, 4]
    index = MotionIndex(stop_share=1.0).fit(clips, 4, docs, rate_hz=1.0)
    # Query [1,1,1]: only word 1. Doc 4 is all word 1 -> cosine 1; docs 0 and 3 -> 1/sqrt2.
    np.testing.assert_allclose(index.score_counts(np.array([0, 3, 0, 0])), [2**-0.5, 0, 0, 2**-0.5, 1.0])
    (hit,) = index.query(np.array([1, 1, 1]))
    assert (hit.clip, hit.doc, hit.start_s, hit.end_s) == (0, 4, 4.0, 8.0)
    assert hit.score == pytest.approx(1.0)
    # Query [0, 1]: docs 0 and 3 both have equal parts of words 0 and 1 -> both cosine 1;
    # the tie goes to the lower document id, the whole clip.
    (hit,) = index.query(np.array([0, 1]))
    assert (hit.clip, hit.doc, hit.start_s, hit.end_s) == (0, 0, 0.0, 8.0)


def test_query_exclude_clip_and_top_k() -> None:
    index = _toy_index()
    words = np.array([0, 1, 2])
    assert [h.clip for h in index.query(words)] == [0, 1, 2]
    assert [h.clip for h in index.query(words, exclude_clip=0)] == [1, 2]
    assert [h.clip for h in index.query(words, exclude_clip=[0, 2])] == [1]
    assert index.query(words, exclude_clip=(0, 1, 2)) == []
    assert [h.clip for h in index.query(words, top_k=2)] == [0, 1]
    assert [h.clip for h in index.query(words, top_k=None)] == [0, 1, 2]
    with pytest.raises(ValueError, match="exclude_clip"):
        index.query(words, exclude_clip=3)
    with pytest.raises(ValueError, match="top_k"):
        index.query(words, top_k=0)


def test_equal_scores_rank_by_clip_id() -> None:
    # Clips 1 and 2 are identical, clip 0 is different: a query matching them scores
    # the same for both, and clip 1 comes first.
    clips = [np.array([0, 0]), np.array([1, 2]), np.array([1, 2])]
    docs = make_documents([2, 2, 2], rate_hz=1.0, segment_window_s=None, segment_hop_s=1)
    index = MotionIndex(stop_share=1.0).fit(clips, 3, docs, rate_hz=1.0)
    hits = index.query(np.array([2, 1]))
    assert [h.clip for h in hits] == [1, 2] and hits[0].score == hits[1].score


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("stop_share", [0.3, 0.6, 1.0])
def test_score_counts_equals_dense_reference(seed: int, stop_share: float) -> None:
    n_words = 15
    clips, docs = _random_corpus(seed, n_words=n_words)
    index = MotionIndex(stop_share=stop_share).fit(clips, n_words, docs, rate_hz=10.0)
    dense, q_idf, idf = _dense_reference(clips, docs, n_words, stop_share)
    np.testing.assert_allclose(index.idf_, idf)
    # The postings are exactly the nonzero entries of the dense matrix, by word then doc.
    word_doc = np.nonzero(dense.T)
    np.testing.assert_array_equal(index.docs_, word_doc[1])
    np.testing.assert_array_equal(np.repeat(np.arange(n_words), np.diff(index.indptr_)), word_doc[0])
    np.testing.assert_allclose(index.weights_, dense.T[word_doc], rtol=1e-6)
    rng = np.random.default_rng(100 + seed)
    for _ in range(5):
        counts = rng.integers(0, 4, size=n_words) * (rng.random(n_words) < 0.5)
        q = counts * q_idf
        expected = dense @ q / np.linalg.norm(q) if q.any() else np.zeros(docs.n_docs)
        np.testing.assert_allclose(index.score_counts(counts), expected, rtol=1e-6, atol=1e-7)


def test_scoring_touches_only_the_query_words_postings() -> None:
    clips, docs = _random_corpus(5)
    index = MotionIndex(stop_share=1.0).fit(clips, 15, docs, rate_hz=10.0)
    w = int(np.argmax(np.diff(index.indptr_)))
    own = slice(index.indptr_[w], index.indptr_[w + 1])
    # Poison every other word's postings: a scorer that read them would return NaN.
    poisoned = np.full_like(index.weights_, np.nan)
    poisoned[own] = index.weights_[own]
    index.weights_ = poisoned
    counts = np.zeros(15)
    counts[w] = 2
    scores = index.score_counts(counts)
    assert np.isfinite(scores).all()
    # One-word query: exactly the documents containing the word score, and each scores its weight.
    assert np.flatnonzero(scores).tolist() == index.docs_[own].tolist()
    np.testing.assert_allclose(scores[index.docs_[own]], index.weights_[own], rtol=1e-6)


def test_fitted_arrays_contract() -> None:
    clips, docs = _random_corpus(7)
    index = MotionIndex().fit(clips, 15, docs, rate_hz=10.0)
    expected = {"idf_": np.float64, "stop_": np.bool_, "indptr_": np.int64, "docs_": np.int32,
                "weights_": np.float32, "doc_clip_": np.int32, "doc_start_s_": np.float32,
                "doc_end_s_": np.float32}
    for name, dtype in expected.items():
        a = getattr(index, name)
        assert a.dtype == dtype, name
        assert not a.flags.writeable, name
    assert index.n_clips_ == 12 and index.n_docs_ == docs.n_docs and index.rate_hz_ == 10.0
    np.testing.assert_allclose(index.doc_end_s_, docs.doc_end / 10.0)
    # Every document with postings has a unit-norm weight vector.
    norms = np.bincount(index.docs_, weights=index.weights_.astype(np.float64) ** 2, minlength=docs.n_docs)
    np.testing.assert_allclose(norms[norms > 0], 1.0, rtol=1e-6)


def test_from_arrays_round_trip_and_rejections() -> None:
    clips, docs = _random_corpus(8)
    index = MotionIndex(stop_share=0.6).fit(clips, 15, docs, rate_hz=10.0)
    arrays = dict(idf=index.idf_, stop=index.stop_, indptr=index.indptr_, docs=index.docs_,
                  weights=index.weights_, doc_clip=index.doc_clip_, doc_start_s=index.doc_start_s_,
                  doc_end_s=index.doc_end_s_, n_clips=12, rate_hz=10.0)
    again = MotionIndex.from_arrays(IndexArrays(**arrays), stop_share=0.6)
    assert again.stop_share == 0.6
    for name in ("idf", "stop", "indptr", "docs", "weights", "doc_clip", "doc_start_s", "doc_end_s"):
        np.testing.assert_array_equal(getattr(again.arrays, name), getattr(index, name + "_"))
    counts = np.bincount(clips[3], minlength=15)
    np.testing.assert_array_equal(again.score_counts(counts), index.score_counts(counts))
    bad_docs = index.docs_.copy()
    bad_docs[0] = docs.n_docs
    unsorted = index.docs_.copy()
    w = int(np.argmax(np.diff(index.indptr_)))
    unsorted[index.indptr_[w]], unsorted[index.indptr_[w] + 1] = (unsorted[index.indptr_[w] + 1],
                                                                  unsorted[index.indptr_[w]])
    bad_indptr = index.indptr_.copy()
    bad_indptr[-1] += 1
    for change, match in [({"docs": bad_docs}, "n_docs"), ({"docs": unsorted}, "ascend"),
                          ({"indptr": bad_indptr}, "indptr"), ({"n_clips": 5}, "n_clips"),
                          ({"weights": np.full_like(index.weights_, np.inf)}, "non-finite"),
                          ({"stop": index.stop_[:-1]}, "stop")]:
        with pytest.raises(ValueError, match=match):
            MotionIndex.from_arrays(IndexArrays(**{**arrays, **change}))


def test_fit_and_query_validate_input() -> None:
    docs = make_documents([4, 4, 2], rate_hz=1.0, segment_window_s=None, segment_hop_s=1)
    with pytest.raises(ValueError, match="outside"):
        MotionIndex().fit([np.array([0, 0, 1, 4]), *TOY_CLIPS[1:]], 4, docs, rate_hz=1.0)
    short = make_documents([4, 4, 3], rate_hz=1.0, segment_window_s=None, segment_hop_s=1)
    with pytest.raises(ValueError, match="document 2"):
        MotionIndex().fit(TOY_CLIPS, 4, short, rate_hz=1.0)
    with pytest.raises(ValueError, match="stop_share"):
        MotionIndex(stop_share=0.0).fit(TOY_CLIPS, 4, docs, rate_hz=1.0)
    with pytest.raises(ValueError, match="idf"):
        MotionIndex(idf="smooth").fit(TOY_CLIPS, 4, docs, rate_hz=1.0)
    index = _toy_index()
    with pytest.raises(ValueError, match="word ids"):
        index.query(np.array([0, 4]))
    with pytest.raises(ValueError, match="counts"):
        index.score_counts(np.array([1, -1, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        index.score_counts(np.ones(5))
    with pytest.raises(ValueError, match="finite"):
        index.hits_from_scores(np.array([0.5, np.nan, 0.0]))
    with pytest.raises(ValueError, match="not fitted"):
        MotionIndex().query(np.array([0]))


# ---------------------------------------------------------------------- documents


def test_make_documents_edge_cases() -> None:
    # rate 10 Hz: window 0.4 s = 4 frames, hop 0.3 s = 3 frames.
    # clip 0: 3 frames  < window -> whole clip only.
    # clip 1: 4 frames == window -> whole clip only (segments only when longer).
    # clip 2: 10 frames = 4 + 2*3 (exact multiple) -> starts 0, 3, 6; no tail segment.
    # clip 3: 11 frames -> starts 0, 3, 6, then 7 flush with the end to cover frame 10.
    table = make_documents([3, 4, 10, 11], rate_hz=10.0, segment_window_s=0.4, segment_hop_s=0.3)
    assert table.doc_clip.tolist() == [0, 1, 2, 3, 2, 2, 2, 3, 3, 3, 3]
    assert table.doc_start.tolist() == [0, 0, 0, 0, 0, 3, 6, 0, 3, 6, 7]
    assert table.doc_end.tolist() == [3, 4, 10, 11, 4, 7, 10, 4, 7, 10, 11]
    assert table.n_docs == 11
    for a in (table.doc_clip, table.doc_start, table.doc_end):
        assert a.dtype == np.int32 and not a.flags.writeable


def test_make_documents_hop_wider_than_window_still_covers_the_tail() -> None:
    # window 2, hop 5 over 9 frames: starts 0, 5, then 7 (5 + 2 = 7 < 9).
    table = make_documents([9], rate_hz=1.0, segment_window_s=2, segment_hop_s=5)
    assert table.doc_start.tolist() == [0, 0, 5, 7]
    assert table.doc_end.tolist() == [9, 2, 7, 9]


def test_make_documents_whole_clips_only_and_errors() -> None:
    table = make_documents([5, 7], rate_hz=30.0, segment_window_s=None, segment_hop_s=0.5)
    assert table.doc_clip.tolist() == [0, 1] and table.doc_end.tolist() == [5, 7]
    with pytest.raises(ValueError, match=r"clip_lengths\[1\] = 0"):
        make_documents([5, 0], rate_hz=30.0, segment_window_s=1.0, segment_hop_s=0.5)
    with pytest.raises(ValueError, match="rate_hz"):
        make_documents([5], rate_hz=0.0, segment_window_s=1.0, segment_hop_s=0.5)
    with pytest.raises(ValueError, match="segment_hop_s"):
        make_documents([5], rate_hz=30.0, segment_window_s=1.0, segment_hop_s=-1)
    with pytest.raises(ValueError, match="clip_lengths"):
        make_documents([], rate_hz=30.0, segment_window_s=1.0, segment_hop_s=0.5)


def test_soft_counts_hand_worked():
    # Clip 0: frames {w0: .75, w1: .25} and {w1: .5, w0: .5} -> n_0 = 1.25, n_1 = 0.75.
    # Clip 1: one frame, all on w2 (its w0 weight 0 does not count as an occurrence).
    # N = 2 whole-clip documents, df = 1 for each word, idf = ln 2; doc 0's weights are
    # (1.25, 0.75) / sqrt(1.25^2 + 0.75^2) = (0.8575, 0.5145), doc 1's w2 weight is 1.
    words = [np.array([[0, 1], [1, 0]]), np.array([[2, 0]])]
    weights = [np.array([[0.75, 0.25], [0.5, 0.5]]), np.array([[1.0, 0.0]])]
    docs = make_documents([2, 1], rate_hz=1.0, segment_window_s=None, segment_hop_s=1.0)
    index = MotionIndex().fit(words, 3, docs, rate_hz=1.0, clip_weights=weights)
    np.testing.assert_allclose(index.idf_, [math.log(2)] * 3)
    assert index.indptr_.tolist() == [0, 1, 2, 3] and index.docs_.tolist() == [0, 0, 1]
    norm = math.hypot(1.25, 0.75)
    np.testing.assert_allclose(index.weights_, [1.25 / norm, 0.75 / norm, 1.0], rtol=1e-6)


def test_one_hot_soft_counts_equal_hard_counts():
    rng = np.random.default_rng(5)
    hard = [rng.integers(0, 12, size=n) for n in (40, 25, 60)]
    soft = [np.stack([w, (w + 1) % 12], axis=1) for w in hard]
    one_hot = [np.tile([1.0, 0.0], (w.shape[0], 1)) for w in hard]
    docs = make_documents([40, 25, 60], rate_hz=10.0, segment_window_s=1.0, segment_hop_s=0.5)
    a = MotionIndex().fit(hard, 12, docs, rate_hz=10.0)
    b = MotionIndex().fit(soft, 12, docs, rate_hz=10.0, clip_weights=one_hot)
    for name in ("idf_", "stop_", "indptr_", "docs_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(a.weights_, b.weights_, rtol=1e-6)


def test_soft_counts_are_validated():
    docs = make_documents([2], rate_hz=1.0, segment_window_s=None, segment_hop_s=1.0)
    words = [np.array([[0, 1], [1, 0]])]
    with pytest.raises(ValueError, match="match clip_words"):
        MotionIndex().fit(words, 2, docs, rate_hz=1.0, clip_weights=[np.ones((2, 3))])
    with pytest.raises(ValueError, match=">= 0"):
        MotionIndex().fit(words, 2, docs, rate_hz=1.0, clip_weights=[-np.ones((2, 2))])
    with pytest.raises(ValueError, match=r"\(n_frames, m\)"):
        MotionIndex().fit([np.array([0, 1])], 2, docs, rate_hz=1.0, clip_weights=[np.ones(2)])
