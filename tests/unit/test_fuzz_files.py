"""Property-based fuzzing of the file-level decoders (issue 9, "Bad input, systematically"): TOML
configuration, index manifests and arrays, BVH text. Every input either decodes or raises the
project's own error for that decoder (ConfigError, IndexFormatError, BvhError), never another
exception; each case runs under a deadline and the index cases under a memory bound. Example
counts are kept small (see ``FUZZ``) so the whole file runs in seconds in CI."""

from __future__ import annotations

import hashlib
import io
import json
import math
import shutil
import tracemalloc
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from motionwords.clients import synth
from motionwords.daemon.build import build_index
from motionwords.daemon.config import Config, load_config
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.bvh import format_bvh, parse_bvh
from motionwords.protocol.errors import BvhError, ConfigError, IndexFormatError

FUZZ = settings(max_examples=200, deadline=5000, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: The index cases write two files and load an index each: fewer examples.
FUZZ_INDEX = settings(FUZZ, max_examples=80)
#: Most bytes Python may allocate while one hostile index is refused (its real arrays are ~30 kB).
MAX_TRACED_BYTES = 64 << 20

# --------------------------------------------------------------------------- shared value strategies

FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e-300]))
INTS = st.one_of(st.integers(-10, 10), st.integers(-(2**70), 2**70), st.sampled_from([0, 1, 2**63, -(2**63), 10**400]))
TEXT = st.text(max_size=12)
JSON_SCALARS = st.one_of(st.none(), st.booleans(), INTS, FLOATS, TEXT)
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(TEXT, inner, max_size=4)), max_leaves=12)


# --------------------------------------------------------------------------- TOML configuration

def _toml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_scalar(v) for v in value) + "]"
    return json.dumps(value)  # a TOML basic string


_SECTIONS = {name: [f.name for f in Config.__dataclass_fields__[name].type.__dataclass_fields__.values()]
             if hasattr(Config.__dataclass_fields__[name].type, "__dataclass_fields__") else []
             for name in Config.__dataclass_fields__}
TOML_SCALARS = st.one_of(st.booleans(), INTS, FLOATS, TEXT)
TOML_VALUES = st.one_of(TOML_SCALARS, st.lists(TOML_SCALARS, max_size=3))


