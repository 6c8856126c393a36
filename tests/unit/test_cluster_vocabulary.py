"""Archive-scale vocabulary (``vocabulary_fit.fit_vocabulary_streaming``) and the switch in ``fit_library``.

Beyond ``build.minibatch_above_frames`` the vocabularies come from MiniBatchKMeans fed one
chunk at a time; below it (today's libraries) the in-memory k-means runs exactly as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from motionwords.daemon import build
from motionwords.daemon.config import load_config
from motionwords.daemon.engine import vocabulary_fit
from motionwords.daemon.engine.features import N_FEATURES
from motionwords.daemon.engine.vocabularies import Block


def _blobs(n_per: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Four tight, far-apart blobs in 3-D; returns the points and each one's blob."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], dtype=np.float64)
    which = np.repeat(np.arange(4), n_per)
    return centres[which] + rng.normal(scale=0.1, size=(which.size, 3)), which


def test_streaming_statistics_match_the_whole_set_and_blobs_are_found():
    x, which = _blobs(500)
    order = np.random.default_rng(1).permutation(len(x))
    x, which = x[order], which[order]
    chunks = np.array_split(x, 7)
    weights = np.array([1.0, 2.0, 0.5])
    vocab = vocabulary_fit.fit_vocabulary_streaming(lambda: iter(chunks), [Block("all", (0, 1, 2))], [4],
                                             column_weights=[weights], seed=0, batch_frames=256)
    (v,) = vocab.vocabularies
    np.testing.assert_allclose(v.shift_, x.mean(axis=0).astype(np.float32), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v.scale_, (x.std(axis=0) / weights).astype(np.float32), rtol=1e-5)
    words = v.transform(x)
    # Every blob is one word, and no two blobs share one.
    assert sorted({int(words[which == b][0]) for b in range(4)}) == sorted(set(words.tolist()))
    assert all(len(set(words[which == b].tolist())) == 1 for b in range(4))
    assert len(set(words.tolist())) == 4


def test_streaming_needs_frames():
    from motionwords.protocol.errors import MotionwordsError

    with pytest.raises(MotionwordsError, match="no frames"):
        vocabulary_fit.fit_vocabulary_streaming(lambda: iter([]), [Block("all", (0,))], [2], column_weights=[None])


@dataclass
class _Clip:
    features: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])


def _clips(n_clips: int = 6, n_frames: int = 90) -> list[_Clip]:
    rng = np.random.default_rng(3)
    return [_Clip(rng.normal(size=(n_frames, N_FEATURES)).astype(np.float32)) for _ in range(n_clips)]


def test_fit_library_switches_to_minibatch_only_beyond_the_threshold(monkeypatch):
    clips = _clips()
    small = load_config(None, {"build.n_words": 16, "build.limb_words": 16, "build.root_words": 8}).build
    calls = []
    real = vocabulary_fit.fit_vocabulary_streaming
    monkeypatch.setattr(vocabulary_fit, "fit_vocabulary_streaming", lambda *a, **k: calls.append(1) or real(*a, **k))
    build.fit_library(clips, small)  # 540 frames, far below the default 5,000,000
    assert calls == []
    archive = load_config(None, {"build.n_words": 16, "build.limb_words": 16, "build.root_words": 8,
                                 "build.minibatch_above_frames": 500}).build
    vocabulary, index, clip_words = build.fit_library(clips, archive)
    assert calls == [1]
    assert vocabulary.n_words == 16 + 16 + 8 and index.n_clips_ == len(clips)
    assert all(w.shape == (90,) and 0 <= w.min() and w.max() < 16 for w in clip_words)
