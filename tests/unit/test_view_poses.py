"""Library poses in the index (daemon/engine/poses.py): made, saved, validated on load, optional."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.poses import POSES_FILE, PoseSet, body_size, clip_poses
from motionwords.daemon.engine.store import load_index, save_index
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import IndexFormatError

N_FEATURES = 6


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    feats = [rng.normal(size=(int(n), N_FEATURES)) for n in (30, 40, 25)]
    vocab = Vocabulary(n_words=6, seed=0, n_init=1).fit(np.concatenate(feats))
    words = [vocab.transform(f) for f in feats]
    docs = make_documents([len(w) for w in words], rate_hz=30.0, segment_window_s=0.5, segment_hop_s=0.25)
    return vocab, MotionIndex(stop_share=0.8).fit(words, 6, docs, rate_hz=30.0)


def _pose_stream(n: int, humerus: float, seed: int) -> np.ndarray:
    """A canonical pose sequence (n, 15, 3) whose upper arms are ``humerus`` long, walking along x."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(n, 15, 3))
    for shoulder, elbow in ((9, 10), (12, 13)):
        d = rng.normal(size=(n, 3))
        pos[:, elbow] = pos[:, shoulder] + humerus * d / np.linalg.norm(d, axis=1, keepdims=True)
    return pos + np.array([5.0, 0.0, -3.0]) + np.linspace(0, 2, n)[:, None, None] * np.array([1.0, 0, 0])


def _save(directory: Path, model, poses: PoseSet | None) -> Path:
    vocab, index = model
    clips = [{"id": f"c{i}", "label": "walk", "duration_s": 1.0} for i in range(index.n_clips_)]
    return save_index(directory, vocab, index, feature_names=[f"f{i}" for i in range(N_FEATURES)], clips=clips,
                      config={}, poses=poses)


def _poses(n_clips: int = 3) -> PoseSet:
    return PoseSet.from_clips([clip_poses(_pose_stream(60 + 10 * i, 0.3, i), 1 / 60, 15.0)
                               for i in range(n_clips)], 15.0)


def test_clip_poses_are_resampled_body_size_units_root_relative_float16():
    pos = _pose_stream(120, humerus=0.3, seed=1)  # 2 s at 60 Hz, any unit (here 0.3 per humerus)
    poses = clip_poses(pos, 1 / 60, 15.0)
    assert poses.dtype == np.float16 and poses.shape == (30, 15, 3)  # 0..1.98 s at 15 Hz
    np.testing.assert_allclose(body_size(poses.astype(np.float64)), 1.0, atol=6e-3)  # float16: ~3 digits
    assert poses[0, 0, 0] == 0 and poses[0, 0, 2] == 0  # first root position at x = z = 0
    # Heights stay absolute (a jump or a crouch shows), in humerus units.
    np.testing.assert_allclose(poses[0, :, 1], pos[0, :, 1] / 0.3, atol=2e-2)


def test_round_trip_through_the_index(tmp_path, model):
    poses = _poses()
    directory = _save(tmp_path / "idx", model, poses)
    assert (directory / POSES_FILE).is_file()
    assert load_index(directory).poses is None  # the daemon's load never reads them
    loaded = load_index(directory, poses=True).poses
    assert loaded.rate_hz == 15.0 and loaded.n_clips == 3
    for i in range(3):
        np.testing.assert_array_equal(loaded.clip(i), poses.clip(i))
    assert not loaded.data.flags.writeable


def test_an_index_without_poses_loads_and_ranks_the_same(tmp_path, model):
    with_poses = load_index(_save(tmp_path / "a", model, _poses()), poses=True)
    without = load_index(_save(tmp_path / "b", model, None), poses=True)
    assert without.poses is None and not (tmp_path / "b" / POSES_FILE).exists()
    assert with_poses.manifest["arrays_sha256"] == without.manifest["arrays_sha256"]  # same index version


