"""The stage view's library: an index's clip records and drawing poses, as the page fetches them.

:class:`Library` holds what ``motionwords view`` serves at ``/api/library`` and
``/api/clip/<n>`` (SPEC.md section 13): each clip's id, label and duration and, when the
index has them (``daemon/engine/poses.py``), its poses. :func:`load_library` reads them with
the index's own validation (``store.load_index(path, poses=True)``). No sockets here.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["CLIP_DECIMALS", "Library", "load_library"]

#: Decimals of library pose coordinates sent to the page (body-size units).
CLIP_DECIMALS = 3


@dataclass(frozen=True, eq=False)  # hashed by identity: clip_json caches per Library
class Library:
    """What the page needs of an index: clip records and, when the index has them, poses."""

    path: str
    version: str
    clips: tuple[dict[str, Any], ...]
    poses: Any  # motionwords.daemon.engine.poses.PoseSet or None

    def summary(self) -> dict[str, Any]:
        return {"path": self.path, "version": self.version, "n_clips": len(self.clips),
                "has_poses": self.poses is not None,
                "pose_rate_hz": None if self.poses is None else self.poses.rate_hz}

    def clips_json(self) -> dict[str, Any]:
        return {**self.summary(), "clips": [
            {"clip": i, "name": str(c.get("id", i)), "label": c.get("label"), "duration_s": c.get("duration_s")}
            for i, c in enumerate(self.clips)]}

    @functools.lru_cache(maxsize=512)  # noqa: B019 - a Library lives as long as the server
    def clip_json(self, i: int) -> bytes:
        """One clip's poses as JSON bytes: ``pos`` is the flat list of n_poses x 15 x 3 numbers."""
        if not 0 <= i < len(self.clips):
            raise KeyError(i)
        record = self.clips[i]
        out: dict[str, Any] = {"clip": i, "name": str(record.get("id", i)), "label": record.get("label"),
                               "duration_s": record.get("duration_s"), "rate_hz": None, "n_poses": 0, "pos": []}
        if self.poses is not None:
            poses = self.poses.clip(i).astype("float64").round(CLIP_DECIMALS)
            out.update(rate_hz=self.poses.rate_hz, n_poses=int(poses.shape[0]), pos=poses.ravel().tolist())
        return json.dumps(out, separators=(",", ":")).encode("utf-8")


def load_library(path: str | Path) -> Library:
    """Load an index's clip records and poses (IndexFormatError when it does not validate)."""
    from motionwords.daemon.engine.store import load_index

    loaded = load_index(path, poses=True)
    version = str(loaded.manifest.get("arrays_sha256", ""))[:12] or "unknown"
    return Library(str(path), version, tuple(loaded.clips), loaded.poses)
