"""Library poses: every clip's 15 canonical joints, downsampled, for drawing the matched clips.

The stage view (``motionwords view``) animates each ranked library clip over its matched span;
what it draws comes from the index itself, ``poses.npz`` beside ``arrays.npz``. The file holds
two arrays: ``data`` float16 ``(n_frames_total, 15, 3)``, every clip's poses one after the
other, and ``offsets`` int64 ``(n_clips + 1,)``, clip ``i`` being ``data[offsets[i]:offsets[i+1]]``.
Poses are resampled to ``rate_hz`` (15 Hz by default, ``build.pose_rate_hz``), Y-up, in
body-size units (divided by the clip's median humerus length, the features' body size) and
shifted horizontally so the clip's first root position is at x = z = 0 (float16 then keeps
about 1 cm of precision over a 30 m walk). The manifest's ``poses`` section records the file,
its SHA-256, rate, units and the arrays' shapes and dtypes; :func:`load_poses` checks all of
it. The file is optional: an index without it serves and ranks exactly the same, and the view
then shows names and scores only. Ranking never reads it. No sockets here.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine import index_checks
from motionwords.daemon.engine.resample import resample
from motionwords.protocol import safe_files
from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.rigs import CANONICAL_JOINTS

__all__ = ["POSES_FILE", "POSE_UNITS", "PoseSet", "clip_poses", "body_size", "encode_poses", "load_poses"]

POSES_FILE = "poses.npz"
#: The arrays of poses.npz: name -> (dtype, attribute), as index_checks expects them.
_POSE_SPECS = {"data": ("float16", "data"), "offsets": ("int64", "offsets")}
POSE_UNITS = "humerus"
N_JOINTS = len(CANONICAL_JOINTS)
_SHOULDERS = (CANONICAL_JOINTS.index("l_shoulder"), CANONICAL_JOINTS.index("r_shoulder"))
_ELBOWS = (CANONICAL_JOINTS.index("l_elbow"), CANONICAL_JOINTS.index("r_elbow"))
_ROOT = CANONICAL_JOINTS.index("root")


def body_size(positions: NDArray[np.floating]) -> NDArray[np.float64]:
    """Mean upper-arm length per frame, float64 ``(n,)``, of canonical positions ``(n, 15, 3)``.

    >>> p = np.zeros((1, 15, 3)); p[0, 10] = [0.0, -0.3, 0.0]; p[0, 13] = [0.0, -0.5, 0.0]
    >>> body_size(p).round(3).tolist()
    [0.4]
    """
    pos = np.asarray(positions, dtype=np.float64)
    upper = pos[:, list(_SHOULDERS)] - pos[:, list(_ELBOWS)]
    return np.sqrt((upper * upper).sum(axis=2)).mean(axis=1)


def clip_poses(positions: NDArray[np.floating], frame_time_s: float, rate_hz: float) -> NDArray[np.float16]:
    """One clip's poses for the index: resampled, body-size units, root-relative, float16.

    Parameters
    ----------
    positions : float (n_frames, 15, 3)
        Canonical joints, Y-up, any unit, sampled every ``frame_time_s`` seconds.
    frame_time_s, rate_hz : float
        Source frame time and pose rate (> 0).

    Returns
    -------
    float16 (n_poses, 15, 3)
    """
    pos = np.asarray(positions, dtype=np.float64)
    times = np.arange(pos.shape[0], dtype=np.float64) * frame_time_s
    grid, _ = resample(pos, times, rate_hz)
    size = float(np.median(body_size(grid)))
    grid = grid / (size if size > 0 and np.isfinite(size) else 1.0)
    grid[:, :, 0] -= grid[0, _ROOT, 0]
    grid[:, :, 2] -= grid[0, _ROOT, 2]
    return np.clip(grid, -60000.0, 60000.0).astype(np.float16)


@dataclass(frozen=True, slots=True, eq=False)
class PoseSet:
    """Every clip's poses, concatenated.

    Attributes
    ----------
    rate_hz : float
        Poses per second.
    data : float16 (n_frames_total, 15, 3), read-only
    offsets : int64 (n_clips + 1,), read-only
        Clip ``i`` is ``data[offsets[i]:offsets[i + 1]]``.
    """

    rate_hz: float
    data: NDArray[np.float16]
    offsets: NDArray[np.int64]

    @classmethod
    def from_clips(cls, poses: Sequence[NDArray[np.floating]], rate_hz: float) -> PoseSet:
        lengths = [int(p.shape[0]) for p in poses]
        offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
        data = (np.concatenate([np.asarray(p, dtype=np.float16) for p in poses])
                if poses else np.zeros((0, N_JOINTS, 3), np.float16))
        return cls._checked(float(rate_hz), data, offsets, len(poses))

    @classmethod
    def _checked(cls, rate_hz: float, data: np.ndarray, offsets: np.ndarray, n_clips: int) -> PoseSet:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"pose rate must be a finite number > 0, got {rate_hz!r}")
        if data.dtype != np.float16 or data.ndim != 3 or data.shape[1:] != (N_JOINTS, 3):
            raise ValueError(f"pose data must be float16 (n, {N_JOINTS}, 3), got {data.dtype} {data.shape}")
        if offsets.dtype != np.int64 or offsets.shape != (n_clips + 1,):
            raise ValueError(f"pose offsets must be int64 ({n_clips + 1},), got {offsets.dtype} {offsets.shape}")
        if offsets[0] != 0 or offsets[-1] != data.shape[0] or bool(np.any(np.diff(offsets) < 0)):
            raise ValueError(f"pose offsets must rise from 0 to {data.shape[0]}, got "
                             f"{offsets[:3].tolist()}...{offsets[-2:].tolist()}")
        if not bool(np.isfinite(data).all()):
            raise ValueError("pose data holds NaN or infinite values")
        data.flags.writeable = False
        offsets.flags.writeable = False
        return cls(rate_hz, data, offsets)

    @property
    def n_clips(self) -> int:
        return int(self.offsets.shape[0]) - 1

    def clip(self, i: int) -> NDArray[np.float16]:
        """Clip ``i``'s poses, float16 ``(n_poses_i, 15, 3)`` (a read-only view)."""
        if not 0 <= i < self.n_clips:
            raise IndexError(f"clip {i} is not in 0..{self.n_clips - 1}")
        return self.data[self.offsets[i]:self.offsets[i + 1]]


