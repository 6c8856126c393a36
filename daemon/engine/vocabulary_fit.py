"""Fitting a :class:`~motionwords.daemon.engine.vocabularies.VocabularySet` beyond one stacked array.

``vocabularies.fit_vocabulary_set`` fits every block's k-means on a sample of the stacked
frames; for archive-scale libraries (``build.minibatch_above_frames``) :func:`fit_vocabulary_streaming`
fits the same blocks with scikit-learn's ``MiniBatchKMeans`` over frames streamed in chunks,
holding one chunk and the centroids whatever the number of frames. Mapping frames to words
is ``vocabulary.py`` / ``vocabularies.py``'s; scikit-learn is imported lazily, so the live
daemon never loads it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.vocabularies import Block, VocabularySet
from motionwords.daemon.engine.vocabulary import MIN_STD, Vocabulary
from motionwords.protocol.errors import MotionwordsError

__all__ = ["fit_vocabulary_streaming"]


def fit_vocabulary_streaming(
    chunks: Callable[[], Iterable[np.ndarray]],
    blocks: Sequence[Block],
    n_words: Sequence[int],
    *,
    column_weights: Sequence[ArrayLike | None],
    scaling: str = "zscore",
    seed: int = 0,
    batch_frames: int = 8192,
) -> VocabularySet:
    """Fit a :class:`VocabularySet` with ``MiniBatchKMeans`` over frames streamed in chunks.

    Two passes over ``chunks()`` (a callable returning a fresh iterable of float arrays
    (n_frames_i, n_features), e.g. the clips' features as they come back from the workers):
    the first sums each column (float64) for the z-score statistics, the second feeds every
    block's ``MiniBatchKMeans.partial_fit`` in batches of ``batch_frames`` scaled frames. The
    memory held is one chunk and the centroids, whatever the number of frames; the result is
    an approximation of the k-means that ``fit_vocabulary_set`` fits on a sample, and
    depends on the chunk order (keep it fixed: it is the file order here).

    Raises
    ------
    MotionwordsError
        ``chunks()`` yields no frame.
    """
    from sklearn.cluster import MiniBatchKMeans

    mean, std = _column_stats(chunks())
    states = []
    for block, k, w in zip(blocks, n_words, column_weights):
        cols = list(block.columns)
        weights = np.ones(len(cols)) if w is None else np.asarray(w, dtype=np.float64)
        if scaling == "zscore":
            shift, scale = mean[cols], np.maximum(std[cols], MIN_STD) / weights
        else:
            shift, scale = np.zeros(len(cols)), 1.0 / weights
        states.append((cols, shift.astype(np.float32), scale.astype(np.float32),
                       MiniBatchKMeans(n_clusters=k, random_state=seed, batch_size=batch_frames, n_init=3)))

    def feed(x: NDArray[np.float64]) -> None:
        for cols, shift, scale, km in states:
            km.partial_fit((x[:, cols] - shift.astype(np.float64)) / scale.astype(np.float64))

    # partial_fit's first call seeds the centroids, so it must see at least k frames.
    for batch in _batches(chunks(), max(batch_frames, max(n_words))):
        feed(batch)
    vocabularies = [Vocabulary.from_arrays(shift, scale, km.cluster_centers_, scaling=scaling, seed=seed,
                                           weights=None if w is None else np.asarray(w))
                    for (_, shift, scale, km), w in zip(states, column_weights)]
    return VocabularySet(vocabularies, blocks, int(mean.shape[0]))


def _column_stats(chunks: Iterable[np.ndarray]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and standard deviation of every column over all chunks' frames (float64 sums)."""
    n = 0
    total = sq = None
    for x in chunks:
        x = np.asarray(x, dtype=np.float64)
        total = x.sum(axis=0) if total is None else total + x.sum(axis=0)
        sq = (x * x).sum(axis=0) if sq is None else sq + (x * x).sum(axis=0)
        n += x.shape[0]
    if total is None or sq is None or n == 0:
        raise MotionwordsError("no frames to fit a vocabulary on")
    mean = total / n
    return mean, np.sqrt(np.maximum(sq / n - mean * mean, 0.0))


def _batches(chunks: Iterable[np.ndarray], min_frames: int) -> Iterable[NDArray[np.float64]]:
    """The chunks' frames in order, stacked into batches of at least ``min_frames`` (the last: the rest)."""
    pending: list[NDArray[np.float64]] = []
    n_pending = 0
    for x in chunks:
        pending.append(np.asarray(x, dtype=np.float64))
        n_pending += pending[-1].shape[0]
        if n_pending >= min_frames:
            yield np.concatenate(pending)
            pending, n_pending = [], 0
    if pending:
        yield np.concatenate(pending)
