"""The build's vocabulary cache (``daemon/vocabulary_cache.py``, issue 14 cached builds).

A hit gives the bytes of a cold fit; a changed clip, setting or code misses; a damaged or
mismatching entry is refused, deleted and fitted again; ``--no-cache`` (``use_cache=False``)
neither reads nor writes one.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon import build, vocabulary_cache
from motionwords.daemon.build_fit import fit_vocabulary, vocabulary_blocks
from motionwords.daemon.config import BuildConfig, load_config
from motionwords.daemon.engine.features import N_FEATURES

SMALL = {"build.n_words": 8, "build.limb_words": 8, "build.root_words": 4, "build.n_jobs": 1}


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lib")
    synth.write_library(out, [synth.ClipSpec(a, duration_s=2.0, seed=i)
                              for i, a in enumerate(("walk", "wave", "kick"))])
    return out


def _config(cache: Path, **more: Any) -> BuildConfig:
    return load_config(None, {**SMALL, "build.cache_dir": str(cache), **more}).build


def _entries(cache: Path, kind: str = "") -> list[Path]:
    """The vocabulary entries (``<key>.json``), or the index cache's with ``kind=".index"``."""
    folder = cache / vocabulary_cache.FOLDER
    return sorted(p for p in folder.glob(f"*{kind}.json") if p.name.count(".") == 1 + bool(kind)
                  and p.name != "file-hashes.json")


def _build(lib: Path, out: Path, config: BuildConfig, **kw: Any) -> tuple[build.BuildSummary, bytes]:
    summary = build.build_index([lib], out, config, progress=None, **kw)
    return summary, (out / "arrays.npz").read_bytes()


def test_a_hit_gives_the_bytes_of_a_cold_fit(lib: Path, tmp_path: Path) -> None:
    config = _config(tmp_path / "cache")
    first, cold = _build(lib, tmp_path / "a", config)
    assert "vocabulary" not in first.cached_stages and len(_entries(tmp_path / "cache")) == 1
    second, hit = _build(lib, tmp_path / "b", config)
    assert second.cached_stages == ["vocabulary", "index"] and "vocabulary" in second.fit_seconds
    assert "cached" in second.report()
    assert hit == cold
    assert (tmp_path / "a" / "manifest.json").read_text() == (tmp_path / "b" / "manifest.json").read_text()
    # And the bytes of a build that never saw a cache.
    _, uncached = _build(lib, tmp_path / "c", _config(tmp_path / "other"), use_cache=False)
    assert uncached == cold and not (tmp_path / "other").exists()


