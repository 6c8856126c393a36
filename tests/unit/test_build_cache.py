"""The parse cache's feature rows: reused only when every setting and file agree, refused when damaged.

A parse cache entry holds a file's canonical positions and, since issue 14's build work, its
features and drawing poses with the settings they were computed with
(``parse_files.feature_settings``). These tests check that a rebuild reads them back bit for
bit, that a changed feature setting, feature code version or file recomputes them (from the
cached positions when only the settings changed), that settings which only shape the
vocabulary or index leave them cached, and that a damaged entry is refused, parsed again and
rewritten without failing the build.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon import build, parse_cache, parse_files
from motionwords.daemon.config import load_config

SMALL = {"build.n_words": 8, "build.limb_words": 8, "build.root_words": 4, "build.n_jobs": 1}


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lib")
    synth.write_library(out, [synth.ClipSpec(a, duration_s=2.0, seed=i) for i, a in enumerate(("walk", "wave"))])
    return out


def _config(cache: Path, **more: Any):
    return load_config(None, {**SMALL, "build.cache_dir": str(cache), **more}).build


def _load(files: list[Path], config) -> tuple[list[build.ClipData], build.BuildSummary]:
    summary = build.BuildSummary()
    clips, failures = build.load_clips(files, config, progress=None, summary=summary)
    assert not failures
    return clips, summary


def _files(lib: Path) -> list[Path]:
    return sorted(lib.glob("*.bvh"))


def _fresh(files: list[Path], config) -> list[build.ClipData]:
    """The clips computed without any cache."""
    clips, failures = build.load_clips(files, config, progress=None, use_cache=False)
    assert not failures
    return clips


def _same_rows(a: list[build.ClipData], b: list[build.ClipData]) -> None:
    assert [c.id for c in a] == [c.id for c in b]
    for x, y in zip(a, b):
        assert x.features.dtype == y.features.dtype == np.float32
        assert x.features.tobytes() == y.features.tobytes()
        assert (x.poses is None) == (y.poses is None)
        if x.poses is not None and y.poses is not None:
            assert x.poses.tobytes() == y.poses.tobytes()


def test_a_rebuild_reads_the_features_back_bit_for_bit(lib: Path, tmp_path: Path) -> None:
    config = _config(tmp_path / "cache")
    first, s1 = _load(_files(lib), config)
    assert s1.n_cached == 0 and s1.n_features_cached == 0
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2  # one entry per file, written once
    again, s2 = _load(_files(lib), config)
    assert s2.n_cached == 2 and s2.n_features_cached == 2
    _same_rows(again, first)
    _same_rows(again, _fresh(_files(lib), config))


@pytest.mark.parametrize("setting, value", [("build.rate_hz", 25.0), ("build.pose_rate_hz", 0.0),
                                            ("build.pose_rate_hz", 10.0), ("build.root_smooth_s", 0.3)])
def test_a_changed_feature_setting_recomputes_from_the_cached_positions(lib: Path, tmp_path: Path,
                                                                        setting: str, value: float) -> None:
    cache = tmp_path / "cache"
    _load(_files(lib), _config(cache))
    changed = _config(cache, **{setting: value})
    clips, summary = _load(_files(lib), changed)
    assert summary.n_cached == 2  # the positions are still good ...
    assert summary.n_features_cached == 0  # ... the features are not
    _same_rows(clips, _fresh(_files(lib), changed))
    _, back = _load(_files(lib), changed)  # rewritten with the new settings
    assert back.n_features_cached == 2


@pytest.mark.parametrize("setting, value", [("build.n_words", 6), ("build.seed", 3), ("build.max_fit_frames", 500),
                                            ("build.stop_share", 0.4), ("build.kmeans_n_init", 1)])
def test_vocabulary_and_index_settings_keep_the_features(lib: Path, tmp_path: Path, setting: str,
                                                          value: Any) -> None:
    cache = tmp_path / "cache"
    _load(_files(lib), _config(cache))
    _, summary = _load(_files(lib), _config(cache, **{setting: value}))
    assert summary.n_features_cached == 2


def test_every_other_setting_is_in_the_feature_settings() -> None:
    base = load_config(None, {}).build
    settings = set(__import__("json").loads(parse_files.feature_settings(base)))
    fields = {f for f in type(base).__dataclass_fields__}
    assert fields - parse_files.FIT_ONLY_SETTINGS <= settings
    assert not settings & parse_files.FIT_ONLY_SETTINGS
    assert {"v", "numpy", "code"} <= settings


def test_a_new_feature_cache_version_recomputes(lib: Path, tmp_path: Path, monkeypatch) -> None:
    cache = tmp_path / "cache"
    _load(_files(lib), _config(cache))
    monkeypatch.setattr(parse_files, "FEATURE_CACHE_VERSION", parse_files.FEATURE_CACHE_VERSION + 1)
    _, summary = _load(_files(lib), _config(cache))
    assert summary.n_cached == 2 and summary.n_features_cached == 0


def test_a_changed_file_is_parsed_again(lib: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    copy = tmp_path / "walk_0.bvh"
    copy.write_bytes((lib / "walk_0.bvh").read_bytes())
    first, _ = _load([copy], _config(cache))
    text = copy.read_text().splitlines()
    at = next(i for i, line in enumerate(text) if line.startswith("Frame Time")) + 1
    text[at] = " ".join(f"{float(v) + 1.0:.6f}" for v in text[at].split())  # first frame moved
    copy.write_text("\n".join(text) + "\n")
    clips, summary = _load([copy], _config(cache))
    assert summary.n_cached == 0 and summary.n_features_cached == 0
    assert clips[0].sha256 != first[0].sha256
    _same_rows(clips, _fresh([copy], _config(cache)))


# --------------------------------------------------------------------------- damaged entries

def _members(entry: Path) -> dict[str, np.ndarray]:
    with np.load(entry, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _write_npz(entry: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    entry.write_bytes(buf.getvalue())


def _flip_inside(entry: Path, member: str) -> None:
    """Flip one byte in the middle of ``member``'s data: the zip stays readable, its CRC-32 does not match."""
    data = bytearray(entry.read_bytes())
    with zipfile.ZipFile(entry) as zf:
        info = zf.getinfo(member + ".npy")
    header_len = 30 + len(info.filename.encode()) + len(info.extra)
    at = info.header_offset + header_len + info.compress_size - 8  # inside the array's bytes
    data[at] ^= 0xFF
    entry.write_bytes(bytes(data))


