"""The build's vocabularies fitted side by side in threads, and its words assigned in threads, are the same."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from motionwords.daemon import build_fit
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.features import N_FEATURES
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.daemon.vocabulary_threads import fit_vocabularies


@dataclass
class _Clip:
    """The part of ``build.ClipData`` that ``build_fit`` reads."""

    features: np.ndarray


def _clips(n_clips: int = 8, seed: int = 0) -> list[_Clip]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=3.0, size=(30, N_FEATURES))
    return [_Clip((centres[rng.integers(0, 30, size=int(rng.integers(20, 80)))]
                   + rng.normal(size=(1, N_FEATURES))).astype(np.float32)) for _ in range(n_clips)]


def _state(v: Vocabulary) -> bytes:
    return v.shift_.tobytes() + v.scale_.tobytes() + v.centroids_.tobytes()


@pytest.mark.parametrize("seed", [0, 1])
def test_threads_fit_the_same_vocabularies_as_one_after_the_other(seed: int) -> None:
    rng = np.random.default_rng(seed)
    arrays = [rng.normal(size=(700, 9)), rng.normal(size=(500, 4)) * 3, rng.normal(size=(300, 2))]

    def unfitted() -> list[Vocabulary]:
        return [Vocabulary(n_words=k, seed=seed, n_init=2, max_fit_frames=600) for k in (12, 8, 4)]

    serial = [v.fit(x) for v, x in zip(unfitted(), arrays)]
    for workers in (2, 3):
        threaded = fit_vocabularies(unfitted(), arrays, workers)
        assert [_state(v) for v in threaded] == [_state(v) for v in serial]


def test_the_first_failing_fit_is_raised() -> None:
    rng = np.random.default_rng(0)
    good = rng.normal(size=(200, 3))
    flat = np.zeros((200, 3))  # one distinct frame: too few for any vocabulary of 4 words
    vocabularies = [Vocabulary(n_words=4), Vocabulary(n_words=4, scaling="raw"), Vocabulary(n_words=4)]
    with pytest.raises(ValueError, match="only 1 distinct"):
        fit_vocabularies(vocabularies, [good, flat, flat], 2)
    with pytest.raises(ValueError, match="2 arrays for 3 vocabularies"):
        fit_vocabularies(vocabularies, [good, good], 2)


@pytest.mark.parametrize("soft_words", [1, 3])
def test_fit_library_is_the_same_on_one_thread_and_two(soft_words: int) -> None:
    clips = _clips()
    runs = []
    for n_jobs in (1, 2):
        config = BuildConfig(n_words=10, limb_words=8, root_words=4, soft_words=soft_words, n_jobs=n_jobs)
        vocabulary, index, words = build_fit.fit_library(clips, config)  # type: ignore[arg-type]
        runs.append(([_state(v) for v in vocabulary.vocabularies], [w.tobytes() for w in words],
                     index.idf_.tobytes()))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("n_jobs", [2, 3, 5])
def test_clip_words_in_threads_keep_clip_order_and_words(n_jobs: int) -> None:
    clips = _clips(n_clips=5, seed=3)
    config = BuildConfig(n_words=10, limb_words=8, root_words=4, n_jobs=1)
    vocabulary = build_fit.fit_vocabulary(clips, config)  # type: ignore[arg-type]
    serial = build_fit.clip_words(vocabulary, clips, config)  # type: ignore[arg-type]
    threaded = build_fit.clip_words(vocabulary, clips, BuildConfig(n_words=10, limb_words=8, root_words=4,
                                                                    n_jobs=n_jobs))  # type: ignore[arg-type]
    assert len(threaded) == len(clips)
    for (w1, q1), (w2, q2), clip in zip(serial, threaded, clips):
        assert w1.shape[0] == clip.features.shape[0]
        assert w1.tobytes() == w2.tobytes() and q1 is not None and q2 is not None and q1.tobytes() == q2.tobytes()
