"""Hostile index directories (issue 9, items 7 and 8, and the security bullet): every one is refused
with one IndexFormatError naming the file, before anything large is read or anything blocks; and an
index that loads carries nothing the wire would refuse later (ids, labels, spans, build settings).
Writing an index on a full or read-only disk leaves no partial file in place."""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon import cli
from motionwords.daemon.build import build_index
from motionwords.daemon.config import build_config_from_index, load_config
from motionwords.daemon.engine import index_checks, store
from motionwords.daemon.engine.store import load_index
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.errors import ConfigError, IndexFormatError


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    lib = tmp_path_factory.mktemp("lib")
    synth.write_library(lib, [synth.ClipSpec(a, duration_s=3.0, seed=i)
                              for i, a in enumerate(("walk", "wave", "squat"))])
    out = tmp_path_factory.mktemp("idx") / "index"
    config = load_config(None, {"build.n_words": 16, "build.limb_words": 16, "build.root_words": 8,
                                "build.n_jobs": 1,
                                "build.cache_dir": str(tmp_path_factory.mktemp("cache"))})
    build_index([lib], out, config.build, labels_csv=lib / "labels.csv", progress=None)
    return out


@pytest.fixture()
def index(built: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "index"
    shutil.copytree(built, copy)
    return copy


def _manifest(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "manifest.json").read_text())


def _write_manifest(directory: Path, m: dict[str, Any]) -> None:
    (directory / "manifest.json").write_text(json.dumps(m))


def _rewrite(directory: Path, *, arrays: Callable[[dict], None] | None = None,
             manifest: Callable[[dict], None] | None = None) -> None:
    """Edit arrays and/or manifest, keeping the manifest's shapes and SHA-256 in agreement."""
    m = _manifest(directory)
    if arrays is not None:
        with np.load(directory / "arrays.npz") as npz:
            a = {k: npz[k] for k in npz.files}
        arrays(a)
        buffer = io.BytesIO()
        np.savez(buffer, **a)
        (directory / "arrays.npz").write_bytes(buffer.getvalue())
        for k, v in a.items():
            if k in m["arrays"]:
                m["arrays"][k] = {"shape": list(v.shape), "dtype": str(v.dtype)}
    m["arrays_sha256"] = hashlib.sha256((directory / "arrays.npz").read_bytes()).hexdigest()
    if manifest is not None:
        manifest(m)
    _write_manifest(directory, m)


def _pin_sha(directory: Path) -> None:
    m = _manifest(directory)
    m["arrays_sha256"] = hashlib.sha256((directory / "arrays.npz").read_bytes()).hexdigest()
    _write_manifest(directory, m)


def _refused(directory: Path, match: str, file: str, *, engine: bool = False) -> IndexFormatError:
    with pytest.raises(IndexFormatError, match=match) as info:
        (Engine.load if engine else load_index)(directory)
    assert info.value.path is not None and Path(info.value.path).name == file, info.value.path
    assert "\n" not in str(info.value)
    return info.value


def _in_thread(fn: Callable[[], Any], release: Callable[[], None], timeout_s: float = 10.0) -> BaseException | None:
    """Run ``fn`` in a thread; if it is still running after ``timeout_s`` (it blocked), call
    ``release`` to unblock it and fail. Returns what ``fn`` raised (None if it returned)."""
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            fn()
            outcome.append(None)
        except BaseException as exc:  # handed to the test
            outcome.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        release()
        thread.join(timeout_s)
        pytest.fail(f"blocked for more than {timeout_s} s")
    return outcome[0]


def _release_fifo(path: Path) -> Callable[[], None]:
    def release() -> None:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
            os.close(fd)
        except OSError:
            pass
    return release


# --------------------------------------------------------------------------- item 7: file types and sizes

@pytest.mark.parametrize("name", ["manifest.json", "arrays.npz"])
def test_a_fifo_in_place_of_an_index_file_is_refused_without_blocking(index: Path, name: str) -> None:
    target = index / name
    target.unlink()
    os.mkfifo(target)
    error = _in_thread(lambda: load_index(index), _release_fifo(target))
    assert isinstance(error, IndexFormatError), error
    assert Path(error.path).name == name and "FIFO" in str(error)


