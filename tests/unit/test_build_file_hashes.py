"""Known files' SHA-256 by their stat (``daemon/build_file_hashes.py``): an unchanged file is not read
again by a cached build, a changed one always is, a racy record is not trusted."""

from __future__ import annotations

import hashlib
import logging
import os
import time
from pathlib import Path
from typing import Any

import pytest

from motionwords.clients import synth
from motionwords.daemon import build, build_file_hashes, cluster, parse_files
from motionwords.daemon.build_file_hashes import FILE_HASHES, FileHashes, stable_stat
from motionwords.daemon.config import load_config


def _file(tmp_path: Path, data: bytes = b"HIERARCHY\n" * 40) -> tuple[str, str]:
    path = tmp_path / "a.bvh"
    path.write_bytes(data)
    return str(path), hashlib.sha256(data).hexdigest()


def test_a_recorded_file_is_known_after_a_reload(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path, sha = _file(tmp_path)
    monkeypatch.setattr(build_file_hashes, "RACY_S", 0.0)
    hashes = FileHashes(tmp_path / "cache")
    hashes.record(path, stable_stat(os.stat(path), path, time.time_ns()), sha)
    hashes.save()
    assert (tmp_path / "cache" / FILE_HASHES).is_file()
    assert FileHashes(tmp_path / "cache").known(path) == sha


def test_a_hash_read_right_after_a_change_is_not_recorded(tmp_path: Path) -> None:
    path, sha = _file(tmp_path)
    hashes = FileHashes(tmp_path)
    hashes.record(path, stable_stat(os.stat(path), path, time.time_ns()), sha)
    assert not hashes.changed and hashes.known(path) is None  # changed less than RACY_S before the read
    # A record read back from an index is checked the same way.
    hashes.records[path] = [stable_stat(os.stat(path), path, time.time_ns()), sha]
    assert hashes.known(path) is None


def test_a_rewritten_file_with_its_old_size_and_times_is_seen(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(build_file_hashes, "RACY_S", 0.0)
    path, sha = _file(tmp_path)
    hashes = FileHashes(tmp_path)
    before = os.stat(path)
    hashes.record(path, stable_stat(before, path, time.time_ns()), sha)
    time.sleep(0.02)  # a later change time (the clock's tick), not synchronisation
    Path(path).write_bytes(b"MOTION...\n" * 40)  # the same size
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))  # and the old modification time
    assert os.stat(path).st_size == before.st_size
    assert hashes.known(path) is None  # the change time moved


def test_a_stat_that_moved_during_the_read_is_not_recorded(tmp_path: Path) -> None:
    path, sha = _file(tmp_path)
    before = os.stat(path)
    Path(path).write_bytes(b"other bytes")
    assert stable_stat(before, path, time.time_ns()) is None
    hashes = FileHashes(tmp_path)
    hashes.record(path, None, sha)
    assert not hashes.changed and hashes.known(path) is None


def test_a_damaged_index_is_an_empty_one(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / FILE_HASHES).write_text("{not json")
    with caplog.at_level(logging.WARNING):
        hashes = FileHashes(tmp_path)
    assert hashes.records == {} and "hashed again" in caplog.text
    (tmp_path / FILE_HASHES).write_text('{"format": 1, "files": {"x": [[1, 2], "ab"]}}')
    assert FileHashes(tmp_path).known("x") is None


def test_a_cached_build_reads_only_the_changed_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    synth.write_library(tmp_path / "lib", [synth.ClipSpec(a, duration_s=1.5, seed=i)
                                           for i, a in enumerate(("walk", "wave", "kick"))])
    files = sorted(str(p) for p in (tmp_path / "lib").glob("*.bvh"))
    # The files were just written: no wait of RACY_S for their records to be trusted.
    monkeypatch.setattr(build_file_hashes, "RACY_S", 0.0)
    cache = tmp_path / "cache"
    config = load_config(None, {"build.n_jobs": 1, "build.cache_dir": str(cache)}).build
    first = build.featurise_files(files, config, str(cache), progress=None)  # records every file
    assert (cache / "vocabularies" / FILE_HASHES).is_file()
    read: list[str] = []
    real = parse_files.read_regular

    def counting(path: Any, cap: int) -> bytes:
        read.append(str(path))
        return real(path, cap)

    monkeypatch.setattr(parse_files, "read_regular", counting)
    again = build.featurise_files(files, config, str(cache), progress=None)
    assert read == []  # nothing read: every SHA-256 known
    for f in files:
        assert again[f]["sha256"] == first[f]["sha256"]
        assert again[f]["features"].tobytes() == first[f]["features"].tobytes()
    data = Path(files[1]).read_bytes() + b"\n"
    Path(files[1]).write_bytes(data)
    changed = build.featurise_files(files, config, str(cache), progress=None)
    assert read.count(files[1]) >= 1 and not {files[0], files[2]} & set(read)
    assert changed[files[1]]["sha256"] == hashlib.sha256(data).hexdigest()
