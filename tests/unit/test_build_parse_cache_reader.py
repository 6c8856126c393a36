"""The parse cache's own ``.npz`` reader (``parse_cache.stored_members``) gives what ``np.load`` gives.

Every array of an entry comes back with ``np.load``'s dtype, shape, memory order, bytes and
writability; a flipped byte anywhere in a member is caught by its CRC-32; an archive laid out
otherwise (compressed) is left to ``np.load``, with the same result through ``read_entry``.
"""

from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

from motionwords.daemon import parse_cache


def _entry(rng: np.random.Generator, fortran: bool, features: bool) -> dict[str, np.ndarray]:
    positions = rng.normal(size=(int(rng.integers(2, 60)), 15, 3)).astype(np.float32)
    arrays = {"positions": np.asfortranarray(positions) if fortran else positions,
              "frame_time_s": np.float64(1 / 120), "rig": np.str_("mixamo"), "up": np.str_("y"),
              "n_source_frames": np.int64(positions.shape[0])}
    if features:
        arrays.update(features=rng.normal(size=(9, 41)).astype(np.float32),
                      poses=rng.normal(size=(4, 15, 3)).astype(np.float16), feature_settings=np.str_('{"a": 1}'))
    return arrays


def _np_load(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.mark.parametrize("fortran", [False, True])
@pytest.mark.parametrize("features", [False, True])
def test_members_are_np_loads(tmp_path: Path, fortran: bool, features: bool) -> None:
    rng = np.random.default_rng(int(fortran) * 2 + int(features))
    path = tmp_path / "e.npz"
    assert parse_cache.write_entry(path, _entry(rng, fortran, features))
    data = path.read_bytes()
    ours = parse_cache.stored_members(bytearray(data))
    theirs = _np_load(data)
    assert ours is not None and list(ours) == list(theirs)
    for key, a in ours.items():
        b = theirs[key]
        assert (a.dtype, a.shape, a.flags.c_contiguous, a.flags.f_contiguous, a.flags.writeable) == (
            b.dtype, b.shape, b.flags.c_contiguous, b.flags.f_contiguous, b.flags.writeable), key
        assert a.tobytes() == b.tobytes() and a.tobytes(order="A") == b.tobytes(order="A"), key
    back = parse_cache.read_entry(path)
    assert back is not None and back.keys() == theirs.keys()


def test_every_flipped_member_byte_is_caught(tmp_path: Path) -> None:
    path = tmp_path / "e.npz"
    parse_cache.write_entry(path, _entry(np.random.default_rng(5), True, True))
    data = path.read_bytes()
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        infos = archive.infolist()
    for info in infos:  # one byte inside each member's data (after its local header, name and extra field)
        name_len, extra_len = struct.unpack_from("<HH", data, info.header_offset + 26)
        at = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
        flipped = bytearray(data)
        flipped[at] ^= 0x10
        with pytest.raises((zipfile.BadZipFile, ValueError)):
            parse_cache.stored_members(flipped)
        path.write_bytes(bytes(flipped))
        assert parse_cache.read_entry(path) is None and not path.exists()


def test_a_compressed_archive_is_read_by_np_load(tmp_path: Path) -> None:
    arrays = _entry(np.random.default_rng(6), False, True)
    path = tmp_path / "e.npz"
    np.savez_compressed(path, **arrays)
    assert parse_cache.stored_members(bytearray(path.read_bytes())) is None
    back = parse_cache.read_entry(path)
    assert back is not None
    for key, value in arrays.items():
        assert np.asarray(value).tobytes() == back[key].tobytes()
