"""Sliding window and window scorer: ring buffer, hop rule, equivalence with a fresh recount."""

from __future__ import annotations

import numpy as np
import pytest

# The scorer tests' dense references and toy tables (tests/unit is on sys.path under pytest).
from test_scoring import dense_clip_best, dense_scores, dense_scores_soft, random_tables, toy_tables

from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.scoring import IncrementalScorer
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.engine.window import SlidingWindow, WindowScorer
from motionwords.protocol.errors import ParameterError


@pytest.fixture
def toy() -> ScoringTables:
    return toy_tables()


@pytest.mark.parametrize(
    ("seed", "n_frames", "resync_every", "clips_sorted"),
    [(0, 1, None, True), (1, 7, None, False), (2, 50, 37, True), (3, 333, 1000, False),
     (4, "random", None, True), (5, "random", 500, False)],
)
def test_incremental_equals_fresh_recount(seed: int, n_frames: int | str, resync_every: int | None,
                                          clips_sorted: bool) -> None:
    rng = np.random.default_rng(100 + seed)
    n_frames = int(rng.integers(2, 400)) if n_frames == "random" else int(n_frames)
    tables, w = random_tables(seed=seed, clips_sorted=clips_sorted)
    ws = WindowScorer(tables, n_frames, hop_frames=5, resync_every=resync_every)
    n_done = 0
    while n_done < 20_000:
        # Mostly single frames, sometimes bursts, now and then longer than the window.
        size = int(rng.choice([1, 1, 1, 3, 9, n_frames + 2]))
        ws.push(rng.integers(0, tables.n_words, size=size))
        n_done += size
        if rng.random() < 0.02:
            words = ws.window.words()
            ref = dense_scores(w, tables, words)
            np.testing.assert_allclose(ws.scores(), ref, rtol=0, atol=1e-9)
            assert np.array_equal(ws.scorer.counts, np.bincount(words, minlength=tables.n_words))
            best, best_doc = ws.clip_scores()
            ref_best, _ = dense_clip_best(tables, ref)
            np.testing.assert_allclose(best, ref_best, rtol=0, atol=1e-9)
            # The chosen doc must reach its clip's best (ties may pick either).
            has_docs = best_doc >= 0
            np.testing.assert_allclose(ref[best_doc[has_docs]], ref_best[has_docs], atol=1e-9)
            assert np.array_equal(has_docs, np.isin(np.arange(tables.n_clips), tables.doc_clip))


def test_sliding_window_ring_buffer() -> None:
    win = SlidingWindow(4)
    ent, lea, _, _ = win.push([1, 2, 3])
    assert (ent.tolist(), lea.tolist(), win.n_filled) == ([1, 2, 3], [], 3)
    ent, lea, _, _ = win.push([4, 5])  # 1 leaves
    assert (ent.tolist(), lea.tolist(), win.words().tolist()) == ([4, 5], [1], [2, 3, 4, 5])
    ent, lea, _, _ = win.push(np.array([6, 7, 8, 9, 10, 11]))  # longer than the window: 6, 7 never count
    assert (ent.tolist(), lea.tolist(), win.words().tolist()) == ([8, 9, 10, 11], [2, 3, 4, 5], [8, 9, 10, 11])
    ent, lea, _, _ = win.push([])
    assert (ent.size, lea.size, win.n_filled) == (0, 0, 4)
    win.reset()
    assert win.n_filled == 0 and win.words().size == 0


def test_sliding_window_multiset_bookkeeping() -> None:
    rng = np.random.default_rng(7)
    for n_frames in (1, 2, 5, 31):
        win = SlidingWindow(n_frames)
        held = np.zeros(20, dtype=int)
        pushed: list[int] = []
        for _ in range(300):
            words = rng.integers(0, 20, size=int(rng.integers(0, 2 * n_frames + 3)))
            ent, lea, _, _ = win.push(words)
            held += np.bincount(ent, minlength=20) - np.bincount(lea, minlength=20)
            pushed += words.tolist()
            assert win.words().tolist() == pushed[-n_frames:] if pushed else win.words().size == 0
            assert np.array_equal(held, np.bincount(win.words(), minlength=20))


def test_window_scorer_small_and_bulk_paths_agree() -> None:
    tables, _ = random_tables(seed=11)
    words = np.random.default_rng(11).integers(0, tables.n_words, size=400)
    one, bulk = WindowScorer(tables, 30, 5), WindowScorer(tables, 30, 5)
    for w in words.tolist():
        one.push([w])
    for chunk in np.array_split(words, 13):
        bulk.push(chunk)
    assert np.array_equal(one.window.words(), bulk.window.words())
    np.testing.assert_allclose(one.scores(), bulk.scores(), rtol=0, atol=1e-12)


