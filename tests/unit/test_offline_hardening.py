"""The offline tools against hostile files (issue 9, items 14 and 15, and the disk-fault bullet):
a BVH ``Frame Time`` that would explode the resampled length is refused in one line naming the file;
one bad file never stops ``build`` or ``tag`` for the good ones; ``query`` never waits on a FIFO;
every error names its file; the parse cache and the tag file are written atomically, and a torn
cache entry is detected and recomputed."""

from __future__ import annotations

import errno
import io
import json
import os
import re
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from motionwords.clients import synth, tagger, timeline
from motionwords.daemon import build, cli, parse_cache, parse_files
from motionwords.daemon.build import build_index, load_clips
from motionwords.daemon.config import load_config
from motionwords.protocol import bvh
from motionwords.protocol.bvh import find_bvh_files, parse_bvh, read_bvh, scan_bvh_paths, write_bvh
from motionwords.protocol.errors import BvhError, MotionwordsError

SMALL = {"build.n_words": 8, "build.limb_words": 8, "build.root_words": 4, "build.n_jobs": 1}


def _config(cache: Path | None = None, **more: Any):
    sets = dict(SMALL, **more)
    if cache is not None:
        sets["build.cache_dir"] = str(cache)
    return load_config(None, sets)


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lib")
    synth.write_library(out, [synth.ClipSpec(a, duration_s=3.0, seed=i)
                              for i, a in enumerate(("walk", "wave", "squat"))])
    return out


