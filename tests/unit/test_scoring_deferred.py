"""The soft updates' deferred dot scatter (IncrementalScorer._flush) gives the bits of applying each word at once.

Before, each soft shift scattered its words into ``dot`` at once, one ``dot[docs_w] += d * W_w``
per word (one np.add.at for several). Now they wait for the next read (scores, top, dot) or
PENDING_MAX words. The reference below applies every word at once, as before; the scorer's
``dot`` must equal it bit for bit, read after every shift or only at the end, and the hard
updates and resyncs that meet pending scatters must see them in order.
"""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine import scoring
from motionwords.daemon.engine.scoring import IncrementalScorer
from motionwords.daemon.engine.scoring_tables import ScoringTables


def random_tables(seed: int, n_words: int = 40, n_docs: int = 60, n_clips: int = 9) -> ScoringTables:
    rng = np.random.default_rng(seed)
    per_word = [rng.permutation(n_docs)[: rng.integers(0, 25)] for _ in range(n_words)]
    indptr = np.concatenate(([0], np.cumsum([d.size for d in per_word])))
    weights = rng.random(int(indptr[-1])).astype(np.float32)
    stop = np.array([d.size == 0 and w % 3 == 0 for w, d in enumerate(per_word)])
    return ScoringTables(idf=rng.random(n_words) * 3, stop=stop, indptr=indptr, docs=np.concatenate(per_word),
                         weights=weights, doc_clip=rng.integers(0, n_clips, size=n_docs), n_clips=n_clips)


def soft_shifts(seed: int, tables: ScoringTables, n_steps: int = 300, m: int = 4, window: int = 6):
    """(entering, leaving, entering weights, leaving weights) of a window of ``window`` frames of m soft words."""
    rng = np.random.default_rng(seed + 1)
    held: list[tuple[list[int], list[float]]] = []
    for _ in range(n_steps):
        ent, ew, lea, lw = [], [], [], []
        for _ in range(int(rng.integers(1, 3))):
            words = rng.integers(0, tables.n_words, size=m).tolist()
            wts = np.round(rng.random(m), int(rng.integers(1, 4))).tolist()
            wts[0] = 0.0 if rng.random() < 0.2 else wts[0]  # weight-0 entries count nothing
            held.append((words, wts))
            ent += words
            ew += wts
            if len(held) > window:
                old_words, old_wts = held.pop(0)
                lea += old_words
                lw += old_wts
        yield ent, lea, ew, lw


def reference_dot(tables: ScoringTables, shifts) -> np.ndarray:
    """Each shift's words applied at once, in _update_small_soft's order: one fancy-index += per word."""
    dot = np.zeros(tables.n_docs)
    for ent, lea, ew, lw in shifts:
        delta: dict[int, list] = {}
        for w, a in zip(ent, ew):
            if a > 0.0:
                e = delta.setdefault(w, [0.0, 0])
                e[0] += a
                e[1] += 1
        for w, a in zip(lea, lw):
            if a > 0.0:
                e = delta.setdefault(w, [0.0, 0])
                e[0] -= a
                e[1] -= 1
        for w, (d, n) in delta.items():
            if (d or n) and tables.word_docs[w].size:
                dot[tables.word_docs[w]] += d * tables.word_values[w]
    return dot


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("read_every", [1, 3, 1000])
def test_deferred_scatter_gives_the_bits_of_the_eager_one(seed: int, read_every: int) -> None:
    tables = random_tables(seed)
    shifts = list(soft_shifts(seed, tables))
    scorer = IncrementalScorer(tables, resync_every=None)
    for i, (ent, lea, ew, lw) in enumerate(shifts):
        scorer.shift(ent, lea, ew, lw)
        if i % read_every == 0:
            scorer.top(3)  # a read applies what waits
    assert scorer.dot.tobytes() == reference_dot(tables, shifts).tobytes()


def test_many_waiting_words_are_applied_without_a_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scoring, "PENDING_MAX", 5)
    tables = random_tables(7)
    shifts = list(soft_shifts(7, tables, n_steps=50))
    scorer = IncrementalScorer(tables, resync_every=None)
    for ent, lea, ew, lw in shifts:
        scorer.shift(ent, lea, ew, lw)
    assert scorer.dot.tobytes() == reference_dot(tables, shifts).tobytes()


def test_a_hard_update_after_waiting_soft_words_sees_them_first() -> None:
    tables = random_tables(3)
    shifts = list(soft_shifts(3, tables, n_steps=20))
    scorer = IncrementalScorer(tables, resync_every=None)
    for ent, lea, ew, lw in shifts:
        scorer.shift(ent, lea, ew, lw)
    word = next(w for w in range(tables.n_words) if tables.word_docs[w].size)
    scorer.add(word)  # a hard word: its scatter comes after the soft ones waiting
    expected = reference_dot(tables, shifts)
    expected[tables.word_docs[word]] += tables.word_values[word]
    assert scorer.dot.tobytes() == expected.tobytes()


def test_resync_and_reset_drop_nothing_they_should_keep() -> None:
    tables = random_tables(5)
    scorer = IncrementalScorer(tables, resync_every=None)
    for ent, lea, ew, lw in soft_shifts(5, tables, n_steps=40):
        scorer.shift(ent, lea, ew, lw)
    held = float(scorer.counts.sum())
    for ent, _lea, ew, _lw in soft_shifts(6, tables, n_steps=3):
        scorer.shift([], [], [], [])  # nothing moves: nothing waits
        scorer.shift(ent, [], ew, [])  # these wait when the resync comes
    assert scorer.counts.sum() > held
    scorer.resync()  # from counts: the fresh dot; what waited must not be applied on top of it later
    fresh = np.bincount(tables.docs, weights=scorer.counts[tables.posting_word] * tables.values,
                        minlength=tables.n_docs)
    scorer.top(3)
    assert scorer.dot.tobytes() == fresh.tobytes()
    scorer.shift([1, 2], [], [0.5, 0.25], [])
    scorer.reset()  # what waited goes with the histogram
    scorer.add(3)
    expected = np.zeros(tables.n_docs)
    expected[tables.word_docs[3]] += tables.word_values[3]
    assert scorer.dot.tobytes() == expected.tobytes()