def test_hop_rule_publishes_once_half_full(toy: ScoringTables) -> None:
    # window 10 -> min fill 5; hop 4: boundary 4 is too early (4 words), 8 and 12 are due.
    ws = WindowScorer(toy, window_frames=10, hop_frames=4)
    due_at = []
    for frame in range(1, 14):
        ws.push([frame % 2])
        if ws.due():
            due_at.append(frame)
            ws.clear_due()
    assert due_at == [8, 12]
    ws.reset()
    ws.push(np.zeros(9, dtype=int))  # boundaries 4 (not filled enough) and 8
    assert ws.n_hops_due == 1
    ws.push(np.zeros(12, dtype=int))  # frames 10..21: boundaries 12, 16, 20
    assert ws.n_hops_due == 4
    assert WindowScorer(toy, 10, 4, min_fill_frames=1).window.n_frames == 10


def test_trusted_push_takes_the_vocabulary_dtypes_and_matches_push() -> None:
    # The live path feeds int32 words and float32 weights (n, m) straight to push_trusted; the
    # window, the scores and the hop count must be those of the validating push.
    tables, _ = random_tables(seed=13)
    words, weights = random_soft(np.random.default_rng(13), 120, tables.n_words, 3)
    words, weights = words.astype(np.int32), weights.astype(np.float32)  # as transform_soft gives them
    public, private = (WindowScorer(tables, 30, 5, n_words_per_frame=3) for _ in range(2))
    for lo, hi in zip([0, 1, 2, 3, 5, 40, 41], [1, 2, 3, 5, 40, 41, 120]):  # small and bulk paths
        public.push(words[lo:hi], weights[lo:hi])
        private.push_trusted(words[lo:hi], weights[lo:hi])
        assert private.n_hops_due == public.n_hops_due
    assert np.array_equal(private.window.words(), public.window.words())
    assert np.array_equal(private.window.weights(), public.window.weights())
    assert np.array_equal(private.scores(), public.scores())
    hard_public, hard_private = WindowScorer(tables, 30, 5), WindowScorer(tables, 30, 5)
    for w in words[:40, 0].tolist():
        hard_public.push([w])
        hard_private.push_trusted(np.array([[w]], dtype=np.int32), None)  # transform's (n,) as (n, 1)
    assert np.array_equal(hard_private.scores(), hard_public.scores())


def test_due_after_predicts_the_hop_rule_without_changing_anything(toy: ScoringTables) -> None:
    # window 10 -> min fill 5, hop 4; pushes of 1, 2 or 3 frames at random.
    ws = WindowScorer(toy, window_frames=10, hop_frames=4)
    sizes = np.random.default_rng(0).integers(1, 4, size=40).tolist()
    n_due = 0
    for n in sizes:
        before = (ws.n_pushed, ws.n_hops_due)
        predicted = ws.due_after(n)
        assert (ws.n_pushed, ws.n_hops_due) == before
        ws.push(np.zeros(n, dtype=int))
        assert predicted == ws.due()
        n_due += ws.due()
        ws.clear_due()
    assert 5 < n_due < len(sizes)  # both answers were exercised


def test_parameter_validation_names_the_parameter(toy: ScoringTables) -> None:
    # The engine's own error, naming its own parameter (no config key: that is the config layer's).
    with pytest.raises(ParameterError, match=r"n_frames must be an int >= 1, got 0"):
        SlidingWindow(0)
    with pytest.raises(ParameterError, match="got float 2.5"):
        SlidingWindow(2.5)
    with pytest.raises(ParameterError, match="window_frames must be an int >= 1, got bool True"):
        WindowScorer(toy, True, 1)
    with pytest.raises(ParameterError) as info:
        WindowScorer(toy, 10, 0)
    assert info.value.parameter == "hop_frames" and isinstance(info.value, ValueError)
    with pytest.raises(ParameterError, match=r"min_fill_frames must be an int in \[1, 10\], got 11"):
        WindowScorer(toy, 10, 2, min_fill_frames=11)
    with pytest.raises(ValueError, match="resync_every"):
        IncrementalScorer(toy, resync_every=0)
    with pytest.raises(ValueError, match="positive integer"):
        IncrementalScorer(toy).top(0)