def test_poses_must_cover_every_clip(tmp_path, model):
    with pytest.raises(ValueError, match="poses hold 2 clips; the index 3"):
        _save(tmp_path / "idx", model, _poses(2))


def _tamper(directory: Path, **arrays) -> None:
    """Rewrite poses.npz with ``arrays`` and record them honestly in the manifest (sha, shapes)."""
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    raw = buffer.getvalue()
    (directory / POSES_FILE).write_bytes(raw)
    manifest = json.loads((directory / "manifest.json").read_text())
    manifest["poses"]["sha256"] = hashlib.sha256(raw).hexdigest()
    manifest["poses"]["arrays"] = {k: {"shape": list(a.shape), "dtype": str(a.dtype)} for k, a in arrays.items()}
    (directory / "manifest.json").write_text(json.dumps(manifest))


# A dtype or an array list the format does not allow is refused at the manifest, before
# poses.npz is read (the checks arrays.npz gets); the others at poses.npz.
@pytest.mark.parametrize("case, match, where", [
    ("nan", "NaN or infinite", POSES_FILE),
    ("dtype", "float16", "manifest.json"),
    ("shape", r"\(n, 15, 3\)", POSES_FILE),
    ("offsets", "rise from 0", POSES_FILE),
    ("n_offsets", r"int64 \(4,\)", POSES_FILE),
    ("extra_array", "must list exactly \\['data', 'offsets'\\]", "manifest.json"),
])
def test_bad_poses_are_refused_naming_the_file(tmp_path, model, case, match, where):
    directory = _save(tmp_path / "idx", model, _poses())
    good = load_index(directory, poses=True).poses
    data, offsets = np.array(good.data), np.array(good.offsets)
    arrays = {"data": data, "offsets": offsets}
    if case == "nan":
        data[3, 2, 1] = np.nan
    elif case == "dtype":
        arrays["data"] = data.astype(np.float32)
    elif case == "shape":
        arrays["data"] = data[:, :14]
    elif case == "offsets":
        offsets[1], offsets[2] = offsets[2], offsets[1]
    elif case == "n_offsets":
        arrays["offsets"] = offsets[:-1]
    else:
        arrays["pickle_me"] = np.zeros(2)
    _tamper(directory, **arrays)
    with pytest.raises(IndexFormatError, match=match) as info:
        load_index(directory, poses=True)
    assert where in str(info.value)
    load_index(directory)  # the daemon, which never reads them, still loads the index


def test_a_corrupt_or_missing_poses_file_is_refused(tmp_path, model):
    directory = _save(tmp_path / "idx", model, _poses())
    raw = bytearray((directory / POSES_FILE).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (directory / POSES_FILE).write_bytes(bytes(raw))
    with pytest.raises(IndexFormatError, match="SHA-256"):
        load_index(directory, poses=True)
    (directory / POSES_FILE).unlink()
    with pytest.raises(IndexFormatError, match="cannot read the poses file"):
        load_index(directory, poses=True)
    manifest = json.loads((directory / "manifest.json").read_text())
    manifest["poses"]["units"] = "metres"
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(IndexFormatError, match="units 'humerus'"):
        load_index(directory, poses=True)


def test_a_fifo_or_oversized_poses_file_is_refused_without_reading_it(tmp_path, model):
    # poses.npz used to be read whole with Path.read_bytes: a FIFO there hung the view.
    directory = _save(tmp_path / "idx", model, _poses())
    path = directory / POSES_FILE
    size = path.stat().st_size
    path.unlink()
    os.mkfifo(path)
    with pytest.raises(IndexFormatError, match="cannot read the poses file") as info:
        load_index(directory, poses=True)
    assert POSES_FILE in str(info.value)
    path.unlink()
    path.write_bytes(b"\0" * (size + (1 << 20)))  # far more than the manifest declares
    with pytest.raises(IndexFormatError, match="cannot read the poses file"):
        load_index(directory, poses=True)