def test_arrays_as_a_symlink_to_dev_zero_is_refused(index: Path) -> None:
    (index / "arrays.npz").unlink()
    (index / "arrays.npz").symlink_to("/dev/zero")
    error = _in_thread(lambda: load_index(index), lambda: None)
    assert isinstance(error, IndexFormatError) and "character device" in str(error)
    assert Path(error.path).name == "arrays.npz"


def test_a_symlink_to_a_regular_index_file_is_followed(index: Path, tmp_path: Path) -> None:
    real = tmp_path / "elsewhere.npz"
    shutil.move(index / "arrays.npz", real)
    (index / "arrays.npz").symlink_to(real)
    assert load_index(index).index.n_clips_ == 3


def test_a_directory_in_place_of_the_manifest_is_refused(index: Path) -> None:
    (index / "manifest.json").unlink()
    (index / "manifest.json").mkdir()
    _refused(index, "is a directory", "manifest.json")


def test_declared_huge_array_is_refused_before_reading(index: Path, monkeypatch) -> None:
    # The manifest declares 1e14 doubles (800 TB): refused on the declaration alone.
    m = _manifest(index)
    m["arrays"]["index_idf"]["shape"] = [10**14]
    _write_manifest(index, m)
    reads: list[str] = []
    real = store.read_regular
    monkeypatch.setattr(store, "read_regular", lambda p, n: reads.append(str(p)) or real(p, n))
    _refused(index, "declares more than .* bytes of arrays", "manifest.json")
    assert not any(r.endswith("arrays.npz") for r in reads)