def test_live_scores_match_motion_index() -> None:
    # The offline path (MotionIndex.score_counts / hits_from_scores) and the live one
    # must agree, so a tagger's timeline and the daemon's ranks come out the same.
    rng = np.random.default_rng(21)
    n_words = 30
    clips = [rng.integers(0, n_words, size=int(n)) for n in rng.integers(20, 120, size=12)]
    documents = make_documents([c.size for c in clips], rate_hz=10.0, segment_window_s=2.0, segment_hop_s=1.0)
    index = MotionIndex(stop_share=0.6).fit(clips, n_words, documents, rate_hz=10.0)
    tables = ScoringTables.from_index(index)
    ws = WindowScorer(tables, window_frames=25, hop_frames=5)
    n_checked = 0
    for chunk in np.array_split(rng.integers(0, n_words, size=600), 150):
        ws.push(chunk)
        if ws.due():
            ws.clear_due()
            counts = np.bincount(ws.window.words(), minlength=n_words)
            np.testing.assert_allclose(ws.scores(), index.score_counts(counts), rtol=0, atol=1e-9)
            hits = index.hits_from_scores(index.score_counts(counts), top_k=5)
            top = ws.top(5)
            assert top.clips.tolist() == [h.clip for h in hits]
            assert top.docs.tolist() == [h.doc for h in hits]
            n_checked += 1
    assert n_checked > 50


