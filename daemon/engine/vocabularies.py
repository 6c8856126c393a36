"""Several motion-word vocabularies over column groups of the same frames, read as one.

One k-means vocabulary over all 41 feature columns must trade the limbs against root motion
with a single column weight: heavy root weights tell walk from walk-left (bandai1) but merge
a dribble walk with a plain walk (cmu-cc). :class:`VocabularySet` keeps the full vocabulary
and adds independent ones over column groups (the 38 limb columns, the 3 root-motion
columns), each fitted on its own columns. A frame then yields words from every vocabulary,
their ids offset into one id space of ``n_words = sum`` words and their weights multiplied
by the group's ``weight``, so the index, the live window and the scorer see one vocabulary
whose documents count every group (Zhang 2008 names multiple vocabularies as future work).
Each :class:`~motionwords.daemon.engine.vocabulary.Vocabulary` does its own scaling and
k-means; storing the set lives in ``store.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.assign import FusedKernel, as_features, check_soft, checked_features
from motionwords.daemon.engine.kmeans import DEFAULT_MAX_ITER
from motionwords.daemon.engine.vocabulary import Vocabulary

__all__ = ["Block", "VocabularySet", "fit_vocabulary_set"]


@dataclass(frozen=True)
class Block:
    """One vocabulary's place in a set: the feature columns it reads and its word weight.

    Parameters
    ----------
    name : str
        Short name for reports and the index manifest (e.g. ``"all"``, ``"limbs"``).
    columns : tuple of int
        Feature columns the vocabulary is fitted on, ascending, without repeats.
    weight : float
        Multiplies the weights of this vocabulary's words in every frame, finite and > 0.
    """

    name: str
    columns: tuple[int, ...]
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a block needs a non-empty name; got {self.name!r}")
        cols = tuple(self.columns)
        if (not cols or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) for c in cols)
                or min(cols) < 0 or any(b <= a for a, b in zip(cols, cols[1:]))):
            raise ValueError(f"block {self.name!r}: columns must be ascending distinct ints >= 0; got {cols!r}")
        object.__setattr__(self, "columns", tuple(int(c) for c in cols))
        w = self.weight
        if isinstance(w, bool) or not isinstance(w, (int, float, np.floating)) or not math.isfinite(w) or w <= 0:
            raise ValueError(f"block {self.name!r}: weight must be finite and > 0; got {w!r}")


class VocabularySet:
    """Fitted vocabularies over column groups, mapping frames to words of one id space.

    Word ``k`` of vocabulary ``b`` has id ``offsets_[b] + k``. :meth:`transform_soft`
    returns, per frame, the ``n_nearest`` words of every vocabulary side by side (block
    ``b`` in columns ``b * n_nearest .. (b + 1) * n_nearest - 1``), weighted by
    ``Vocabulary.transform_soft`` times the block's ``weight``. A set of one block over
    every column with weight 1 maps frames exactly as its vocabulary does.

    Parameters
    ----------
    vocabularies : sequence of fitted Vocabulary
        Vocabulary ``b`` was fitted on ``blocks[b].columns``.
    blocks : sequence of Block
        Same length; every column below ``n_features``.
    n_features : int
        Width of the frames the set maps.

    Attributes
    ----------
    offsets_ : int64 (n_blocks + 1,)
        First word id of each block, then ``n_words``.
    kernel : FusedKernel
        Every block's nearest-word search in one matrix product (``assign.py``), which
        :meth:`transform` and :meth:`transform_soft` call after validating.

    Raises
    ------
    ValueError
        On a vocabulary not fitted or of another width than its block, or a column out of range.
    """

    def __init__(self, vocabularies: Sequence[Vocabulary], blocks: Sequence[Block], n_features: int) -> None:
        vocabularies, blocks = tuple(vocabularies), tuple(blocks)
        if not vocabularies or len(vocabularies) != len(blocks):
            raise ValueError(f"need one block per vocabulary, at least one; got {len(vocabularies)} "
                             f"vocabularies and {len(blocks)} blocks")
        if isinstance(n_features, bool) or not isinstance(n_features, (int, np.integer)) or n_features < 1:
            raise ValueError(f"n_features must be an int >= 1; got {n_features!r}")
        for vocab, block in zip(vocabularies, blocks):
            if not vocab.is_fitted:
                raise ValueError(f"vocabulary of block {block.name!r} is not fitted")
            if block.columns[-1] >= n_features:
                raise ValueError(f"block {block.name!r} reads column {block.columns[-1]}; frames have {n_features}")
            if vocab.n_features_in_ != len(block.columns):
                raise ValueError(f"vocabulary of block {block.name!r} has {vocab.n_features_in_} features; "
                                 f"the block lists {len(block.columns)} columns")
        self.vocabularies = vocabularies
        self.blocks = blocks
        self.n_features_in_ = int(n_features)
        self.offsets_ = np.concatenate(([0], np.cumsum([v.n_words for v in vocabularies]))).astype(np.int64)
        self.n_words = int(self.offsets_[-1])
        # Every block's nearest-word search in one matrix product (assign.py).
        self.kernel = FusedKernel([v.kernel for v in vocabularies], [b.columns for b in blocks],
                                  [b.weight for b in blocks], self.n_features_in_)

    @property
    def n_blocks(self) -> int:
        """Number of vocabularies in the set."""
        return len(self.vocabularies)

    @property
    def is_fitted(self) -> bool:
        """Always True: a set is built from fitted vocabularies."""
        return True

    @property
    def is_plain(self) -> bool:
        """True for one block with weight 1: hard words are then one word per frame."""
        return self.n_blocks == 1 and self.blocks[0].weight == 1.0

    def uses_weighted_words(self, soft_words: int) -> bool:
        """The one rule for how frames count, in the index, a query and the live window alike.

        True (``soft_words > 1`` or a set that is not :attr:`is_plain`): each frame counts the
        ``soft_words`` nearest words of every block, weighted (:meth:`transform_soft`).
        False: one hard word per frame, ``vocabularies[0].transform``'s.
        """
        return soft_words > 1 or not self.is_plain

    def transform(self, features: ArrayLike) -> NDArray[np.int32]:
        """Nearest word of every block for each frame: int32 (n_frames, n_blocks), offset ids.

        Each block's words weigh ``blocks[b].weight`` (see :meth:`transform_soft` with 1 word).
        """
        return self.kernel.nearest(self._check(features))

    def transform_soft(
        self, features: ArrayLike, n_nearest: int = 3, width: float = 1.5
    ) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
        """Soft words of every block side by side (see the class doc).

        Parameters
        ----------
        features : float (n_frames, n_features)
            Finite.
        n_nearest : int
            Words per frame and block, ``1 <= n_nearest <=`` the smallest block's ``n_words``.
        width : float
            Softness, finite and > 0 (``Vocabulary.transform_soft``).

        Returns
        -------
        words : int32 (n_frames, n_blocks * n_nearest)
        weights : float32 (n_frames, n_blocks * n_nearest)
            Block ``b``'s weights sum to ``blocks[b].weight`` in every frame.
        """
        x = self._check(features)
        smallest = min(v.n_words for v in self.vocabularies)
        check_soft(n_nearest, width, smallest, "the smallest vocabulary's n_words")
        return self.kernel.soft(x, int(n_nearest), float(width))

    def _check(self, features: ArrayLike) -> NDArray[np.number]:
        # Validated, not converted: the kernels take any real dtype (one copy to float64 there).
        x = checked_features(features, "features", allow_empty=True)
        if x.shape[1] != self.n_features_in_:
            raise ValueError(f"features have {x.shape[1]} columns; this vocabulary set maps {self.n_features_in_}")
        return x

    def __repr__(self) -> str:
        parts = ", ".join(f"{b.name}: {v.n_words} words x {b.weight:g}" for b, v in zip(self.blocks, self.vocabularies))
        return f"VocabularySet({parts})"


def fit_vocabulary_set(
    features: ArrayLike,
    blocks: Sequence[Block],
    n_words: Sequence[int],
    *,
    column_weights: Sequence[ArrayLike | None] | None = None,
    scaling: str = "zscore",
    seed: int = 0,
    max_fit_frames: int = 100_000,
    n_init: int = 3,
    init_frames: int = 0,
    max_iter: int = DEFAULT_MAX_ITER,
    fit_all: Callable[[list[Vocabulary], list[NDArray[np.float64]]], list[Vocabulary]] | None = None,
) -> VocabularySet:
    """Fit one :class:`Vocabulary` per block on its columns of ``features``.

    Parameters
    ----------
    features : float (n_frames, n_features)
        Training frames, finite.
    blocks : sequence of Block
    n_words : sequence of int
        Words of each block's vocabulary.
    column_weights : sequence of (float array or None) or None
        Per block, ``Vocabulary(weights=)`` over the block's columns (length
        ``len(block.columns)``); ``None`` weighs every column 1.
    scaling, seed, max_fit_frames, n_init, init_frames, max_iter
        As :class:`Vocabulary`; every block uses the same ones.
    fit_all : callable or None
        ``fit_all(vocabularies, arrays)`` fits each unfitted vocabulary on its block's
        columns and returns them in order (the build passes ``daemon/vocabulary_threads.py``'s,
        which fits them side by side); None fits them one after the other here.

    Returns
    -------
    VocabularySet
    """
    x = as_features(features, "features")
    blocks = tuple(blocks)
    if len(n_words) != len(blocks):
        raise ValueError(f"{len(n_words)} word counts for {len(blocks)} blocks")
    weights = [None] * len(blocks) if column_weights is None else list(column_weights)
    if len(weights) != len(blocks):
        raise ValueError(f"{len(weights)} column weight arrays for {len(blocks)} blocks")
    for block in blocks:
        if block.columns[-1] >= x.shape[1]:
            raise ValueError(f"block {block.name!r} reads column {block.columns[-1]}; features have {x.shape[1]}")
    unfitted = [Vocabulary(n_words=k, scaling=scaling, seed=seed, max_fit_frames=max_fit_frames, n_init=n_init,
                           weights=w, init_frames=init_frames, max_iter=max_iter) for k, w in zip(n_words, weights)]
    columns = [x if len(b.columns) == x.shape[1] else x[:, list(b.columns)] for b in blocks]
    vocabularies = ([v.fit(c) for v, c in zip(unfitted, columns)] if fit_all is None
                    else fit_all(unfitted, columns))
    return VocabularySet(vocabularies, blocks, x.shape[1])
