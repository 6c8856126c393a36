"""Index directory persistence: round trip, atomic replace, and refusal of every corruption."""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from motionwords.daemon.engine import store
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.store import FORMAT_VERSION, load_index, save_index
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import IndexFormatError

N_FEATURES = 6
FEATURE_NAMES = [f"f{i}" for i in range(N_FEATURES)]


@pytest.fixture(scope="module")
def model() -> tuple[Vocabulary, MotionIndex, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    clip_features = [rng.normal(size=(int(n), N_FEATURES)) for n in rng.integers(20, 50, size=5)]
    vocab = Vocabulary(n_words=8, seed=0, n_init=1).fit(np.concatenate(clip_features))
    clip_words = [vocab.transform(f) for f in clip_features]
    docs = make_documents([len(w) for w in clip_words], rate_hz=30.0, segment_window_s=0.5,
                          segment_hop_s=0.25)
    index = MotionIndex(stop_share=0.8).fit(clip_words, 8, docs, rate_hz=30.0)
    return vocab, index, clip_words


def _clips(n: int) -> list[dict[str, Any]]:
    return [{"id": f"c{i}", "file": f"clip{i}.bvh", "sha256": "0" * 64, "label": "walk",
             "n_frames": 30 + i, "duration_s": 1.0 + i / 30, "rig": "cmu"} for i in range(n)]


@pytest.fixture()
def saved(tmp_path: Path, model) -> Path:
    vocab, index, _ = model
    return save_index(tmp_path / "idx", vocab, index, feature_names=FEATURE_NAMES,
                      clips=_clips(index.n_clips_), config={"vocabulary": {"n_words": 8}},
                      extra={"note": "test"})


def _rewrite(directory: Path, *, arrays: Callable[[dict], None] | None = None,
             manifest: Callable[[dict], None] | None = None, fix_sha: bool = True) -> None:
    """Edit an index directory's arrays and/or manifest in place, re-pinning the SHA-256."""
    m = json.loads((directory / "manifest.json").read_text())
    if arrays is not None:
        with np.load(directory / "arrays.npz") as npz:
            a = {k: npz[k] for k in npz.files}
        arrays(a)
        buffer = io.BytesIO()
        np.savez(buffer, **a)
        (directory / "arrays.npz").write_bytes(buffer.getvalue())
    if fix_sha:
        m["arrays_sha256"] = hashlib.sha256((directory / "arrays.npz").read_bytes()).hexdigest()
    if manifest is not None:
        manifest(m)
    (directory / "manifest.json").write_text(json.dumps(m))


def _refused(directory: Path, match: str, file: str) -> IndexFormatError:
    with pytest.raises(IndexFormatError, match=match) as info:
        load_index(directory)
    assert info.value.path == str(directory / file)
    return info.value


def test_round_trip_arrays_hits_and_metadata(saved: Path, model) -> None:
    vocab, index, clip_words = model
    loaded = load_index(saved)
    assert loaded.vocabulary.n_blocks == 1 and loaded.vocabulary.is_plain
    for name in ("shift_", "scale_", "centroids_"):
        np.testing.assert_array_equal(getattr(loaded.vocabulary.vocabularies[0], name), getattr(vocab, name))
    for name in ("idf_", "stop_", "indptr_", "docs_", "weights_", "doc_clip_", "doc_start_s_", "doc_end_s_"):
        a, b = getattr(loaded.index, name), getattr(index, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b)
    assert (loaded.index.n_clips_, loaded.index.n_docs_, loaded.index.rate_hz_) == (5, index.n_docs_, 30.0)
    assert loaded.index.stop_share == 0.8 and loaded.vocabulary.vocabularies[0].scaling == "zscore"
    for words in clip_words:
        assert loaded.index.query(words[:10], top_k=None) == index.query(words[:10], top_k=None)
    assert loaded.feature_names == tuple(FEATURE_NAMES)
    assert loaded.clips == tuple(_clips(5))
    assert loaded.config == {"vocabulary": {"n_words": 8}}
    m = loaded.manifest
    assert m["format"] == "motionwords-index" and m["format_version"] == FORMAT_VERSION == 2
    assert m["extra"] == {"note": "test"} and isinstance(m["tool_version"], str)
    assert m["arrays_sha256"] == hashlib.sha256((saved / "arrays.npz").read_bytes()).hexdigest()
    assert m["arrays"]["index_weights"] == {"shape": [int(index.docs_.shape[0])], "dtype": "float32"}
    assert sorted(p.name for p in saved.iterdir()) == ["arrays.npz", "manifest.json"]


def test_npz_is_pickle_free(saved: Path) -> None:
    with np.load(saved / "arrays.npz", allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


def test_crash_between_the_two_replaces_is_detected(saved: Path, model, monkeypatch) -> None:
    vocab, index, _ = model
    real_replace = os.replace
    calls: list[str] = []

    def crash_on_manifest(src, dst):
        calls.append(Path(dst).name)
        if Path(dst).name == "manifest.json":
            raise OSError("simulated crash")
        real_replace(src, dst)

    other = MotionIndex(stop_share=1.0).fit([np.arange(8)] * 5, 8, make_documents(
        [8] * 5, rate_hz=30.0, segment_window_s=None, segment_hop_s=1), rate_hz=30.0)
    monkeypatch.setattr(store.os, "replace", crash_on_manifest)
    with pytest.raises(OSError, match="simulated"):
        save_index(saved, vocab, other, feature_names=FEATURE_NAMES, clips=_clips(5), config={})
    monkeypatch.undo()
    assert calls == ["arrays.npz", "manifest.json"]  # arrays first, manifest last
    assert sorted(p.name for p in saved.iterdir()) == ["arrays.npz", "manifest.json"]  # temp removed
    _refused(saved, "SHA-256", "arrays.npz")


def test_save_validates_metadata(tmp_path: Path, model) -> None:
    vocab, index, _ = model
    kwargs = dict(feature_names=FEATURE_NAMES, clips=_clips(5), config={})
    with pytest.raises(ValueError, match="feature_names"):
        save_index(tmp_path, vocab, index, **{**kwargs, "feature_names": FEATURE_NAMES[:-1]})
    with pytest.raises(ValueError, match="clips"):
        save_index(tmp_path, vocab, index, **{**kwargs, "clips": _clips(4)})
    with pytest.raises(ValueError, match="JSON"):
        save_index(tmp_path, vocab, index, **{**kwargs, "config": {"x": object()}})
    with pytest.raises(ValueError, match="fitted"):
        save_index(tmp_path, Vocabulary(), index, **kwargs)
    assert not (tmp_path / "manifest.json").exists()


# ------------------------------------------------------------------ corruption


def test_missing_directory_or_manifest(tmp_path: Path) -> None:
    _refused(tmp_path, "cannot read the manifest", "manifest.json")


def test_missing_arrays_file(saved: Path) -> None:
    (saved / "arrays.npz").unlink()
    _refused(saved, "cannot read the arrays file", "arrays.npz")


def test_truncated_npz_sha_mismatch(saved: Path) -> None:
    data = (saved / "arrays.npz").read_bytes()
    (saved / "arrays.npz").write_bytes(data[: len(data) // 2])
    _refused(saved, "SHA-256", "arrays.npz")


def test_truncated_npz_with_matching_sha(saved: Path) -> None:
    # Even with the manifest re-pinned to the damaged file, the zip parser's error is translated.
    data = (saved / "arrays.npz").read_bytes()
    (saved / "arrays.npz").write_bytes(data[: len(data) // 2])
    _rewrite(saved)
    _refused(saved, "cannot read the arrays", "arrays.npz")


def test_flipped_byte_sha_mismatch(saved: Path) -> None:
    data = bytearray((saved / "arrays.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (saved / "arrays.npz").write_bytes(bytes(data))
    _refused(saved, "SHA-256", "arrays.npz")


@pytest.mark.parametrize("version", [3, 0, "1", True, None])
def test_other_format_version_refused(saved: Path, version) -> None:
    _rewrite(saved, manifest=lambda m: m.update(format_version=version))
    _refused(saved, "format_version", "manifest.json")


def test_other_format_name_refused(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m.update(format="something-else"))
    _refused(saved, "format is 'something-else'", "manifest.json")


@pytest.mark.parametrize("text, match", [(b"{not json", "not valid UTF-8 JSON"),
                                         (b"\xff\xfe\x00", "not valid UTF-8 JSON"),
                                         (b"[" * 100_000, "not valid UTF-8 JSON"),
                                         (b"[1, 2]", "JSON object")])
def test_non_json_manifest(saved: Path, text: bytes, match: str) -> None:
    (saved / "manifest.json").write_bytes(text)
    _refused(saved, match, "manifest.json")


def test_missing_array(saved: Path) -> None:
    _rewrite(saved, arrays=lambda a: a.pop("index_weights"))
    _refused(saved, r"missing \['index_weights'\]", "arrays.npz")


def test_unexpected_object_array_injected(saved: Path) -> None:
    def inject(a: dict) -> None:
        a["evil"] = np.array([{"x": 1}], dtype=object)

    _rewrite(saved, arrays=inject)
    _refused(saved, r"unexpected \['evil'\]", "arrays.npz")


def test_object_array_in_place_of_a_real_one(saved: Path) -> None:
    # The manifest still records float32, so the member's .npy header gives it away
    # before numpy is asked to read it (allow_pickle=False would stop it there too).
    def inject(a: dict) -> None:
        a["index_weights"] = np.array([None] * a["index_weights"].shape[0], dtype=object)

    _rewrite(saved, arrays=inject)
    _refused(saved, "index_weights has shape .* dtype object in its .npy header", "arrays.npz")
    # A manifest edited to agree is refused by the format's dtype table.
    _rewrite(saved, manifest=lambda m: m["arrays"]["index_weights"].update(dtype="object"))
    _refused(saved, "index_weights has dtype object in the manifest; the format requires float32", "manifest.json")


def test_wrong_dtype_even_when_the_manifest_agrees(saved: Path) -> None:
    _rewrite(saved, arrays=lambda a: a.update(index_docs=a["index_docs"].astype(np.int64)),
             manifest=lambda m: m["arrays"]["index_docs"].update(dtype="int64"))
    _refused(saved, "index_docs has dtype int64.*requires int32", "manifest.json")


def test_dtype_disagreeing_with_the_manifest(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m["arrays"]["index_idf"].update(dtype="float32"))
    _refused(saved, "index_idf has dtype float32 in the manifest; the format requires float64", "manifest.json")


def test_shape_disagreeing_with_the_manifest(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m["arrays"]["vocabulary_centroids"].update(shape=[8, 7]))
    _refused(saved, r"vocabulary_centroids has shape \[8, 6\]", "arrays.npz")


def test_shape_inconsistent_across_arrays(saved: Path) -> None:
    def shorten(a: dict) -> None:
        a["index_idf"] = a["index_idf"][:-1]

    _rewrite(saved, arrays=shorten, manifest=lambda m: m["arrays"]["index_idf"].update(shape=[7]))
    _refused(saved, "index_idf has shape", "manifest.json")


def test_posting_id_out_of_range(saved: Path) -> None:
    def corrupt(a: dict) -> None:
        a["index_docs"][0] = a["index_doc_clip"].shape[0]

    _rewrite(saved, arrays=corrupt)
    _refused(saved, "posting document ids", "manifest.json")


def test_indptr_not_ending_at_nnz(saved: Path) -> None:
    _rewrite(saved, arrays=lambda a: a["index_indptr"].__setitem__(-1, a["index_indptr"][-1] + 1))
    _refused(saved, "indptr", "manifest.json")


def test_doc_clip_out_of_range(saved: Path) -> None:
    _rewrite(saved, arrays=lambda a: a["index_doc_clip"].__setitem__(0, 5))
    _refused(saved, "doc_clip", "manifest.json")


def test_non_finite_weights(saved: Path) -> None:
    _rewrite(saved, arrays=lambda a: a["index_weights"].__setitem__(0, np.nan))
    _refused(saved, "non-finite", "manifest.json")


def test_feature_names_disagree_with_centroids(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m["feature_names"].pop())
    _refused(saved, "reads column 5; 5 feature names", "manifest.json")


def test_clip_records_disagree_with_n_clips(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m["clips"].pop())
    _refused(saved, "n_clips=5 but 4 clip records", "manifest.json")


@pytest.mark.parametrize("key, value, match", [
    ("vocabulary", [], "'vocabulary' must be an object"),
    ("config", "x", "'config' must be an object"),
    ("arrays", {}, "'arrays' must list exactly"),
])
def test_malformed_manifest_sections(saved: Path, key: str, value, match: str) -> None:
    _rewrite(saved, manifest=lambda m: m.update({key: value}))
    _refused(saved, match, "manifest.json")


@pytest.mark.parametrize("section, key, value", [
    ("block", "scaling", "minmax"), ("block", "n_words", 9), ("block", "seed", None),
    ("index", "rate_hz", None), ("index", "stop_share", 2.0), ("index", "idf", "smooth"),
])
def test_bad_model_parameters(saved: Path, section: str, key: str, value) -> None:
    def edit(m):
        (m["vocabulary"]["blocks"][0] if section == "block" else m[section]).update({key: value})
    _rewrite(saved, manifest=edit)
    _refused(saved, "index.rate_hz must be a number" if key == "rate_hz" else "inconsistent index", "manifest.json")


def test_vocabulary_word_count_must_match_the_centroids(saved: Path) -> None:
    _rewrite(saved, manifest=lambda m: m["vocabulary"].update(n_words=9))
    _refused(saved, "n_words=9 disagrees with the centroids", "manifest.json")


@pytest.mark.parametrize("block, match", [
    ({"columns": [0, 9]}, "reads column 9"), ({"columns": [2, 1]}, "ascending"),
    ({"columns": "0-5"}, "columns must be a list"), ({"weight": -1.0}, "weight must be finite and > 0"),
    ({"weight": True}, "weight must be finite and > 0"), ({"name": ""}, "non-empty name"),
    ({"columns": [0, 1, 2]}, "block 'all' lists 3 columns"),
])
def test_bad_vocabulary_blocks(saved: Path, block: dict, match: str) -> None:
    _rewrite(saved, manifest=lambda m: m["vocabulary"]["blocks"][0].update(block))
    _refused(saved, match, "manifest.json")


def _as_version_1(m: dict) -> None:
    # A version 1 manifest had the Vocabulary parameters at the top of "vocabulary" and no blocks.
    block = m["vocabulary"].pop("blocks")[0]
    m["vocabulary"].update({k: block[k] for k in ("scaling", "seed", "max_fit_frames", "n_init")})
    m["format_version"] = 1


def test_version_1_index_still_loads_as_one_vocabulary(saved: Path, model) -> None:
    _rewrite(saved, manifest=_as_version_1)
    loaded = load_index(saved)
    vocab, index, clip_words = model
    assert loaded.vocabulary.is_plain and loaded.vocabulary.n_words == 8
    np.testing.assert_array_equal(loaded.vocabulary.transform(np.ones((2, N_FEATURES)))[:, 0],
                                  vocab.transform(np.ones((2, N_FEATURES))))


def test_version_1_index_without_feature_names_is_refused(saved: Path) -> None:
    def to_v1(m):
        _as_version_1(m)
        m["feature_names"] = []
    _rewrite(saved, manifest=to_v1)
    _refused(saved, "'feature_names' is empty", "manifest.json")


def test_several_vocabularies_round_trip(tmp_path: Path, model) -> None:
    from motionwords.daemon.engine.vocabularies import Block, fit_vocabulary_set

    rng = np.random.default_rng(1)
    x = rng.normal(size=(120, N_FEATURES))
    blocks = [Block("all", tuple(range(N_FEATURES))), Block("head", (0, 1, 2), 0.5), Block("tail", (4, 5), 2.0)]
    vset = fit_vocabulary_set(x, blocks, [8, 5, 4], seed=0)
    words, weights = vset.transform_soft(x, 2)
    docs = make_documents([60, 60], rate_hz=30.0, segment_window_s=None, segment_hop_s=1.0)
    index = MotionIndex(stop_share=0.9).fit([words[:60], words[60:]], vset.n_words, docs, 30.0,
                                            clip_weights=[weights[:60], weights[60:]])
    path = save_index(tmp_path / "multi", vset, index, feature_names=FEATURE_NAMES, clips=_clips(2), config={})
    loaded = load_index(path)
    assert [b.name for b in loaded.vocabulary.blocks] == ["all", "head", "tail"]
    assert [b.weight for b in loaded.vocabulary.blocks] == [1.0, 0.5, 2.0]
    assert loaded.vocabulary.n_words == 17 and not loaded.vocabulary.is_plain
    w2, q2 = loaded.vocabulary.transform_soft(x, 2)
    np.testing.assert_array_equal(w2, words)
    np.testing.assert_array_equal(q2, weights)
    with np.load(path / "arrays.npz", allow_pickle=False) as npz:
        assert {"vocabulary1_centroids", "vocabulary2_shift"} <= set(npz.files)
    # One block's arrays missing: refused, naming what is missing.
    _rewrite(path, arrays=lambda a: a.pop("vocabulary2_scale"),
             manifest=lambda m: m["arrays"].pop("vocabulary2_scale"))
    _refused(path, "must list exactly", "manifest.json")