def random_soft(rng: np.random.Generator, n_frames: int, n_words: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames of m distinct words with random weights summing to 1, some of them 0 (a dropped tail)."""
    words = np.argsort(rng.random((n_frames, n_words)), axis=1)[:, :m]
    weights = rng.random((n_frames, m)) * (rng.random((n_frames, m)) < 0.85)
    weights[:, 0] += 0.05  # every frame keeps some weight
    return words, weights / weights.sum(axis=1, keepdims=True)


@pytest.mark.parametrize(
    ("seed", "n_frames", "resync_every", "clips_sorted"),
    [(0, 1, None, True), (1, 7, None, False), (2, 50, 37, True), (3, 333, 1000, False),
     (4, "random", None, True), (5, "random", 500, False)],
)
def test_soft_incremental_equals_fresh_recount(seed: int, n_frames: int | str, resync_every: int | None,
                                               clips_sorted: bool) -> None:
    # Three soft words per frame over tables with stop words and an idf-0 word.
    rng = np.random.default_rng(200 + seed)
    n_frames = int(rng.integers(2, 400)) if n_frames == "random" else int(n_frames)
    tables, w = random_tables(seed=seed, clips_sorted=clips_sorted)
    ws = WindowScorer(tables, n_frames, hop_frames=5, resync_every=resync_every, n_words_per_frame=3)
    n_done = n_checked = 0
    while n_done < 20_000:
        size = int(rng.choice([1, 1, 1, 3, 9, n_frames + 2]))
        ws.push(*random_soft(rng, size, tables.n_words, 3))
        n_done += size
        if rng.random() < 0.02:
            words, weights = ws.window.words(), ws.window.weights()
            assert words.shape == weights.shape == (min(n_done, n_frames), 3)
            ref = dense_scores_soft(w, tables, words, weights)
            np.testing.assert_allclose(ws.scores(), ref, rtol=0, atol=1e-9)
            counts = np.bincount(words.ravel(), weights=weights.ravel(), minlength=tables.n_words)
            np.testing.assert_allclose(ws.scorer.counts, counts, rtol=0, atol=1e-9)
            weighted = (tables.sq_coef[words] > 0) & (weights > 0)
            assert ws.scorer.n_weighted == int(weighted.sum())
            best, _ = ws.clip_scores()
            np.testing.assert_allclose(best, dense_clip_best(tables, ref)[0], rtol=0, atol=1e-9)
            n_checked += 1
    assert n_checked >= 5


def test_soft_window_ring_and_unit_weights() -> None:
    win = SlidingWindow(2, n_words_per_frame=3)
    ent, lea, ew, lw = win.push([[1, 2, 3]])  # no weights: 1 each, reported as None
    assert (ent.tolist(), lea.size, ew, lw) == ([[1, 2, 3]], 0, None, None)
    ent, lea, ew, lw = win.push([[4, 5, 6], [7, 8, 9]], [[0.5, 0.5, 0.0], [0.2, 0.3, 0.5]])
    assert (ent.tolist(), lea.tolist(), lw) == ([[4, 5, 6], [7, 8, 9]], [[1, 2, 3]], None)
    assert ew.tolist() == [[0.5, 0.5, 0.0], [0.2, 0.3, 0.5]]
    ent, lea, ew, lw = win.push([[1, 1, 1]])  # unweighted again: the leaving frame's weights are real
    assert (lea.tolist(), ew, lw.tolist()) == ([[4, 5, 6]], None, [[0.5, 0.5, 0.0]])
    assert win.weights().tolist() == [[0.2, 0.3, 0.5], [1.0, 1.0, 1.0]]
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        win.push([1, 2, 3])
    with pytest.raises(ValueError, match="shape of its word ids"):
        win.push([[1, 2, 3]], [0.5, 0.5])
    with pytest.raises(ParameterError, match="n_words_per_frame must be an int >= 1"):
        SlidingWindow(3, n_words_per_frame=0)
    win.reset()
    assert win.contents()[1] is None and win.words().shape == (0, 3)


def test_window_scorer_soft_small_and_bulk_paths_agree() -> None:
    tables, _ = random_tables(seed=12)
    words, weights = random_soft(np.random.default_rng(12), 400, tables.n_words, 3)
    one, bulk = (WindowScorer(tables, 30, 5, n_words_per_frame=3) for _ in range(2))
    for f in range(words.shape[0]):
        one.push(words[f:f + 1], weights[f:f + 1])
    for chunk in np.array_split(np.arange(words.shape[0]), 13):
        bulk.push(words[chunk], weights[chunk])
    assert np.array_equal(one.window.words(), bulk.window.words())
    np.testing.assert_allclose(one.scores(), bulk.scores(), rtol=0, atol=1e-12)
    assert one.n_pushed == bulk.n_pushed == 400


def test_mixed_weighted_and_unit_pushes_on_one_word_per_frame() -> None:
    # A hard window that once held weights must still report the real leaving weights.
    tables, w = random_tables(seed=13)
    rng = np.random.default_rng(13)
    ws = WindowScorer(tables, 20, 5)
    for step in range(600):
        size = int(rng.choice([1, 2, 25]))
        words = rng.integers(0, tables.n_words, size=size)
        ws.push(words, rng.random(size) if step % 3 == 0 else None)
        held_words, held_weights = ws.window.words(), ws.window.weights()
        np.testing.assert_allclose(ws.scores(), dense_scores_soft(w, tables, held_words, held_weights),
                                   rtol=0, atol=1e-9)


def test_soft_window_emptied_of_weighted_words_scores_exactly_zero() -> None:
    tables, _ = random_tables(seed=14)
    ws = WindowScorer(tables, 40, 5, resync_every=None, n_words_per_frame=3)
    ws.push(*random_soft(np.random.default_rng(14), 100, tables.n_words, 3))
    stop_words = np.flatnonzero(tables.stop)[:3]
    for _ in range(40):  # a window's worth of stop-word frames pushes every weighted entry out
        ws.push(stop_words[None, :], [[0.2, 0.3, 0.5]])
    assert ws.scorer.n_weighted == 0
    assert np.array_equal(ws.scores(), np.zeros(tables.n_docs))


def test_live_soft_scores_match_motion_index() -> None:
    # Offline, MotionIndex.fit(clip_weights=...) counts soft documents; live, the window's
    # summed weights must score the same as MotionIndex.score_counts on them.
    rng = np.random.default_rng(22)
    n_words = 30
    soft = [random_soft(rng, int(n), n_words, 3) for n in rng.integers(20, 120, size=12)]
    documents = make_documents([s[0].shape[0] for s in soft], rate_hz=10.0, segment_window_s=2.0,
                               segment_hop_s=1.0)
    index = MotionIndex(stop_share=0.6).fit([s[0] for s in soft], n_words, documents, rate_hz=10.0,
                                            clip_weights=[s[1] for s in soft])
    ws = WindowScorer(ScoringTables.from_index(index), window_frames=25, hop_frames=5, n_words_per_frame=3)
    words, weights = random_soft(rng, 600, n_words, 3)
    n_checked = 0
    for chunk in np.array_split(np.arange(600), 150):
        ws.push(words[chunk], weights[chunk])
        if ws.due():
            ws.clear_due()
            counts = np.bincount(ws.window.words().ravel(), weights=ws.window.weights().ravel(),
                                 minlength=n_words)
            np.testing.assert_allclose(ws.scores(), index.score_counts(counts), rtol=0, atol=1e-9)
            hits = index.hits_from_scores(index.score_counts(counts), top_k=5)
            assert ws.top(5).clips.tolist() == [h.clip for h in hits]
            n_checked += 1
    assert n_checked > 50