@pytest.fixture(scope="module")
def index(lib: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("idx") / "index"
    build_index([lib], out, _config(tmp_path_factory.mktemp("cache")).build, labels_csv=lib / "labels.csv",
                progress=None)
    return out


def _variant(lib: Path, dest: Path, *, frame_time: str | None = None, n_frames: int | None = None) -> Path:
    """A copy of walk_0.bvh with another Frame Time and/or only its first ``n_frames`` frames."""
    lines = (lib / "walk_0.bvh").read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    header, body = lines[:at], lines[at + 2:]
    if n_frames is not None:
        body = body[:n_frames]
    ft = frame_time if frame_time is not None else lines[at + 1].split(":", 1)[1].strip()
    dest.write_text("\n".join(header + [f"Frames: {len(body)}", f"Frame Time: {ft}"] + body) + "\n")
    return dest


def _in_thread(fn: Callable[[], Any], release: Callable[[], None], timeout_s: float = 20.0) -> Any:
    """``fn()``'s result, run in a thread; if it blocks past ``timeout_s``, ``release`` it and fail."""
    out: list[Any] = []
    thread = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        release()
        thread.join(timeout_s)
        pytest.fail(f"blocked for more than {timeout_s} s")
    return out[0] if out else None


def _fifo(path: Path) -> tuple[Path, Callable[[], None]]:
    os.mkfifo(path)

    def release() -> None:
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            pass
    return path, release


# --------------------------------------------------------------------------- item 14: Frame Time

@pytest.mark.parametrize("frame_time", ["1e300", "1e15", "1e6", "1000", "2.0", "1e-7"])
def test_hostile_frame_time_is_refused_in_one_line_naming_the_file(lib: Path, tmp_path: Path, frame_time: str) -> None:
    path = _variant(lib, tmp_path / "hostile.bvh", frame_time=frame_time)
    with pytest.raises(BvhError, match=r"Frame Time must lie in \[1e-06, 1\] s") as info:
        read_bvh(path)
    assert info.value.path == str(path) and info.value.line == 129
    assert str(info.value).startswith(f"{path}:129: ") and "\n" not in str(info.value)
    with pytest.raises(BvhError, match="Frame Time must lie"):
        parse_bvh(path.read_text(), path=str(path))


@pytest.mark.parametrize("frame_time", ["1", "1e-6", "0.008333", "0.0333333"])
def test_frame_times_of_real_captures_are_read(lib: Path, tmp_path: Path, frame_time: str) -> None:
    path = _variant(lib, tmp_path / "ok.bvh", frame_time=frame_time)
    assert read_bvh(path).frame_time_s == float(frame_time)


def test_declared_length_over_six_hours_is_refused_before_the_body_is_read(lib: Path, tmp_path: Path) -> None:
    path = _variant(lib, tmp_path / "long.bvh", frame_time="0.5", n_frames=3)
    text = path.read_text().replace("Frames: 3", f"Frames: {10**9}")
    with pytest.raises(BvhError, match=r"Frames x Frame Time is 5e\+08 s; recordings of at most 21600 s") as info:
        parse_bvh(text, path="long.bvh")
    assert info.value.line == 128 + 1


def test_clip_features_bounds_the_resampled_length(monkeypatch) -> None:
    monkeypatch.setattr(parse_files, "MAX_ANALYSIS_FRAMES", 1000)
    positions = np.zeros((20, 15, 3), np.float32)
    with pytest.raises(ValueError, match="would resample to 1711 frames at 30.0 Hz; at most 1000"):
        parse_files.clip_features(positions, 3.0, 30.0)
    assert parse_files.clip_features(positions, 1.0 / 30, 30.0).shape[0] == 20


def test_build_reports_a_hostile_frame_time_and_indexes_the_good_files(lib: Path, tmp_path: Path) -> None:
    # Frame Time 5 s: 90 frames would be 450 s of motion for a 3 s clip. Before, it was accepted
    # (and 1e300 hung the build); now it is one bad file among good ones.
    bad = _variant(lib, tmp_path / "slow.bvh", frame_time="5.0")
    summary = build_index([lib, bad], tmp_path / "out", _config(tmp_path / "cache").build, progress=None)
    assert summary.n_clips == 3
    assert [f.file for f in summary.failures] == [str(bad)]
    assert summary.failures[0].error.startswith(f"{bad}:129: Frame Time must lie")
    assert f"  {bad}:129: Frame Time" in summary.report()
    with pytest.raises(MotionwordsError, match="slow.bvh:129: Frame Time"):
        build_index([lib, bad], tmp_path / "out2", _config(tmp_path / "cache", **{"build.strict": True}).build,
                    progress=None)


# --------------------------------------------------------------------------- item 15: build arguments

def test_build_skips_explicit_empty_folder_looping_link_and_fifo(lib: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "loop.bvh").symlink_to(tmp_path / "loop.bvh")
    (tmp_path / "dangling.bvh").symlink_to(tmp_path / "nowhere.bvh")
    fifo, release = _fifo(tmp_path / "pipe.bvh")
    args = [lib, tmp_path / "empty", tmp_path / "loop.bvh", tmp_path / "dangling.bvh", fifo, tmp_path / "missing"]
    summary = _in_thread(lambda: build_index(args, tmp_path / "out", _config(tmp_path / "cache").build,
                                             progress=None), release)
    assert summary.n_clips == 3
    errors = {Path(f.file).name: f.error for f in summary.failures}
    assert set(errors) == {"empty", "loop.bvh", "dangling.bvh", "pipe.bvh", "missing"}
    assert "directory holds no .bvh file" in errors["empty"]
    assert "too many levels of symbolic links" in errors["loop.bvh"]
    assert "dangling symbolic link" in errors["dangling.bvh"]
    assert "FIFO" in errors["pipe.bvh"]
    assert "no such file or directory" in errors["missing"]
    assert all(e.startswith(str(tmp_path)) for e in errors.values())
    with pytest.raises(BvhError, match="empty: directory holds no .bvh file"):
        build_index([lib, tmp_path / "empty"], tmp_path / "out2",
                    _config(tmp_path / "cache", **{"build.strict": True}).build, progress=None)


def test_scan_reports_non_regular_entries_that_find_passes_over(lib: Path, tmp_path: Path) -> None:
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "a.bvh").write_text((lib / "walk_0.bvh").read_text())
    _fifo(folder / "b.bvh")
    assert [p.name for p in find_bvh_files([folder])] == ["a.bvh"]
    files, problems = scan_bvh_paths([folder])
    assert [p.name for p in files] == ["a.bvh"]
    assert [str(p) for p in problems] == [f"{folder / 'b.bvh'}: skipped: is a FIFO (named pipe), not a regular file"]


def test_read_bvh_refuses_a_fifo_without_blocking(tmp_path: Path) -> None:
    fifo, release = _fifo(tmp_path / "p.bvh")

    def attempt() -> str:
        with pytest.raises(BvhError, match="is a FIFO") as info:
            read_bvh(fifo)
        return str(info.value)

    assert _in_thread(attempt, release).startswith(str(fifo))


# --------------------------------------------------------------------------- item 15: query and tag

