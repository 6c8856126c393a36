"""The index's pair counting without ``np.unique`` (``index_postings.count_keys``) gives the old formula's bits.

The old formula is kept here verbatim: ``np.unique`` of the (word x document) keys with
``return_counts`` (hard words) or ``return_inverse`` and a weighted ``np.bincount`` (soft words).
Both of ``count_keys``' paths (the dense count and the stable sort) are compared with it, and a
whole ``MotionIndex.fit`` over generated clips is compared array for array, byte for byte.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.daemon.engine import index_postings
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index_postings import count_keys, count_postings


def old_count(keys: np.ndarray, weights: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Session 5's ``_count_pairs`` core: (counts, keys)."""
    if weights is None:
        present, counts = np.unique(keys, return_counts=True)
        return counts, present
    present, inverse = np.unique(keys, return_inverse=True)
    counts = np.bincount(inverse.ravel(), weights=weights)
    return counts[counts > 0], present[counts > 0]


def _same(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> None:
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


@settings(max_examples=60, deadline=None)
@given(n_keys=st.integers(1, 400), n_possible=st.integers(1, 3000), soft=st.booleans(), zeros=st.booleans(),
       seed=st.integers(0, 2**31))
def test_count_keys_matches_unique_on_both_paths(n_keys: int, n_possible: int, soft: bool, zeros: bool,
                                                 seed: int) -> None:
    rng = np.random.default_rng(seed)
    keys = rng.integers(0, n_possible, size=n_keys).astype(np.int64)
    weights = None
    if soft:
        # Weights of many magnitudes (so the order of the additions shows in the bits), some 0.
        weights = rng.random(n_keys) * 10.0 ** rng.integers(-8, 8, size=n_keys)
        if zeros:
            weights[rng.random(n_keys) < 0.3] = 0.0
    expected = old_count(keys, weights)
    for dense in (True, False, None):  # the dense count, the sort, the rule
        _same(count_keys(keys, weights, n_possible, dense), expected)


def _old_postings(words: list[np.ndarray], n_words: int, documents, weights: list[np.ndarray] | None,
                  monkeypatch: pytest.MonkeyPatch, dense_limit: int):
    monkeypatch.setattr(index_postings, "DENSE_KEYS_PER_KEY", dense_limit)
    return count_postings(words, n_words, documents, 30.0, weights, 0.5, "linear")


@pytest.mark.parametrize("soft", [False, True])
def test_postings_identical_to_unique_formula(soft: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    lengths = rng.integers(20, 400, size=40)
    n_words = 3000  # enough that most words are not stop words
    if soft:
        words = [rng.integers(0, n_words, size=(n, 3)) for n in lengths]
        weights = [rng.random((n, 3)) for n in lengths]
    else:
        words = [rng.integers(0, n_words, size=n) for n in lengths]
        weights = None
    documents = make_documents([int(n) for n in lengths], 30.0, 2.0, 0.5)
    results = [_old_postings(words, n_words, documents, weights, monkeypatch, limit) for limit in (10**9, 0)]

    # The reference: the same count with np.unique in place of count_keys.
    monkeypatch.setattr(index_postings, "count_keys", lambda keys, w, n: old_count(keys, w))
    reference = count_postings(words, n_words, documents, 30.0, weights, 0.5, "linear")
    for got in results:
        for name in ("idf", "stop", "indptr", "docs", "weights", "doc_clip", "doc_start_s", "doc_end_s"):
            a, b = getattr(got, name), getattr(reference, name)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
    assert results[0].docs.size > 0