def _partial(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v for k, v in arrays.items() if k != "poses"}


def _nan_features(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    features = arrays["features"].copy()
    features[0, 0] = np.nan
    return {**arrays, "features": features}


def _wrong_dtype(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {**arrays, "features": arrays["features"].astype(np.float64)}


def _bad_poses(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {**arrays, "poses": arrays["poses"][:, :3]}


@pytest.mark.parametrize("damage", ["flip features", "flip poses", "truncate", "partial", "nan", "dtype", "poses"])
def test_a_damaged_feature_entry_is_refused_and_rebuilt(lib: Path, tmp_path: Path, caplog, damage: str) -> None:
    cache = tmp_path / "cache"
    files = [lib / "walk_0.bvh"]
    fresh, _ = _load(files, _config(cache))
    (entry,) = cache.glob("*.npz")
    if damage.startswith("flip"):
        _flip_inside(entry, damage.split()[1])
    elif damage == "truncate":
        entry.write_bytes(entry.read_bytes()[:-40])
    else:
        edit = {"partial": _partial, "nan": _nan_features, "dtype": _wrong_dtype, "poses": _bad_poses}[damage]
        _write_npz(entry, edit(_members(entry)))
    with caplog.at_level("WARNING", logger="motionwords.daemon.parse_cache"):
        again, summary = _load(files, _config(cache))
    assert summary.n_cached == 0 and summary.n_features_cached == 0  # parsed again, never served
    assert any("damaged" in r.message for r in caplog.records)
    _same_rows(again, fresh)
    assert set(_members(entry)) == set(parse_cache.ENTRY_KEYS) | set(parse_cache.FEATURE_KEYS)  # rewritten whole
    _, back = _load(files, _config(cache))
    assert back.n_features_cached == 1


def test_settings_that_do_not_match_are_recomputed_not_trusted(lib: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    files = [lib / "walk_0.bvh"]
    fresh, _ = _load(files, _config(cache))
    (entry,) = cache.glob("*.npz")
    arrays = _members(entry)
    # Rows that are not this file's, under settings text that is not this build's.
    _write_npz(entry, {**arrays, "features": np.zeros_like(arrays["features"]), "feature_settings": np.str_("{}")})
    again, summary = _load(files, _config(cache))
    assert summary.n_cached == 1 and summary.n_features_cached == 0
    _same_rows(again, fresh)


def test_a_build_over_damaged_entries_still_writes_the_same_index(lib: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    config = _config(cache)
    build.build_index([lib], tmp_path / "a", config, progress=None)
    for entry in cache.glob("*.npz"):
        _flip_inside(entry, "features")
    summary = build.build_index([lib], tmp_path / "b", config, progress=None)
    assert summary.n_clips == 2 and not summary.failures and summary.n_cached == 0
    assert (tmp_path / "a" / "arrays.npz").read_bytes() == (tmp_path / "b" / "arrays.npz").read_bytes()