def test_query_on_a_fifo_reports_it_and_answers_the_others(index: Path, lib: Path, tmp_path: Path, capsys) -> None:
    fifo, release = _fifo(tmp_path / "live.bvh")
    code = _in_thread(lambda: cli.main(["query", str(index), str(fifo), str(lib / "wave_0.bvh"), "--top", "1"]),
                      release)
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert code == 0
    assert lines[0]["query"] == str(fifo) and lines[0]["error"].startswith(f"{fifo}: ")
    assert "FIFO" in lines[0]["error"]
    assert lines[1]["query"] == str(lib / "wave_0.bvh") and isinstance(lines[1]["results"], list)


def test_tag_writes_the_good_recordings_and_reports_the_bad_one(index: Path, lib: Path, tmp_path: Path,
                                                                capsys) -> None:
    garbage = tmp_path / "garbage.bvh"
    garbage.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n")
    slow = _variant(lib, tmp_path / "slow.bvh", frame_time="5.0")
    out = tmp_path / "tags.csv"
    code = cli.main(["tag", "--index", str(index), str(lib), str(garbage), str(slow), str(tmp_path / "none"),
                     "-o", str(out), "--quiet", "--scheduler", "serial"])
    err = capsys.readouterr().err.splitlines()
    assert code == 1
    rows = out.read_text().splitlines()
    assert rows[0].startswith("recording,") and {r.split(",")[0] for r in rows[1:]} >= {str(lib / "walk_0.bvh")}
    skipped = [line for line in err if line.startswith("motionwords tag: skipped ")]
    assert len(skipped) == 3
    assert any(str(garbage) in line and "hierarchy ends" in line for line in skipped)
    assert any(line.startswith(f"motionwords tag: skipped {slow}:129: Frame Time") for line in skipped)
    assert any(str(tmp_path / "none") in line and "no such file" in line for line in skipped)
    assert any("3 skipped" in line for line in err)


def test_tag_with_every_recording_good_exits_0(index: Path, lib: Path, tmp_path: Path) -> None:
    out = tmp_path / "tags.json"
    assert cli.main(["tag", "--index", str(index), str(lib), "-o", str(out), "--quiet", "--scheduler", "serial"]) == 0
    assert isinstance(json.loads(out.read_text()), list)


# --------------------------------------------------------------------------- errors name their file

def test_too_short_and_empty_recordings_are_named(lib: Path, tmp_path: Path) -> None:
    one = _variant(lib, tmp_path / "one.bvh", n_frames=1)
    zero = _variant(lib, tmp_path / "zero.bvh", n_frames=0)
    clips, failures = load_clips([one, zero, lib / "walk_0.bvh"], _config().build, progress=None, use_cache=False)
    assert [c.id for c in clips] == ["walk_0"]
    errors = {Path(f.file).name: f.error for f in failures}
    assert errors["one.bvh"] == f"{one}: too short: 1 frame(s) at 30.0 Hz"
    assert errors["zero.bvh"].startswith(f"{zero}: ") and "positions_canonical" in errors["zero.bvh"]


def test_every_build_failure_is_one_line_naming_its_file(lib: Path, tmp_path: Path) -> None:
    bad = {
        "notbvh.bvh": "just some text\n",
        "badnum.bvh": (lib / "walk_0.bvh").read_text().replace("Frames: 90", "Frames: many"),
        "rigless.bvh": "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Yrotation\n}\nMOTION\nFrames: 2\n"
                       "Frame Time: 0.1\n1\n2\n",
    }
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "binary.bvh").write_bytes(bytes(range(256)) * 4)
    paths = sorted(tmp_path.glob("*.bvh"))
    _, failures = load_clips(paths, _config().build, progress=None, use_cache=False)
    assert len(failures) == len(paths)
    for f in failures:
        assert f.error.startswith(f.file) and "\n" not in f.error, f


# --------------------------------------------------------------------------- atomic writes: parse cache, tags, BVH

def test_a_parse_cache_that_cannot_be_written_never_fails_the_build(lib: Path, tmp_path: Path, monkeypatch) -> None:
    cache = tmp_path / "cache"
    real_savez = np.savez

    def disk_full(file, *args, **kwargs):
        if isinstance(file, io.BytesIO):  # the index's own arrays, in memory
            return real_savez(file, *args, **kwargs)
        fh = open(file, "wb") if isinstance(file, (str, os.PathLike)) else file
        fh.write(b"PK\x03\x04 half an entry")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", disk_full)
    summary = build_index([lib], tmp_path / "out", _config(cache).build, progress=None)
    monkeypatch.undo()
    assert summary.n_clips == 3 and not summary.failures
    # No partial parse entry left (the fit caches' whole entries, written in memory first, may be there).
    assert not cache.exists() or not [p for p in cache.rglob("*") if p.is_file() and p.parent.name != "vocabularies"]


