"""Vocabulary sets: blocks of columns, offset word ids, block weights, validation."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine.vocabularies import Block, VocabularySet, fit_vocabulary_set
from motionwords.daemon.engine.vocabulary import Vocabulary


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    return np.random.default_rng(3).normal(size=(200, 5))


def test_one_plain_block_maps_exactly_as_its_vocabulary(frames):
    vocab = Vocabulary(n_words=6, seed=0, n_init=1).fit(frames)
    vset = VocabularySet([vocab], [Block("all", tuple(range(5)))], 5)
    assert vset.is_plain and vset.n_words == 6 and vset.offsets_.tolist() == [0, 6]
    w, q = vset.transform_soft(frames, 3, 1.5)
    w0, q0 = vocab.transform_soft(frames, 3, 1.5)
    np.testing.assert_array_equal(w, w0)
    np.testing.assert_array_equal(q, q0)
    np.testing.assert_array_equal(vset.transform(frames)[:, 0], vocab.transform(frames))


def test_blocks_read_their_columns_with_offset_ids_and_weights(frames):
    blocks = [Block("all", (0, 1, 2, 3, 4)), Block("left", (0, 1), 0.5), Block("right", (3, 4), 2.0)]
    vset = fit_vocabulary_set(frames, blocks, [6, 4, 3], seed=0)
    # Ids: block 0 owns 0..5, block 1 6..9, block 2 10..12.
    assert vset.offsets_.tolist() == [0, 6, 10, 13] and vset.n_words == 13 and not vset.is_plain
    words, weights = vset.transform_soft(frames, 2, 1.5)
    assert words.shape == weights.shape == (200, 6)
    assert words[:, 0:2].max() < 6 and 6 <= words[:, 2:4].min() and words[:, 2:4].max() < 10
    assert 10 <= words[:, 4:6].min() and words[:, 4:6].max() < 13
    # Each block's weights sum to its block weight in every frame.
    np.testing.assert_allclose(weights[:, 0:2].sum(1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(weights[:, 2:4].sum(1), 0.5, rtol=1e-6)
    np.testing.assert_allclose(weights[:, 4:6].sum(1), 2.0, rtol=1e-6)
    # Block "left" is a vocabulary fitted on columns 0 and 1 alone (same seed, same k-means).
    alone = Vocabulary(n_words=4, seed=0).fit(frames[:, [0, 1]])
    np.testing.assert_array_equal(words[:, 2] - 6, alone.transform(frames[:, [0, 1]]))
    hard = vset.transform(frames)
    np.testing.assert_array_equal(hard, words[:, [0, 2, 4]])


def test_soft_words_cannot_exceed_the_smallest_vocabulary(frames):
    vset = fit_vocabulary_set(frames, [Block("all", tuple(range(5))), Block("one", (2,), 1.0)], [6, 2])
    with pytest.raises(ValueError, match=r"n_nearest must be an int in \[1, 2\]"):
        vset.transform_soft(frames, 3)
    with pytest.raises(ValueError, match="4 columns; this vocabulary set maps 5"):
        vset.transform(np.ones((2, 4)))


@pytest.mark.parametrize("kwargs, match", [
    ({"name": "", "columns": (0,)}, "non-empty name"),
    ({"name": "b", "columns": ()}, "ascending distinct"),
    ({"name": "b", "columns": (1, 1)}, "ascending distinct"),
    ({"name": "b", "columns": (-1, 0)}, "ascending distinct"),
    ({"name": "b", "columns": (0,), "weight": 0.0}, "weight must be finite and > 0"),
    ({"name": "b", "columns": (0,), "weight": float("nan")}, "weight must be finite and > 0"),
])
def test_bad_blocks_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Block(**kwargs)


def test_a_set_checks_its_vocabularies_against_their_blocks(frames):
    vocab = Vocabulary(n_words=4, seed=0, n_init=1).fit(frames[:, :2])
    with pytest.raises(ValueError, match="has 2 features; the block lists 3 columns"):
        VocabularySet([vocab], [Block("b", (0, 1, 2))], 5)
    with pytest.raises(ValueError, match="reads column 7; frames have 5"):
        VocabularySet([vocab], [Block("b", (6, 7))], 5)
    with pytest.raises(ValueError, match="one block per vocabulary"):
        VocabularySet([vocab], [], 5)
    with pytest.raises(ValueError, match="not fitted"):
        VocabularySet([Vocabulary(n_words=4)], [Block("b", (0, 1))], 5)
