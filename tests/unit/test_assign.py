"""The word-assignment kernels (engine/assign.py): the one path offline and live words take."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine.assign import FusedKernel, WordAssigner
from motionwords.daemon.engine.vocabularies import Block, VocabularySet, fit_vocabulary_set
from motionwords.daemon.engine.vocabulary import Vocabulary


def _frames(n: int = 300, width: int = 7, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(12, width)) * 3
    return (centres[rng.integers(0, 12, size=n)] + rng.normal(size=(n, width)) * 0.4).astype(np.float32)


@pytest.fixture(scope="module")
def three_blocks() -> VocabularySet:
    blocks = [Block("all", tuple(range(7))), Block("first", (0, 1, 2, 3), 0.5), Block("last", (4, 5, 6), 2.0)]
    return fit_vocabulary_set(_frames(), blocks, [9, 6, 4], seed=0)


def test_fused_kernel_equals_each_vocabulary_on_its_columns(three_blocks: VocabularySet) -> None:
    x = _frames(80, seed=5).astype(np.float64)
    words, weights = three_blocks.kernel.soft(x, 2, 1.5)
    hard = three_blocks.kernel.nearest(x)
    for b, (vocab, block) in enumerate(zip(three_blocks.vocabularies, three_blocks.blocks)):
        w_b, q_b = vocab.transform_soft(x[:, list(block.columns)], 2, 1.5)
        offset = int(three_blocks.offsets_[b])
        np.testing.assert_array_equal(words[:, 2 * b:2 * b + 2], w_b + offset)
        np.testing.assert_allclose(weights[:, 2 * b:2 * b + 2], q_b * block.weight, rtol=1e-6)
        np.testing.assert_array_equal(hard[:, b], vocab.transform(x[:, list(block.columns)]) + offset)


def test_assigner_is_weighted_for_several_blocks_or_soft_words(three_blocks: VocabularySet) -> None:
    x = _frames(50, seed=6)
    soft = WordAssigner(three_blocks, soft_words=1)
    assert soft.weighted and soft.n_words_per_frame == 3
    words, weights = soft.assign(x.astype(np.float64))
    expected_words, expected_weights = three_blocks.transform_soft(x, 1)
    np.testing.assert_array_equal(words, expected_words)
    np.testing.assert_array_equal(weights, expected_weights)
    counts = soft.counts(x.astype(np.float64))
    np.testing.assert_array_equal(counts, np.bincount(expected_words.ravel(), weights=expected_weights.ravel(),
                                                      minlength=three_blocks.n_words))


def test_assigner_of_one_plain_vocabulary_gives_one_hard_word_per_frame() -> None:
    x = _frames(60, seed=7)
    vocab = Vocabulary(n_words=8, n_init=1).fit(x)
    vset = VocabularySet([vocab], [Block("all", tuple(range(7)))], 7)
    hard = WordAssigner(vset, soft_words=1)
    assert not hard.weighted and hard.n_words_per_frame == 1
    words, weights = hard.assign(x.astype(np.float64))
    assert weights is None and words.shape == (60, 1) and words.dtype == np.int32
    np.testing.assert_array_equal(words[:, 0], vocab.transform(x))
    np.testing.assert_array_equal(hard.counts(x.astype(np.float64)), np.bincount(vocab.transform(x), minlength=8))
    soft = WordAssigner(vset, soft_words=3, soft_width=1.0)
    assert soft.weighted and soft.n_words_per_frame == 3
    np.testing.assert_array_equal(soft.assign(x.astype(np.float64))[1], vocab.transform_soft(x, 3, 1.0)[1])


def test_fused_kernel_of_one_block_picks_the_words_of_its_vocabulary() -> None:
    x = _frames(90, seed=8)
    vocab = Vocabulary(n_words=10, n_init=1).fit(x)
    fused = FusedKernel([vocab.kernel], [tuple(range(7))], [1.0], 7)
    np.testing.assert_array_equal(fused.nearest(x.astype(np.float64))[:, 0], vocab.transform(x))
    np.testing.assert_array_equal(fused.soft(x.astype(np.float64), 3, 1.5)[0], vocab.transform_soft(x, 3)[0])


@pytest.mark.parametrize("soft_words", [1, 3])
def test_a_row_gets_the_same_words_alone_with_a_clip_or_in_a_batch(three_blocks: VocabularySet,
                                                                  soft_words: int) -> None:
    # BLAS rounds a lone row (gemv) differently from the rows of a matrix (gemm) in the last
    # bit; the kernels must not let that reach the words: live frames come one by one, the
    # build a clip at a time, a batched service several streams at once.
    x = _frames(64, seed=9).astype(np.float64)
    assigner = WordAssigner(three_blocks, soft_words=soft_words)
    whole_words, whole_weights = assigner.assign(x)
    sizes = [1, 1, 2, 7, 1, 20, 1, 31]
    parts = np.split(x, np.cumsum(sizes)[:-1])
    batched = assigner.assign_many(parts)
    assert [w.shape[0] for w, _ in batched] == sizes
    for part, (words, weights) in zip(parts, batched):
        alone_words, alone_weights = assigner.assign(part)
        np.testing.assert_array_equal(words, alone_words)
        np.testing.assert_array_equal(weights, alone_weights)
    np.testing.assert_array_equal(np.concatenate([w for w, _ in batched]), whole_words)
    np.testing.assert_array_equal(np.concatenate([q for _, q in batched]), whole_weights)
    for i in range(x.shape[0]):  # every row alone, bit for bit the scores of the matrix's row
        np.testing.assert_array_equal(three_blocks.kernel.scores(x[i:i + 1])[0], three_blocks.kernel.scores(x)[i])
    assert assigner.assign_many([]) == []
    empty_words, _ = assigner.assign_many([x[:0], x[:3]])[0]
    assert empty_words.shape == (0, assigner.n_words_per_frame)


def test_blocks_of_equal_size_searched_together_give_each_vocabulary_s_words() -> None:
    # The default library has two 200-word blocks side by side: they are searched as one
    # (n, 2, 200) array; each must still get exactly its own vocabulary's words and weights.
    blocks = [Block("all", tuple(range(7))), Block("first", (0, 1, 2, 3), 0.5), Block("last", (4, 5, 6), 2.0)]
    vset = fit_vocabulary_set(_frames(seed=4), blocks, [8, 8, 5], seed=1)
    x = _frames(70, seed=10).astype(np.float64)
    words, weights = vset.kernel.soft(x, 3, 1.5)
    for b, (vocab, block) in enumerate(zip(vset.vocabularies, vset.blocks)):
        w_b, q_b = vocab.transform_soft(x[:, list(block.columns)], 3, 1.5)
        np.testing.assert_array_equal(words[:, 3 * b:3 * b + 3], w_b + int(vset.offsets_[b]))
        np.testing.assert_allclose(weights[:, 3 * b:3 * b + 3], q_b * block.weight, rtol=1e-6)
