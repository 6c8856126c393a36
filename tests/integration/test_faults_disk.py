"""Fault: the disk refuses while an index, a parse cache entry or a tag file is written.

"Disk full" is real, not mocked: the command runs in a child process whose file-size limit
(RLIMIT_FSIZE) is small, so every write past it fails with EFBIG, as ENOSPC would (Python
ignores SIGXFSZ). Each time: a clear one-line error, the file that was there before is left
as it was, no temporary file is left behind, and the cache never serves a torn entry (a
later build equals a build from an empty cache).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

_LIMITED = ("import resource, runpy, sys; lim = int(sys.argv[1]); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (lim, lim)); "
            "sys.argv = ['motionwords'] + sys.argv[2:]; "
            "runpy.run_module('motionwords.daemon.cli', run_name='__main__')")


def _motionwords(*args: str, fsize: int | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    if fsize is None:
        cmd = [sys.executable, "-m", "motionwords.daemon.cli", *args]
    else:
        cmd = [sys.executable, "-c", _LIMITED, str(fsize), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _tree(path: Path) -> dict[str, str]:
    """Every file under ``path`` with its SHA-256 (what is left on disk)."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


def _build_args(library: Path, out: Path, cache: Path) -> list[str]:
    return ["build", str(library), "-o", str(out), "--quiet", "--set", f'build.cache_dir="{cache}"',
            "--set", "build.n_words=32", "--set", "build.limb_words=0", "--set", "build.root_words=0",
            "--set", "build.n_jobs=1"]


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "error" in line.lower()]


def _arrays_sha(index: Path) -> str:
    return json.loads((index / "manifest.json").read_text())["arrays_sha256"]


@pytest.fixture
def small_library(demo_library, tmp_path) -> Path:
    """Six clips of the demo library: a build in a few seconds."""
    lib = tmp_path / "lib"
    lib.mkdir()
    for name in ("walk_0", "walk_1", "wave_0", "wave_1", "kick_0", "kick_1"):
        shutil.copy(demo_library / f"{name}.bvh", lib)
    return lib


def test_build_on_a_full_disk_keeps_the_old_index_and_the_cache_serves_no_torn_entry(demo_index, small_library,
                                                                                      tmp_path):
    reference = tmp_path / "reference.index"
    cache_a = tmp_path / "cache-a"
    first = _motionwords(*_build_args(small_library, reference, cache_a))
    assert first.returncode == 0, first.stderr[-2000:]

    # 1. The disk fills while the cache and the index are written over an existing index.
    out = tmp_path / "out.index"
    shutil.copytree(demo_index, out)
    old = _tree(out)
    cache_b = tmp_path / "cache-b"
    full = _motionwords(*_build_args(small_library, out, cache_b), fsize=16 * 1024)
    assert full.returncode != 0
    assert "Traceback" not in full.stderr, full.stderr[-2000:]
    errors = _error_lines(full.stderr)
    assert errors and any("out.index" in line for line in errors), full.stderr[-2000:]
    assert _tree(out) == old  # the index that was there is untouched, no temporary file beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache-a", "cache-b", "lib", "out.index", "reference.index"]
    again = _motionwords(*_build_args(small_library, out, cache_b))  # whatever the full disk left in the cache
    assert again.returncode == 0, again.stderr[-2000:]
    assert _arrays_sha(out) == _arrays_sha(reference)

    # 2. Cache entries torn (as a crash mid-write without the atomic replace would leave them).
    entries = sorted(p for p in cache_a.rglob("*") if p.is_file())
    assert entries, "the build wrote no cache entry"
    for entry in entries[::2]:
        data = entry.read_bytes()
        entry.write_bytes(data[: len(data) // 2])
    torn = _motionwords(*_build_args(small_library, tmp_path / "torn.index", cache_a))
    assert torn.returncode == 0, torn.stderr[-2000:]
    assert _arrays_sha(tmp_path / "torn.index") == _arrays_sha(reference)


def test_tag_file_on_a_full_disk_keeps_the_old_file(demo_index, demo_library, tmp_path):
    tags = tmp_path / "tags.csv"
    tags.write_text("the previous tags\n")
    full = _motionwords("tag", str(demo_library / "walk_0.bvh"), str(demo_library / "wave_1.bvh"),
                        "--index", str(demo_index), "-o", str(tags), fsize=24)
    assert full.returncode != 0
    assert "Traceback" not in full.stderr, full.stderr[-2000:]
    assert _error_lines(full.stderr), full.stderr[-2000:]
    assert tags.read_text() == "the previous tags\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tags.csv"]
    ok = _motionwords("tag", str(demo_library / "walk_0.bvh"), "--index", str(demo_index), "-o", str(tags))
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "walk" in tags.read_text()
