"""The build's fit: library clips -> vocabularies -> every clip's words -> the index.

``build.py`` finds, parses and checks the clips, then calls :func:`fit_library` here, which
runs three stages, each a public function so that the build bench can time it:

1. :func:`fit_vocabulary`: the k-means vocabularies of :func:`vocabulary_blocks`, fitted side
   by side on the cores (``daemon/vocabulary_threads.py``; ``build.n_jobs``, 1 = one after the other),
   or with ``MiniBatchKMeans`` clip by clip above ``build.minibatch_above_frames``; or read
   back from the vocabulary cache when the clips' rows and the settings are those of an earlier
   build (``daemon/vocabulary_cache.py``; ``motionwords build`` without ``--no-cache``);
2. :func:`clip_words`: every clip's words, hard or soft (``VocabularySet.uses_weighted_words``),
   clip by clip in threads (a clip's words do not depend on the other rows of a call:
   ``engine/assign.py``), BLAS on one thread each;
3. ``MotionIndex.fit`` over those words and the clips' documents.

Every stage gives the same result whatever the number of threads. Nothing here opens a socket.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from motionwords.daemon import build_index_cache, vocabulary_cache
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.features import N_FEATURES, N_POSE_FEATURES, column_weights
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.vocabularies import Block, VocabularySet, fit_vocabulary_set
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.daemon.vocabulary_cache import cached_fit
from motionwords.daemon.vocabulary_threads import default_fit_workers, fit_vocabularies
from motionwords.protocol.errors import MotionwordsError

if TYPE_CHECKING:
    from motionwords.daemon.build import ClipData

__all__ = ["vocabulary_blocks", "fit_vocabulary", "clip_words", "fit_library", "fit_library_cached", "word_counts"]

#: Clip words: per clip, int32 (n_frames, m) word ids and float32 weights (None for hard words).
ClipWords = list[tuple[np.ndarray, np.ndarray | None]]


def vocabulary_blocks(config: BuildConfig) -> tuple[list[Block], list[int], list[np.ndarray]]:
    """The vocabularies a build fits: blocks, word counts and column weights.

    Always the full vocabulary over all 41 columns (``n_words``, root columns weighted
    ``root_weight``, block weight 1); then, unless their word count is 0, one over the 38
    limb columns (pose and velocity, ``limb_words``, weight ``limb_vocab_weight``) and one
    over the 3 root-motion columns (``root_words``, weight ``root_vocab_weight``).
    """
    n_limb = 2 * N_POSE_FEATURES
    blocks = [Block("all", tuple(range(N_FEATURES)), 1.0)]
    n_words, weights = [config.n_words], [column_weights(config.root_weight)]
    if config.limb_words:
        blocks.append(Block("limbs", tuple(range(n_limb)), config.limb_vocab_weight))
        n_words.append(config.limb_words)
        weights.append(np.ones(n_limb))
    if config.root_words:
        blocks.append(Block("root", tuple(range(n_limb, N_FEATURES)), config.root_vocab_weight))
        n_words.append(config.root_words)
        weights.append(np.ones(N_FEATURES - n_limb))
    return blocks, n_words, weights


def fit_vocabulary(clips: Sequence[ClipData], config: BuildConfig) -> VocabularySet:
    """The vocabularies of :func:`vocabulary_blocks`, fitted on every clip's frames (stage 1)."""
    blocks, n_words, weights = vocabulary_blocks(config)
    if sum(c.features.shape[0] for c in clips) > config.minibatch_above_frames:
        # Archive scale: MiniBatchKMeans fed clip by clip, no stacked copy of every frame.
        from motionwords.daemon.engine.vocabulary_fit import fit_vocabulary_streaming

        return fit_vocabulary_streaming(lambda: (c.features for c in clips), blocks, n_words,
                                        column_weights=weights, scaling=config.scaling, seed=config.seed)
    def side_by_side(vocabularies: list[Vocabulary], arrays: list[np.ndarray]) -> list[Vocabulary]:
        return fit_vocabularies(vocabularies, arrays, config.n_jobs)

    return fit_vocabulary_set(np.concatenate([c.features for c in clips]), blocks, n_words, column_weights=weights,
                              scaling=config.scaling, seed=config.seed, max_fit_frames=config.max_fit_frames,
                              n_init=config.kmeans_n_init, init_frames=config.kmeans_init_frames,
                              max_iter=config.kmeans_max_iter, fit_all=side_by_side)


def clip_words(vocabulary: VocabularySet, clips: Sequence[ClipData], config: BuildConfig) -> ClipWords:
    """Every clip's words as the index counts them (stage 2), clip by clip on ``build.n_jobs`` threads.

    Weighted words (``uses_weighted_words``): ``transform_soft``'s words and weights; else
    the full vocabulary's hard word, (n_frames, 1), and None. The clips are cut into one
    contiguous run per thread, of about as many frames each.
    """
    weighted = vocabulary.uses_weighted_words(config.soft_words)

    def words_of(run: Sequence[ClipData]) -> ClipWords:
        if weighted:
            return [vocabulary.transform_soft(c.features, config.soft_words, config.soft_width) for c in run]
        return [(vocabulary.vocabularies[0].transform(c.features).reshape(-1, 1), None) for c in run]

    workers = min(config.n_jobs or default_fit_workers(), len(clips))
    if workers <= 1:
        return words_of(clips)
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # (a scikit-learn dependency)

    ends = np.cumsum([c.features.shape[0] for c in clips])
    cuts = [0, *np.searchsorted(ends, ends[-1] * np.arange(1, workers) / workers).tolist(), len(clips)]
    runs = [clips[a:b] for a, b in zip(cuts, cuts[1:]) if b > a]
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(len(runs)) as pool:
        return [w for part in pool.map(words_of, runs) for w in part]