def test_a_changed_setting_misses_and_an_index_only_setting_hits(lib: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    _build(lib, tmp_path / "a", _config(cache))
    changed, _ = _build(lib, tmp_path / "b", _config(cache, **{"build.n_words": 9}))
    assert "vocabulary" not in changed.cached_stages and len(_entries(cache)) == 2
    later, _ = _build(lib, tmp_path / "c", _config(cache, **{"build.kmeans_n_init": 2}))
    assert "vocabulary" not in later.cached_stages
    index_only, fitted = _build(lib, tmp_path / "d", _config(cache, **{"build.stop_share": 0.7}))
    assert index_only.cached_stages == ["vocabulary"]  # the index is fitted again, with the words
    again, cached = _build(lib, tmp_path / "e", _config(cache, **{"build.stop_share": 0.7}))
    assert again.cached_stages == ["vocabulary", "index"] and cached == fitted
    soft, _ = _build(lib, tmp_path / "f", _config(cache, **{"build.soft_words": 1}))
    assert soft.cached_stages == ["vocabulary"]


def test_a_changed_clip_misses(lib: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    other = tmp_path / "lib2"
    other.mkdir()
    for f in lib.glob("*.bvh"):
        (other / f.name).write_bytes(f.read_bytes())
    _build(other, tmp_path / "a", _config(cache))
    victim = sorted(other.glob("*.bvh"))[0]
    synth.write_library(tmp_path / "gen", [synth.ClipSpec("walk", duration_s=2.0, seed=99)])
    victim.write_bytes(next((tmp_path / "gen").glob("*.bvh")).read_bytes())
    summary, _ = _build(other, tmp_path / "b", _config(cache))
    assert summary.n_cached == 2 and "vocabulary" not in summary.cached_stages


def test_the_key_covers_rows_shapes_settings_and_every_other_setting() -> None:
    rng = np.random.default_rng(0)
    clips = [rng.normal(size=(50, N_FEATURES)).astype(np.float32) for _ in range(3)]
    config = BuildConfig(n_jobs=1)
    key = vocabulary_cache.vocabulary_key(clips, config, 3)
    assert vocabulary_cache.vocabulary_key([c.copy() for c in clips], config, 3) == key
    nudged = [c.copy() for c in clips]
    nudged[1][7, 3] = np.nextafter(nudged[1][7, 3], np.float32(np.inf))
    assert vocabulary_cache.vocabulary_key(nudged, config, 3) != key
    # The same rows cut into other clips are other inputs (MiniBatchKMeans is fed clip by clip).
    stacked = np.concatenate(clips)
    assert vocabulary_cache.vocabulary_key([stacked[:70], stacked[70:]], config, 3) != key
    for field in dataclasses.fields(config):
        if field.name in vocabulary_cache.NOT_VOCABULARY_SETTINGS:
            continue
        value = getattr(config, field.name)
        other = ({"x": "y"} if isinstance(value, dict) else not value if isinstance(value, bool)
                 else value + "x" if isinstance(value, str) else value + 1)
        changed = copy.copy(config)  # no validation: only the key is computed from it
        object.__setattr__(changed, field.name, other)
        assert vocabulary_cache.vocabulary_key(clips, changed, 3) != key, field.name


def _fitted(tmp_path: Path) -> tuple[Path, str, list[Any], Any, list[np.ndarray]]:
    rng = np.random.default_rng(1)
    clips = [rng.normal(size=(60, N_FEATURES)).astype(np.float32) for _ in range(4)]
    config = BuildConfig(n_words=6, limb_words=5, root_words=3, n_jobs=1)

    @dataclasses.dataclass
    class Clip:
        features: np.ndarray

    vocabulary = fit_vocabulary([Clip(c) for c in clips], config)
    key = vocabulary_cache.vocabulary_key(clips, config, 3)
    folder = tmp_path / "v"
    assert vocabulary_cache.write_vocabularies(folder, key, vocabulary)
    return folder, key, vocabulary_blocks(config)[0], vocabulary, clips


def _same(a: Any, b: Any) -> None:
    for va, vb in zip(a.vocabularies, b.vocabularies, strict=True):
        for name in ("shift_", "scale_", "centroids_"):
            assert getattr(va, name).tobytes() == getattr(vb, name).tobytes()
        assert (va.n_words, va.scaling, va.seed, va.max_fit_frames, va.n_init) == (
            vb.n_words, vb.scaling, vb.seed, vb.max_fit_frames, vb.n_init)


def test_an_entry_reads_back_as_fitted(tmp_path: Path) -> None:
    folder, key, blocks, vocabulary, clips = _fitted(tmp_path)
    back = vocabulary_cache.read_vocabularies(folder, key, blocks)
    assert back is not None
    _same(back, vocabulary)
    x = np.concatenate(clips)
    assert np.array_equal(back.transform_soft(x, 3, 1.5)[0], vocabulary.transform_soft(x, 3, 1.5)[0])


def _flip_npz_byte(folder: Path, key: str) -> None:
    path = folder / f"{key}.npz"
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x40
    path.write_bytes(bytes(data))


def _rewrite_meta(folder: Path, key: str, change: Any) -> None:
    path = folder / f"{key}.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def _nan_centroids(folder: Path, key: str) -> None:
    path = folder / f"{key}.npz"
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["centroids_1"][0, 0] = np.nan
    np.savez(path, **arrays)
    import hashlib

    _rewrite_meta(folder, key, lambda m: m.update(npz_sha256=hashlib.sha256(path.read_bytes()).hexdigest()))


DAMAGE = {
    "flipped byte": _flip_npz_byte,
    "truncated arrays": lambda f, k: (f / f"{k}.npz").write_bytes((f / f"{k}.npz").read_bytes()[:200]),
    "arrays missing": lambda f, k: (f / f"{k}.npz").unlink(),
    "metadata not JSON": lambda f, k: (f / f"{k}.json").write_text("{nope"),
    "other format": lambda f, k: _rewrite_meta(f, k, lambda m: m.update(format=99)),
    "other key": lambda f, k: _rewrite_meta(f, k, lambda m: m.update(key="0" * 64)),
    "other blocks": lambda f, k: _rewrite_meta(f, k, lambda m: m["blocks"][0].update(weight=2.0)),
    "other shape": lambda f, k: _rewrite_meta(f, k, lambda m: m["arrays"]["centroids_0"][1].__setitem__(0, 7)),
    "non-finite centroids": _nan_centroids,
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_entry_is_refused_logged_and_deleted(damage: str, tmp_path: Path,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    folder, key, blocks, _, _ = _fitted(tmp_path)
    DAMAGE[damage](folder, key)
    with caplog.at_level(logging.WARNING, logger=vocabulary_cache.__name__):
        assert vocabulary_cache.read_vocabularies(folder, key, blocks) is None
    assert "damaged or does not match" in caplog.text
    assert not list(folder.glob(f"{key}.*"))


@pytest.mark.parametrize("kind", ["", ".index"])
def test_a_build_over_a_damaged_entry_refits_the_same_bytes(kind: str, lib: Path, tmp_path: Path,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    config = _config(tmp_path / "cache")
    _, cold = _build(lib, tmp_path / "a", config)
    (entry,) = _entries(tmp_path / "cache", kind)
    _flip_npz_byte(entry.parent, entry.name[:-len(".json")])
    with caplog.at_level(logging.WARNING):
        summary, again = _build(lib, tmp_path / "b", config)
    assert "damaged or does not match" in caplog.text
    assert summary.cached_stages == ([] if not kind else ["vocabulary"]) and again == cold
    third, _ = _build(lib, tmp_path / "c", config)  # the refit was stored again
    assert third.cached_stages == ["vocabulary", "index"]


def test_old_entries_are_pruned(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder, key, _, vocabulary, _ = _fitted(tmp_path)
    monkeypatch.setattr(vocabulary_cache, "MAX_ENTRIES", 2)
    (folder / "file-hashes.json").write_text("{}")  # another file of the folder: never pruned
    os.utime(folder / "file-hashes.json", ns=(0, 0))
    os.utime(folder / f"{key}.json", ns=(1, 1))  # the oldest (a hit would have touched it)
    assert vocabulary_cache.write_vocabularies(folder, "a" * 64, vocabulary)
    os.utime(folder / f"{'a' * 64}.json", ns=(2, 2))
    assert vocabulary_cache.write_vocabularies(folder, "b" * 64, vocabulary)
    assert sorted(p.stem for p in folder.glob("*.json") if p.stem != "file-hashes") == ["a" * 64, "b" * 64]
    assert sorted(p.stem for p in folder.glob("*.npz")) == ["a" * 64, "b" * 64]
    assert (folder / "file-hashes.json").exists()


def test_an_unwritable_cache_never_fails_the_fit(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    folder, key, _, vocabulary, _ = _fitted(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with caplog.at_level(logging.WARNING, logger=vocabulary_cache.__name__):
        assert not vocabulary_cache.write_vocabularies(blocker / "v", key, vocabulary)
    assert "cannot write" in caplog.text
