"""The build's fit stage and per-file task (issue 14, build speed): the k-means knobs reach every
vocabulary, the words handed back are the ones the index counted, the distinct-frame check
agrees with ``np.unique``, the parse cache writes without ``fsync`` and each file's parse and
feature seconds are summed into the build summary."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon import build, parse_cache, parse_files
from motionwords.daemon.config import BuildConfig, load_config
from motionwords.daemon.engine.features import N_FEATURES
from motionwords.daemon.engine.kmeans import distinct_rows as _distinct_rows
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import ConfigError


@dataclass
class _Clip:
    """The part of ``build.ClipData`` that ``fit_library`` reads."""

    features: np.ndarray


def _clips(n_clips: int = 5, n_frames: int = 80, seed: int = 0) -> list[_Clip]:
    rng = np.random.default_rng(seed)
    return [_Clip(rng.normal(size=(n_frames, N_FEATURES)).astype(np.float32)) for _ in range(n_clips)]


SMALL = {"n_words": 12, "limb_words": 10, "root_words": 4}


# --------------------------------------------------------------------------- distinct frames

@pytest.mark.parametrize("seed", range(6))
def test_distinct_rows_is_exact_below_the_bound_and_a_bound_above(seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(int(rng.integers(3, 40)), 5))
    z = base[rng.integers(0, len(base), size=200)]  # repeats of a few rows
    z[rng.random(z.shape) < 0.1] *= -0.0  # some -0.0, which np.unique counts as 0.0
    exact = np.unique(z, axis=0).shape[0]
    assert _distinct_rows(z, exact + 1) == exact  # below the bound: the exact count
    assert _distinct_rows(z, exact) >= exact  # at the bound: enough, whatever the number
    assert _distinct_rows(z, 1) >= 1


def test_too_few_distinct_frames_still_refused_with_the_exact_count() -> None:
    x = np.repeat(np.arange(4, dtype=np.float64)[:, None], 25, axis=0) * np.ones((1, 3))
    with pytest.raises(ValueError, match="the 100 frames clustered hold only 4 distinct ones"):
        Vocabulary(n_words=5, scaling="raw").fit(x)


# --------------------------------------------------------------------------- k-means knobs

def test_kmeans_n_init_reaches_every_vocabulary_and_defaults_to_three() -> None:
    assert BuildConfig().kmeans_n_init == 3 and load_config(None, {}).build.kmeans_n_init == 3
    clips = _clips()
    for n_init in (1, 2):
        vocabulary, _, _ = build.fit_library(clips, BuildConfig(kmeans_n_init=n_init, **SMALL))
        assert [v.n_init for v in vocabulary.vocabularies] == [n_init] * 3


@pytest.mark.parametrize("bad", [0, 101, 1.5, True])
def test_kmeans_n_init_is_range_checked(bad: object) -> None:
    with pytest.raises(ConfigError, match="build.kmeans_n_init"):
        load_config(None, {"build.kmeans_n_init": bad})


def test_fewer_restarts_on_a_sample_fit_other_centroids_of_the_same_space() -> None:
    clips = _clips(n_frames=200)
    full, _, _ = build.fit_library(clips, BuildConfig(kmeans_n_init=3, kmeans_init_frames=0, kmeans_max_iter=300,
                                                      **SMALL))
    fast, _, _ = build.fit_library(clips, BuildConfig(max_fit_frames=300, kmeans_n_init=1, **SMALL))
    for a, b in zip(full.vocabularies, fast.vocabularies):
        # The scaling statistics use every frame in both; only the clustered sample differs.
        np.testing.assert_array_equal(a.shift_, b.shift_)
        np.testing.assert_array_equal(a.scale_, b.scale_)
        assert a.centroids_.shape == b.centroids_.shape and not np.array_equal(a.centroids_, b.centroids_)


# --------------------------------------------------------------------------- words handed back

def test_clip_words_are_the_full_vocabularys_nearest_words_in_both_modes() -> None:
    clips = _clips()
    for config in (BuildConfig(**SMALL), BuildConfig(n_words=12, limb_words=0, root_words=0, soft_words=1)):
        vocabulary, index, clip_words = build.fit_library(clips, config)
        assert vocabulary.uses_weighted_words(config.soft_words) == (config.soft_words > 1)
        full = vocabulary.vocabularies[0]
        for clip, words in zip(clips, clip_words):
            assert words.dtype == np.int32 and words.flags.c_contiguous
            np.testing.assert_array_equal(words, full.transform(clip.features))


def test_weighted_words_rule() -> None:
    clips = _clips()
    plain, _, _ = build.fit_library(clips, BuildConfig(n_words=12, limb_words=0, root_words=0, soft_words=1))
    assert not plain.uses_weighted_words(1) and plain.uses_weighted_words(2)
    multi, _, _ = build.fit_library(clips, BuildConfig(soft_words=1, **SMALL))
    assert multi.uses_weighted_words(1)


# --------------------------------------------------------------------------- per-file task

def test_parse_cache_writes_atomically_without_fsync(tmp_path: Path, monkeypatch) -> None:
    def no_fsync(fd: int) -> None:
        raise AssertionError("the parse cache must not fsync")

    monkeypatch.setattr(os, "fsync", no_fsync)
    arrays = {"positions": np.zeros((3, 15, 3), np.float32), "frame_time_s": np.float64(1 / 30),
              "rig": np.str_("cmu"), "up": np.str_("y"), "n_source_frames": np.int64(3)}
    entry = tmp_path / "c" / "e.npz"
    assert parse_cache.write_entry(entry, arrays)
    assert [p.name for p in entry.parent.iterdir()] == ["e.npz"]  # no temporary file left
    np.testing.assert_array_equal(parse_cache.read_entry(entry)["positions"], arrays["positions"])


def test_worker_seconds_are_summed_over_the_files(tmp_path: Path) -> None:
    synth.write_library(tmp_path / "lib", [synth.ClipSpec(a, duration_s=2.0, seed=i)
                                           for i, a in enumerate(("walk", "wave", "squat"))])
    config = load_config(None, {"build.n_jobs": 1, "build.cache_dir": str(tmp_path / "cache")}).build
    files = sorted(str(p) for p in (tmp_path / "lib").glob("*.bvh"))
    results = parse_files.featurise_batch(files, config, str(tmp_path / "cache"))
    assert all(set(r["seconds"]) == {"parse", "features"} and min(r["seconds"].values()) >= 0 for r in results)
    summary = build.BuildSummary()
    clips, failures = build.load_clips(files, config, progress=None, summary=summary)
    assert len(clips) == 3 and not failures and summary.n_cached == 3
    assert set(summary.worker_seconds) == {"parse", "features"}
    assert all(s > 0 for s in summary.worker_seconds.values())