def fit_library(clips: list[ClipData], config: BuildConfig, *,
                vocabulary_cache: str | os.PathLike[str] | None = None, stats: dict[str, Any] | None = None,
                vocabulary_key: str = "") -> tuple[VocabularySet, MotionIndex, list[np.ndarray]]:
    """Fit the vocabularies on all clips' frames and the index on their words.

    The vocabularies are :func:`vocabulary_blocks`'s; how a frame counts (one hard word, or
    every block's ``soft_words`` nearest words, weighted) is
    ``VocabularySet.uses_weighted_words``'s rule. ``vocabulary_cache``: a folder of
    ``daemon/vocabulary_cache.py`` entries, read instead of fitting when the clips' rows and
    the settings match (None: always fit), ``vocabulary_key`` its key when known. ``stats``,
    when given, receives the seconds of each stage (``vocabulary``, ``words``, ``index``) and
    ``cached`` (the stages read from a cache: ``["vocabulary"]`` or ``[]``).

    Returns
    -------
    vocabulary, index, clip_words
        ``clip_words[i]`` is int32 (n_frames_i,), clip i's nearest words of the full
        vocabulary as the index counted them (with weighted words: their first column).
    """
    if not clips:
        raise MotionwordsError("no usable clips to build an index from")
    t0 = time.perf_counter()
    vocabulary, hit = cached_fit(vocabulary_cache, [c.features for c in clips], config,
                                 vocabulary_blocks(config)[0], lambda: fit_vocabulary(clips, config), vocabulary_key)
    t1 = time.perf_counter()
    documents = make_documents([c.features.shape[0] for c in clips], config.rate_hz,
                               config.segment_window_s, config.segment_hop_s)
    index = MotionIndex(stop_share=config.stop_share, tf=config.doc_tf)
    words = clip_words(vocabulary, clips, config)
    t2 = time.perf_counter()
    # Weighted: column 0 is the full vocabulary's nearest word, so no second pass over the frames.
    hard = [np.ascontiguousarray(w[:, 0]) for w, _ in words]
    if vocabulary.uses_weighted_words(config.soft_words):
        index.fit([w for w, _ in words], vocabulary.n_words, documents, config.rate_hz,
                  clip_weights=[cast(np.ndarray, q) for _, q in words])  # weighted: never None
    else:
        index.fit(hard, config.n_words, documents, config.rate_hz)
    if stats is not None:
        stats.update(vocabulary=t1 - t0, words=t2 - t1, index=time.perf_counter() - t2,
                     cached=["vocabulary"] if hit else [])
    return vocabulary, index, hard


def fit_library_cached(clips: list[ClipData], config: BuildConfig, cache: str | os.PathLike[str] | None,
                       stats: dict[str, Any]) -> tuple[VocabularySet, MotionIndex]:
    """:func:`fit_library`'s vocabularies and index, read from the build cache folder ``cache`` when they are there.

    The build's fit: with the vocabulary cache's entry (``vocabulary_cache.py``) and the index
    cache's (``build_index_cache.py``: the same rows, every setting, the engine's code) no
    clip's words are computed; with the vocabularies alone, the words and the index are, and
    stored; else everything is fitted. ``cache`` None fits everything and stores nothing.
    ``stats`` as :func:`fit_library`'s (``cached`` may also name ``"index"``).
    """
    if cache is None:
        vocabulary, index, _ = fit_library(clips, config, stats=stats)
        return vocabulary, index
    t0 = time.perf_counter()
    features = [c.features for c in clips]
    blocks = vocabulary_blocks(config)[0]
    key = vocabulary_cache.vocabulary_key(features, config, len(blocks))
    found = vocabulary_cache.read_vocabularies(cache, key, blocks)
    if found is not None:
        t1 = time.perf_counter()
        cached_index = build_index_cache.read_index(cache, build_index_cache.index_key(key, config), config)
        if cached_index is not None:
            stats.update(vocabulary=t1 - t0, words=0.0, index=time.perf_counter() - t1, cached=["vocabulary", "index"])
            return found, cached_index
    vocabulary, index, _ = fit_library(clips, config, vocabulary_cache=cache, stats=stats, vocabulary_key=key)
    build_index_cache.write_index(cache, build_index_cache.index_key(key, config), index)
    return vocabulary, index


def word_counts(vocabulary: VocabularySet, features: np.ndarray, config: BuildConfig) -> np.ndarray:
    """A clip's word histogram, float64 (n_words,), assigned as the build did (hard or soft).

    Score it with ``index.score_counts`` (then ``index.hits_from_scores``), as every query does.
    """
    if vocabulary.uses_weighted_words(config.soft_words):
        words, weights = vocabulary.transform_soft(features, config.soft_words, config.soft_width)
        return np.bincount(words.ravel(), weights=weights.ravel(), minlength=vocabulary.n_words)
    return np.bincount(vocabulary.transform(features).ravel(), minlength=vocabulary.n_words).astype(np.float64)