@st.composite
def toml_documents(draw) -> str:
    lines = []
    for section in draw(st.lists(st.one_of(st.sampled_from(sorted(_SECTIONS)), TEXT.map(json.dumps)),
                                 max_size=4, unique=True)):
        lines.append(f"[{section}]")
        known = _SECTIONS.get(section, [])
        keys = draw(st.lists(st.one_of(st.sampled_from(known), st.just("no_such_key")) if known else st.just("x"),
                             max_size=5, unique=True))
        for key in keys:
            lines.append(f"{key} = {_toml_scalar(draw(TOML_VALUES))}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@FUZZ
@given(text=toml_documents())
def test_config_loader_raises_only_config_error(scratch: Path, text: str) -> None:
    path = scratch / "c.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_config(path)
    except ConfigError:
        pass


@FUZZ
@given(raw=st.binary(max_size=200))
def test_config_loader_on_arbitrary_bytes(scratch: Path, raw: bytes) -> None:
    path = scratch / "raw.toml"
    path.write_bytes(raw)
    try:
        load_config(path)
    except ConfigError:
        pass


@FUZZ
@example(key="window.window_s", value=10**400)  # was OverflowError: int too large to convert to float
@example(key="build.rate_hz", value=-(2**1100))
@given(key=st.sampled_from([f"{s}.{k}" for s, keys in _SECTIONS.items() for k in keys] + ["x.y", "build"]),
       value=JSON_VALUES)
def test_config_overrides_raise_only_config_error(key: str, value: Any) -> None:
    try:
        load_config(None, {key: value})
    except ConfigError:
        pass


# --------------------------------------------------------------------------- index manifests and arrays

@pytest.fixture(scope="module")
def good_index(tmp_path_factory) -> Path:
    lib = tmp_path_factory.mktemp("lib")
    synth.write_library(lib, [synth.ClipSpec(a, duration_s=2.0, seed=i) for i, a in enumerate(("walk", "wave"))])
    out = tmp_path_factory.mktemp("idx") / "index"
    config = load_config(None, {"build.n_words": 8, "build.limb_words": 8, "build.root_words": 4,
                                "build.n_jobs": 1, "build.cache_dir": str(tmp_path_factory.mktemp("cache"))})
    build_index([lib], out, config.build, labels_csv=lib / "labels.csv", progress=None)
    return out


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every JSON path (tuple of keys/indices) in ``value``, the root excluded."""
    out = []
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = enumerate(value[:4])
    else:
        return out
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(_paths(v, prefix + (k,)))
    return out


def _fresh_copy(good_index: Path) -> Path:
    """The good index's two files in a scratch folder reused by every example (cheaper than a copy)."""
    scratch = good_index.parent / "scratch"
    scratch.mkdir(exist_ok=True)
    for name in ("manifest.json", "arrays.npz"):
        shutil.copyfile(good_index / name, scratch / name)
    return scratch


def _load_refusing_cleanly(directory: Path) -> None:
    tracemalloc.start()
    try:
        Engine.load(directory)
    except IndexFormatError as exc:
        assert exc.path is not None and "\n" not in str(exc)
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < MAX_TRACED_BYTES, peak


@st.composite
def manifest_edits(draw, manifest: dict) -> dict:
    edited = json.loads(json.dumps(manifest))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(edited)
        path = draw(st.sampled_from(paths))
        node = edited
        for k in path[:-1]:
            node = node[k]
        if draw(st.booleans()) and isinstance(node, dict):
            node.pop(path[-1], None)
        else:
            node[path[-1]] = draw(JSON_VALUES)
    return edited


@pytest.fixture(scope="module")
def manifest(good_index: Path) -> dict:
    return json.loads((good_index / "manifest.json").read_text())


@FUZZ_INDEX
@given(data=st.data())
def test_hostile_manifests_raise_only_index_format_error(good_index: Path, manifest: dict, data) -> None:
    edited = data.draw(manifest_edits(manifest))
    copy = _fresh_copy(good_index)
    (copy / "manifest.json").write_text(json.dumps(edited, allow_nan=True))
    _load_refusing_cleanly(copy)


@FUZZ_INDEX
@given(text=st.text(max_size=300))
def test_manifest_text_raises_only_index_format_error(good_index: Path, text: str) -> None:
    copy = _fresh_copy(good_index)
    (copy / "manifest.json").write_text(text)
    _load_refusing_cleanly(copy)


def _repin(copy: Path, manifest: dict) -> None:
    m = json.loads(json.dumps(manifest))
    m["arrays_sha256"] = hashlib.sha256((copy / "arrays.npz").read_bytes()).hexdigest()
    (copy / "manifest.json").write_text(json.dumps(m))


@FUZZ_INDEX
@given(data=st.data())
def test_damaged_arrays_raise_only_index_format_error(good_index: Path, manifest: dict, data) -> None:
    raw = bytearray((good_index / "arrays.npz").read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        kind = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        at = data.draw(st.integers(0, len(raw) - 1))
        if kind == "flip":
            raw[at] ^= data.draw(st.integers(1, 255))
        elif kind == "cut":
            del raw[at:at + data.draw(st.integers(1, 64))]
        else:
            raw[at:at] = data.draw(st.binary(min_size=1, max_size=32))
        if not raw:
            break
    copy = _fresh_copy(good_index)
    (copy / "arrays.npz").write_bytes(bytes(raw))
    _repin(copy, manifest)  # the SHA-256 agrees: only the archive checks stand in the way
    _load_refusing_cleanly(copy)


DTYPES = st.sampled_from(["<f4", "<f8", "<i4", "<i8", "|b1", "|u1", "<U4", "|O", "<c16", ">f4"])
SHAPES = st.lists(st.one_of(st.integers(0, 4), st.integers(0, 10**15)), min_size=0, max_size=4).map(tuple)


@FUZZ_INDEX
@given(data=st.data())
def test_forged_members_raise_only_index_format_error(good_index: Path, manifest: dict, data) -> None:
    """Members with forged .npy headers (huge shapes, other dtypes, objects), odd names, deflate."""
    with np.load(good_index / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    victims = set(data.draw(st.lists(st.sampled_from(sorted(arrays)), min_size=1, max_size=3)))
    buffer = io.BytesIO()
    compression = data.draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    with zipfile.ZipFile(buffer, "w", compression=compression) as zf:
        for key, a in arrays.items():
            member = io.BytesIO()
            if key in victims:
                header = {"descr": data.draw(DTYPES), "fortran_order": data.draw(st.booleans()),
                          "shape": data.draw(SHAPES)}
                np.lib.format.write_array_header_1_0(member, header)
                member.write(data.draw(st.binary(max_size=64)))
            else:
                np.lib.format.write_array(member, a)
            name = data.draw(st.sampled_from([f"{key}.npy", f"../{key}.npy", f"{key}", f"x/{key}.npy"])) \
                if key in victims else f"{key}.npy"
            zf.writestr(name, member.getvalue())
    copy = _fresh_copy(good_index)
    (copy / "arrays.npz").write_bytes(buffer.getvalue())
    _repin(copy, manifest)
    _load_refusing_cleanly(copy)


# --------------------------------------------------------------------------- BVH text

def _small_bvh() -> str:
    motion = synth.generate(synth.ClipSpec("wave", duration_s=0.2, seed=0))
    return format_bvh(motion)


GOOD_BVH = _small_bvh()
BVH_TOKENS = st.one_of(
    st.sampled_from(["HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:",
                     "Frame", "Time:", "{", "}", "6", "3", "0", "-1", "Xrotation", "Yposition", "nan", "inf",
                     "1e300", "1e-300", "1e6", "99999999999999999999", "\r", "\t", "\ufeff", "\x00", ""]),
    FLOATS.map(repr), TEXT)


@FUZZ
@given(data=st.data())
def test_mutated_bvh_raises_only_bvh_error(data) -> None:
    lines = GOOD_BVH.split("\n")
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        kind = data.draw(st.sampled_from(["token", "delete", "duplicate", "header"]))
        if kind == "token":
            words = lines[i].split(" ") or [""]
            j = data.draw(st.integers(0, len(words) - 1))
            words[j] = data.draw(BVH_TOKENS)
            lines[i] = " ".join(words)
        elif kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        else:  # the MOTION header lines, where the hostile Frame Time and Frames live
            k = next(n for n, line in enumerate(lines) if line.startswith("Frame")) if any(
                line.startswith("Frame") for line in lines) else 0
            lines[k] = data.draw(st.sampled_from(["Frames: ", "Frame Time: "])) + data.draw(BVH_TOKENS)
        if not lines:
            break
    text = "\n".join(lines)
    try:
        motion = parse_bvh(text, path="fuzz.bvh")
    except BvhError as exc:
        assert str(exc).startswith("fuzz.bvh") and "\n" not in str(exc)
        return
    assert np.isfinite(motion.values).all()
    assert 1e-6 <= motion.frame_time_s <= 1.0 and motion.n_frames * motion.frame_time_s <= 6 * 3600


@FUZZ
@given(text=st.text(max_size=400))
def test_arbitrary_text_raises_only_bvh_error(text: str) -> None:
    try:
        parse_bvh(text, path="fuzz.bvh")
    except BvhError:
        pass