def test_npy_header_declaring_1e14_elements_is_refused_before_numpy_allocates(index: Path) -> None:
    # The member's own header claims 1e14 elements while the manifest records the real shape:
    # numpy would try to allocate 800 TB; the header is compared first.
    with np.load(index / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        for key, a in arrays.items():
            member = io.BytesIO()
            if key == "index_idf":
                np.lib.format.write_array_header_1_0(member, {"descr": "<f8", "fortran_order": False,
                                                              "shape": (10**14,)})
                member.write(a.tobytes())
            else:
                np.lib.format.write_array(member, a)
            zf.writestr(f"{key}.npy", member.getvalue())
    (index / "arrays.npz").write_bytes(buffer.getvalue())
    _pin_sha(index)
    _refused(index, r"index_idf has shape \[100000000000000\].*npy header", "arrays.npz")


def test_zip_bomb_member_is_refused_before_inflating(index: Path, monkeypatch) -> None:
    # 40 MB of zeros deflate to ~40 kB; the zip directory tells its inflated size, which is
    # compared with the manifest's shapes before a byte is inflated.
    with np.load(index / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, a in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, a)
            data = member.getvalue() + (bytes(40 << 20) if key == "index_weights" else b"")
            zf.writestr(f"{key}.npy", data)
    assert len(buffer.getvalue()) < 1 << 20
    (index / "arrays.npz").write_bytes(buffer.getvalue())
    _pin_sha(index)
    inflated: list[int] = []
    real_read = zipfile.ZipExtFile.read
    monkeypatch.setattr(zipfile.ZipExtFile, "read",
                        lambda self, n=-1: (lambda d: inflated.append(len(d)) or d)(real_read(self, n)))
    _refused(index, "index_weights.npy inflates to 4194.* bytes.*refused before inflating", "arrays.npz")
    assert sum(inflated) < 1 << 20


def test_arrays_file_larger_than_its_declared_arrays_is_refused_unread(index: Path) -> None:
    with open(index / "arrays.npz", "ab") as fh:
        fh.write(bytes(2 << 20))  # 2 MB of trailing junk (a zip still opens with it)
    _pin_sha(index)
    _refused(index, "cannot read the arrays file: is .* bytes; the limit is", "arrays.npz")


def test_manifest_over_its_size_cap_is_refused(index: Path, monkeypatch) -> None:
    monkeypatch.setattr(index_checks, "MAX_MANIFEST_BYTES", 100)
    _refused(index, "cannot read the manifest: is .* bytes; the limit is 100 bytes", "manifest.json")


# --------------------------------------------------------------------------- security: strangers' indexes

@pytest.mark.parametrize("name", ["../evil.npy", "/etc/evil.npy", "sub/index_idf.npy"])
def test_path_traversal_member_names_are_refused_and_never_extracted(index: Path, tmp_path: Path, name: str) -> None:
    with zipfile.ZipFile(index / "arrays.npz", "a") as zf:
        zf.writestr(name, b"\x93NUMPY junk")
    _pin_sha(index)
    _refused(index, "unexpected", "arrays.npz")
    assert not (tmp_path / "evil.npy").exists() and not (index.parent / "evil.npy").exists()


def test_arrays_file_name_from_the_manifest_is_never_used(index: Path) -> None:
    m = _manifest(index)
    m["arrays_file"] = "../../../etc/passwd"
    _write_manifest(index, m)
    _refused(index, "arrays_file is '../../../etc/passwd'", "manifest.json")


def test_duplicate_member_names_are_refused(index: Path) -> None:
    with np.load(index / "arrays.npz") as npz:
        idf = npz["index_idf"]
    member = io.BytesIO()
    np.lib.format.write_array(member, idf)
    with pytest.warns(UserWarning, match="Duplicate name"), zipfile.ZipFile(index / "arrays.npz", "a") as zf:
        zf.writestr("index_idf.npy", member.getvalue())
    _pin_sha(index)
    _refused(index, "duplicated members", "arrays.npz")


@pytest.mark.parametrize("key", ["vocabulary_centroids", "index_idf", "index_weights", "index_doc_start_s"])
def test_nan_arrays_are_refused(index: Path, key: str) -> None:
    def poison(a: dict) -> None:
        a[key] = a[key].copy()
        a[key].flat[0] = np.nan

    _rewrite(index, arrays=poison)
    _refused(index, "non-finite|finite", "manifest.json")


@pytest.mark.parametrize("shape", [[-1], [True], ["3"], [1, 2, 3, 4], [], 7, None])
def test_malformed_declared_shapes_are_refused(index: Path, shape) -> None:
    m = _manifest(index)
    m["arrays"]["index_docs"]["shape"] = shape
    _write_manifest(index, m)
    _refused(index, "arrays.index_docs.shape' must be a list", "manifest.json")


def test_wrong_shapes_across_arrays_are_refused(index: Path) -> None:
    _rewrite(index, arrays=lambda a: a.update(index_stop=a["index_stop"][:-1]))
    _refused(index, "index_stop has shape", "manifest.json")


# --------------------------------------------------------------------------- item 8: hostile but loadable

def _edit_clip(index: Path, **fields: Any) -> None:
    m = _manifest(index)
    m["clips"][1].update(fields)
    _write_manifest(index, m)


@pytest.mark.parametrize("clip_id, match", [
    ("x" * 200_000, "is 200000 characters; the limit is 128"),
    ("", "must not be empty"),
    ("a\x00b", "printable"),
    ("a\nb", "printable"),
    (7, "must be a string; got int"),
    (None, "must be a string; got NoneType"),
    ("squat_0", "appears twice"),
])
def test_clip_ids_follow_the_wire_rules(index: Path, clip_id, match: str) -> None:
    _edit_clip(index, id=clip_id)
    _refused(index, rf"clips\[1\]\.id .*{match}" if match != "appears twice" else match, "manifest.json")


def test_a_missing_clip_id_is_refused(index: Path) -> None:
    m = _manifest(index)
    del m["clips"][2]["id"]
    _write_manifest(index, m)
    _refused(index, r"clips\[2\]\.id must be a string", "manifest.json")


@pytest.mark.parametrize("label, match", [
    (3, "must be a string"), (["walk"], "must be a string"), ("w\x07alk", "must be printable"),
    ("y" * 129, "is 129 characters"),
])
def test_labels_are_strings_or_null(index: Path, label, match: str) -> None:
    _edit_clip(index, label=label)
    _refused(index, rf"clips\[1\]\.label {match}", "manifest.json")


@pytest.mark.parametrize("label", [None, "", "walk", "z" * 128])
def test_good_labels_load(index: Path, label) -> None:
    _edit_clip(index, label=label)
    engine = Engine.load(index)
    assert engine.clip_labels[1] == (label or None)


@pytest.mark.parametrize("duration", [0, -1.0, "3", True, float("inf")])
def test_bad_clip_durations_are_refused(index: Path, duration) -> None:
    m = _manifest(index)
    m["clips"][0]["duration_s"] = duration
    (index / "manifest.json").write_text(json.dumps(m))  # json writes inf as Infinity
    _refused(index, r"clips\[0\]\.duration_s must be null or a finite number > 0", "manifest.json")


def test_spans_with_start_after_end_are_refused(index: Path) -> None:
    def swap(a: dict) -> None:
        a["index_doc_start_s"], a["index_doc_end_s"] = a["index_doc_end_s"].copy(), a["index_doc_start_s"].copy()

    _rewrite(index, arrays=swap)
    _refused(index, r"document span\(s\) break 0 <= start_s <= end_s", "manifest.json")


def test_negative_span_is_refused(index: Path) -> None:
    def shift(a: dict) -> None:
        a["index_doc_start_s"] = a["index_doc_start_s"] - 5.0

    _rewrite(index, arrays=shift)
    _refused(index, "break 0 <= start_s", "manifest.json")


def test_negative_idf_is_refused_naming_the_manifest(index: Path) -> None:
    # Was "scoring table 'idf' must be finite and >= 0", naming no file.
    _rewrite(index, arrays=lambda a: a.update(index_idf=-a["index_idf"] - 1.0))
    _refused(index, "index_idf must be finite and >= 0", "manifest.json", engine=True)


def test_stop_words_with_postings_are_refused_naming_the_manifest(index: Path) -> None:
    # Was "stop words must have no postings ...", naming no file.
    def stop_all(a: dict) -> None:
        a["index_stop"] = np.ones_like(a["index_stop"])

    _rewrite(index, arrays=stop_all, manifest=lambda m: m["index"].update(n_stop_words=len(m["clips"])))
    _refused(index, "stop word.* have postings", "manifest.json", engine=True)


@pytest.mark.parametrize("rate", [1e9, 0.5, -30.0, "30", None, True])
def test_index_rate_out_of_the_daemon_range_is_refused(index: Path, rate) -> None:
    m = _manifest(index)
    m["index"]["rate_hz"] = rate
    _write_manifest(index, m)
    _refused(index, r"index.rate_hz must be a number in \[1, 1000\] Hz", "manifest.json", engine=True)


@pytest.mark.parametrize("key, value, match", [
    ("soft_words", 1_000_000, "build.soft_words.*must be in"),
    ("soft_words", 0, "build.soft_words.*must be in"),
    ("soft_words", -3, "build.soft_words.*must be in"),
    ("soft_words", "three", "build.soft_words.*must be an integer"),
    ("soft_words", 2.5, "build.soft_words.*must be an integer"),
    ("rate_hz", 1e9, "build.rate_hz.*must be in"),
    ("soft_width", float("nan"), "build.soft_width.*finite"),
    ("n_words", True, "build.n_words.*must be an integer"),
    ("no_such_key", 1, "build.no_such_key.*unknown key"),
])
def test_hostile_build_settings_are_refused_by_engine_load(index: Path, key: str, value, match: str) -> None:
    m = _manifest(index)
    m["config"][key] = value
    (index / "manifest.json").write_text(json.dumps(m))
    _refused(index, "build settings are refused: .*" + match, "manifest.json", engine=True)


def test_build_rate_must_agree_with_the_index_rate(index: Path) -> None:
    m = _manifest(index)
    m["config"]["rate_hz"] = 60.0
    _write_manifest(index, m)
    _refused(index, "build.rate_hz is 60.0 but index.rate_hz is 30.0", "manifest.json", engine=True)


def test_build_config_from_index_reads_both_forms() -> None:
    assert build_config_from_index({"soft_words": 2}).soft_words == 2
    assert build_config_from_index({"build": {"soft_words": 4}, "window": {"x": 1}}).soft_words == 4
    with pytest.raises(ConfigError, match="build"):
        build_config_from_index(["not", "a", "table"])


def test_a_good_index_still_loads_with_every_check(built: Path) -> None:
    engine = Engine.load(built)
    assert engine.n_clips == 3 and set(engine.clip_labels) == {"walk", "wave", "squat"}


def test_serve_refuses_a_hostile_index_in_one_line(index: Path) -> None:
    # A subprocess with a timeout: the daemon as it was served such an index (and ran on).
    _edit_clip(index, id="x" * 200_000)
    sets = ["zmq.frames=tcp://127.0.0.1:*", "zmq.results=tcp://127.0.0.1:*", "zmq.control=tcp://127.0.0.1:*",
            "osc.enabled=false"]
    cmd = [sys.executable, "-m", "motionwords.daemon.cli", "serve", "--index", str(index)]
    for item in sets:
        cmd += ["--set", item]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("serve accepted the index and kept running")
    err = [line for line in done.stderr.splitlines() if "error" in line]
    assert done.returncode == 1, done.stderr[-500:]  # a bad index: the job failed (exit 1, not usage)
    assert len(err) == 1 and "manifest.json" in err[0] and "200000 characters" in err[0] and len(err[0]) < 400
    assert "Traceback" not in done.stderr


# --------------------------------------------------------------------------- atomic writes of an index

def _save_again(directory: Path) -> None:
    loaded = load_index(directory)
    store.save_index(directory, loaded.vocabulary, loaded.index, feature_names=loaded.feature_names,
                     clips=list(loaded.clips), config=dict(loaded.config, soft_width=1.25))


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS, errno.EDQUOT])
def test_disk_full_while_writing_leaves_the_old_index_untouched(index: Path, monkeypatch, err: int) -> None:
    before = {p.name: p.read_bytes() for p in index.iterdir()}
    real_fsync = os.fsync
    calls = []

    def fsync_fails_on_second(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 2:  # the manifest's temp file: the arrays' one is already written
            raise OSError(err, os.strerror(err))
        real_fsync(fd)

    monkeypatch.setattr(store.os, "fsync", fsync_fails_on_second)
    with pytest.raises(OSError, match="cannot write the index .*nothing in place was changed") as info:
        _save_again(index)
    monkeypatch.undo()
    assert info.value.errno == err
    assert {p.name: p.read_bytes() for p in index.iterdir()} == before  # no temp file, nothing replaced
    assert Engine.load(index).n_clips == 3


def test_read_only_folder_on_replace_leaves_no_temp_file(index: Path, monkeypatch) -> None:
    def refuse(src, dst) -> None:
        raise OSError(errno.EROFS, "Read-only file system")

    before = sorted(p.name for p in index.iterdir())
    monkeypatch.setattr(store.os, "replace", refuse)
    with pytest.raises(OSError, match="Read-only file system"):
        _save_again(index)
    monkeypatch.undo()
    assert sorted(p.name for p in index.iterdir()) == before
    load_index(index)


def test_build_on_a_full_disk_exits_1_with_one_line(built: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    lib = tmp_path / "lib"
    synth.write_library(lib, [synth.ClipSpec(a, duration_s=2.0, seed=i) for i, a in enumerate(("walk", "wave"))])
    out = tmp_path / "out"

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store.os, "fsync", full)
    code = cli.main(["build", str(lib), "-o", str(out), "--quiet", "--no-cache",
                     "--set", "build.n_words=8", "--set", "build.limb_words=8", "--set", "build.root_words=4",
                     "--set", "build.n_jobs=1"])
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert code == 1
    assert len(err) == 1 and "No space left on device" in err[0] and "Traceback" not in err[0]
    assert not out.exists() or not any(out.iterdir())
