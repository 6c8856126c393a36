"""A loaded index ready for live and offline use: :class:`Engine`.

One :class:`Engine` is what every user of an index directory goes through (``serve`` and
its reloads, ``query``, ``tag``, the evaluation workers): the vocabularies and the index as
the build fitted them, the scoring tables derived from them once, the clips' names, labels
and durations, and how words are assigned (``soft_words``, ``soft_width``). It is shared
read-only by every stream. Reading and checking the files is ``store.py``'s; this adds the
checks across them (feature table, build settings, rates) and the comparison of two indexes
for a reload (:meth:`Engine.same_words`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.config import build_config_from_index
from motionwords.daemon.engine.assign import WordAssigner
from motionwords.daemon.engine.features import FEATURE_NAMES
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.order import OrderReranker
from motionwords.daemon.engine.order_store import load_order
from motionwords.daemon.engine.root_smoothing import smooth_frames
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.engine.store import MANIFEST_FILE, load_index
from motionwords.daemon.engine.vocabularies import VocabularySet
from motionwords.protocol.errors import ConfigError, IndexFormatError

__all__ = ["Engine"]


@dataclass(frozen=True, eq=False)
class Engine:
    """A loaded index ready for live use; shared read-only by every stream.

    Attributes
    ----------
    vocabulary, index
        As fitted by the build.
    tables : ScoringTables
        The index's arrays for incremental scoring.
    clip_names, clip_labels : tuple
        Per clip id and label (label None when the library had none).
    rate_hz : float
        Analysis rate the index was built at.
    path, version : str
        Where it was loaded from and a short content id (sha256 of its arrays).
    clips : tuple of dict
        The manifest's per-clip metadata (id, file, sha256, label, duration_s...).
    build_config : dict
        The build settings the index was made with.
    soft_words, soft_width
        How the build assigned words (see the attributes below); the live path does the same.
    """

    vocabulary: VocabularySet
    index: MotionIndex
    tables: ScoringTables
    clip_names: tuple[str, ...]
    clip_labels: tuple[str | None, ...]
    rate_hz: float
    path: str
    version: str
    clip_durations_s: tuple[float | None, ...] = ()
    clips: tuple[dict[str, Any], ...] = ()
    build_config: dict[str, Any] = field(default_factory=dict)
    #: Words per frame and block (1: hard assignment) and the soft weights' width, as the
    #: build counted the documents (``build.soft_words``, ``build.soft_width``).
    soft_words: int = 1
    soft_width: float = 1.5
    #: The order re-ranker of the live window (``engine/order.py``), from the index's
    #: ``order.npz`` when the build wrote one (``rerank.method = "order"``), else None.
    order: OrderReranker | None = None
    #: Frames the live path averages the root-motion columns over, as the build did
    #: (``build.root_smooth_s``, ``engine/root_smoothing.py``; 1 = per frame).
    root_smooth_frames: int = 1

    @classmethod
    def load(cls, path: str | Path) -> Engine:
        """Load and validate an index directory (raises IndexFormatError naming the file).

        The one place every user of an index goes through (``serve``, reload, ``query``,
        ``tag``): :func:`~motionwords.daemon.engine.store.load_index` checks the files,
        arrays and clip records (``engine/index_checks.py``); here the feature table and
        the recorded build settings (``config.build_config_from_index``: the ``[build]``
        rules, e.g. ``soft_words`` an int in 1..16, ``rate_hz`` in 1..1000 and equal to
        the index's) are checked, and the scoring tables built.
        """
        loaded = load_index(path)
        manifest_path = str(Path(path) / MANIFEST_FILE)
        if tuple(loaded.feature_names) != tuple(FEATURE_NAMES):
            raise IndexFormatError(
                f"the index was built with {len(loaded.feature_names)} features "
                f"({', '.join(loaded.feature_names[:3])}, ...); this version computes {len(FEATURE_NAMES)} "
                f"({', '.join(FEATURE_NAMES[:3])}, ...): rebuild the index with `motionwords build`",
                path=str(path))
        try:
            build = build_config_from_index(loaded.config)
        except ConfigError as exc:
            raise IndexFormatError(f"the index's build settings are refused: {exc}", path=manifest_path) from exc
        section = loaded.config.get("build")
        recorded = section if isinstance(section, dict) else loaded.config
        if "rate_hz" in recorded and build.rate_hz != float(loaded.index.rate_hz_):
            raise IndexFormatError(f"build.rate_hz is {build.rate_hz} but index.rate_hz is "
                                   f"{loaded.index.rate_hz_}; they must agree", path=manifest_path)
        try:
            tables = ScoringTables.from_index(loaded.index)
        except IndexFormatError as exc:
            if exc.path is not None:
                raise
            raise IndexFormatError(str(exc), path=manifest_path) from exc
        clips = tuple(loaded.clips)
        return cls(
            vocabulary=loaded.vocabulary,
            index=loaded.index,
            tables=tables,
            clip_names=tuple(str(c.get("id", i)) for i, c in enumerate(clips)),
            clip_labels=tuple((c.get("label") or None) for c in clips),
            rate_hz=float(loaded.index.rate_hz_),
            path=str(path),
            version=str(loaded.manifest.get("arrays_sha256", ""))[:12] or "unknown",
            clip_durations_s=tuple(_duration(c) for c in clips),
            clips=clips,
            build_config=dict(loaded.config),
            soft_words=int(recorded.get("soft_words", 1)),
            soft_width=float(recorded.get("soft_width", 1.5)),
            order=load_order(path, len(clips), float(loaded.index.rate_hz_)),
            root_smooth_frames=smooth_frames(build.root_smooth_s, float(loaded.index.rate_hz_)),
        )

    @property
    def n_clips(self) -> int:
        return len(self.clip_names)

    @cached_property
    def assigner(self) -> WordAssigner:
        """Feature rows -> words, as the build counted the documents (made once per engine)."""
        return WordAssigner(self.vocabulary, self.soft_words, self.soft_width)

    def same_words(self, other: Engine) -> bool:
        """Whether ``other`` turns every frame into the very words this engine does.

        True for the same index (same ``version``, a content hash) or, across indexes,
        for the same analysis rate, soft-assignment settings and vocabularies (centroids,
        scaling and blocks): a stream's window of words then means the same in both.
        """
        if self.version == other.version and self.version != "unknown":
            return True
        keys = ("soft_words", "soft_width")
        if (self.rate_hz != other.rate_hz or self.root_smooth_frames != other.root_smooth_frames
                or any(self.build_config.get(k) != other.build_config.get(k) for k in keys)):
            return False
        a, b = _vocabulary_arrays(self.vocabulary), _vocabulary_arrays(other.vocabulary)
        return a is not None and b is not None and len(a) == len(b) and all(
            x.shape == y.shape and bool(np.array_equal(x, y)) for x, y in zip(a, b))


def _vocabulary_arrays(vocabulary: VocabularySet) -> list[NDArray[Any]] | None:
    """The arrays that decide a set of vocabularies' words, or None when they cannot be read."""
    try:
        out: list[NDArray[Any]] = []
        for v in vocabulary.vocabularies:
            out += [np.asarray(v.centroids_), np.asarray(v.shift_), np.asarray(v.scale_)]
        for block in vocabulary.blocks:
            out += [np.asarray(block.columns), np.asarray(block.weight)]
        return out
    except AttributeError:
        return None


def _duration(clip: dict[str, Any]) -> float | None:
    value = clip.get("duration_s")
    return float(value) if isinstance(value, (int, float)) and value > 0 else None