def encode_poses(poses: PoseSet) -> tuple[bytes, dict[str, Any]]:
    """``poses.npz`` bytes and the manifest's ``poses`` section describing them."""
    buffer = io.BytesIO()
    np.savez(buffer, data=poses.data, offsets=poses.offsets)
    raw = buffer.getvalue()
    section = {"file": POSES_FILE, "sha256": hashlib.sha256(raw).hexdigest(), "rate_hz": poses.rate_hz,
               "units": POSE_UNITS, "joints": list(CANONICAL_JOINTS),
               "arrays": {"data": {"shape": list(poses.data.shape), "dtype": "float16"},
                          "offsets": {"shape": list(poses.offsets.shape), "dtype": "int64"}}}
    return raw, section


def load_poses(directory: str | Path, section: Any, n_clips: int) -> PoseSet:
    """Read and validate ``poses.npz`` as the manifest's ``poses`` section describes it.

    Checks the section's keys, the file's SHA-256, both arrays present (no others, no
    pickle) with the recorded dtype and shape, one pose list per clip, offsets rising from
    0 to the number of poses, every value finite.

    Raises
    ------
    IndexFormatError
        Naming the manifest or ``poses.npz``, for anything missing, corrupt or inconsistent.
    """
    directory = Path(directory)
    manifest_path, poses_path = str(directory / "manifest.json"), str(directory / POSES_FILE)
    if not isinstance(section, dict) or section.get("file") != POSES_FILE or section.get("units") != POSE_UNITS:
        raise IndexFormatError(f"'poses' must be an object with file {POSES_FILE!r} and units {POSE_UNITS!r}; "
                               f"got {section!r:.120}", path=manifest_path)
    rate = section.get("rate_hz")
    records = section.get("arrays")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not isinstance(records, dict):
        raise IndexFormatError("'poses' needs a numeric rate_hz and an 'arrays' object", path=manifest_path)
    # The same rules as arrays.npz (a view may open a stranger's index): a regular file,
    # sizes declared in the manifest checked before the file is read and again before each
    # member is inflated.
    def fail(message: str, where: str = manifest_path) -> IndexFormatError:
        return IndexFormatError(message, path=where)

    nbytes = index_checks.declared_nbytes(records, _POSE_SPECS, fail)
    try:
        raw = safe_files.read_regular(poses_path, nbytes + index_checks.NPZ_OVERHEAD_BYTES * len(_POSE_SPECS))
    except OSError as exc:
        raise IndexFormatError(f"cannot read the poses file: {exc.strerror or exc}", path=poses_path) from exc
    digest = hashlib.sha256(raw).hexdigest()
    if digest != section.get("sha256"):
        raise IndexFormatError(f"SHA-256 is {digest}, the manifest records {section.get('sha256')!r}",
                               path=poses_path)
    arrays = index_checks.read_npz(raw, records, _POSE_SPECS, fail, poses_path)
    data, offsets = arrays["data"], arrays["offsets"]
    for name, a in (("data", data), ("offsets", offsets)):
        record = records.get(name)
        if not isinstance(record, dict) or record.get("shape") != list(a.shape) or record.get("dtype") != str(a.dtype):
            raise IndexFormatError(f"poses array {name} is {a.dtype} {list(a.shape)}; the manifest records "
                                   f"{record!r:.80}", path=poses_path)
    try:
        return PoseSet._checked(float(rate), data, offsets, n_clips)
    except ValueError as exc:
        raise IndexFormatError(f"{exc} (the index has {n_clips} clips)", path=poses_path) from exc