def test_a_torn_cache_entry_is_detected_and_recomputed(lib: Path, tmp_path: Path, caplog) -> None:
    cache = tmp_path / "cache"
    config = _config(cache).build
    fresh, _ = load_clips([lib / "walk_0.bvh"], config, progress=None)
    (entry,) = cache.glob("*.npz")
    intact = entry.read_bytes()
    for torn in (intact[: len(intact) // 2], intact[:-1], intact[:100] + bytes([intact[100] ^ 0xFF]) + intact[101:]):
        entry.write_bytes(torn)
        summary = build.BuildSummary()
        with caplog.at_level("WARNING", logger="motionwords.daemon.parse_cache"):
            again, failures = load_clips([lib / "walk_0.bvh"], config, progress=None, summary=summary)
        assert not failures and summary.n_cached == 0
        assert np.array_equal(again[0].features, fresh[0].features)
        assert any("damaged" in r.message for r in caplog.records)
        assert parse_cache.read_entry(entry) is not None  # rewritten intact
    summary = build.BuildSummary()
    load_clips([lib / "walk_0.bvh"], config, progress=None, summary=summary)
    assert summary.n_cached == 1


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS])
def test_tag_file_on_a_full_disk_leaves_the_old_file_and_no_temp(index: Path, lib: Path, tmp_path: Path,
                                                                 monkeypatch, capsys, err: int) -> None:
    out = tmp_path / "tags.csv"
    out.write_text("old timeline\n")
    real_open = open

    class HalfWriter:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()
            return False

        def write(self, text):
            self.fh.write(text[: len(text) // 2])
            raise OSError(err, os.strerror(err))

    def fake_open(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        return HalfWriter(fh) if "w" in mode else fh

    monkeypatch.setattr(timeline, "open", fake_open, raising=False)  # the timeline file is written there
    code = cli.main(["tag", "--index", str(index), str(lib / "wave_0.bvh"), "-o", str(out), "--quiet",
                     "--scheduler", "serial"])
    monkeypatch.undo()
    err_lines = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert code == 1 and len(err_lines) == 1 and os.strerror(err) in err_lines[0]
    assert out.read_text() == "old timeline\n"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("tags")) == ["tags.csv"]


def test_write_bvh_failure_leaves_no_temp_file(lib: Path, tmp_path: Path, monkeypatch) -> None:
    motion = read_bvh(lib / "walk_0.bvh")
    target = tmp_path / "copy.bvh"

    def refuse(src, dst):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(bvh.os, "replace", refuse)
    with pytest.raises(OSError, match="Read-only"):
        write_bvh(target, motion)
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
    write_bvh(target, motion)
    assert re.search(r"Frames: 90", target.read_text())


def test_a_config_file_that_is_a_fifo_or_not_utf8_is_a_config_error(tmp_path: Path) -> None:
    from motionwords.protocol.errors import ConfigError

    fifo, release = _fifo(tmp_path / "c.toml")

    def attempt() -> str:
        with pytest.raises(ConfigError, match="is a FIFO") as info:
            load_config(fifo)
        return str(info.value)

    assert str(fifo) in _in_thread(attempt, release)
    (tmp_path / "latin.toml").write_bytes(b"[build]\nup = \"\xe9\"\n")
    with pytest.raises(ConfigError, match="is not UTF-8 text"):
        load_config(tmp_path / "latin.toml")


def test_build_with_nothing_usable_says_why_in_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    code = cli.main(["build", str(tmp_path / "empty"), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    # Exit 1: the job failed on its inputs (H4's rule: 2 is for command lines that cannot run).
    assert code == 1 and len(err) == 1
    assert "no usable clips" in err[0] and "empty: directory holds no .bvh file" in err[0]


def test_daemon_mode_loading_skips_bad_recordings(lib: Path, tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.bvh"
    garbage.write_text("not a bvh\n")
    failures: list[str] = []
    sources = tagger._load_each([lib, garbage, tmp_path / "missing.bvh"], failures)
    assert [s.stream for s in sources] == ["squat_0", "walk_0", "wave_0"]
    assert len(failures) == 2 and failures[0].startswith(str(tmp_path / "missing.bvh"))
    assert failures[1].startswith(f"{garbage}:1: expected HIERARCHY")
