"""A ranking's entries from a window's top clips: :func:`rank_entries`.

``StreamPipeline.rank`` publishes the best ``top_k`` of a window's top clips as a ``Rank``:
each clip's name, label, clamped score and best span (SPEC 4.2), built with the trusted
constructors (``RankEntry.fast``): the daemon's own values skip the checks they would pass.
"""

from __future__ import annotations

from motionwords.daemon.engine.scoring_tables import TopK
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.messages import RankEntry

__all__ = ["rank_entries"]


def rank_entries(engine: Engine, top: TopK, top_k: int) -> tuple[list[int], list[float], tuple[RankEntry, ...]]:
    """``top``'s clips, their scores clamped to [0, 1], and the first ``top_k`` as entries of ``engine``'s clips."""
    scores = [min(max(score, 0.0), 1.0) for score in top.scores.tolist()]
    clips = top.clips.tolist()
    starts, ends = engine.tables.doc_start_s, engine.tables.doc_end_s
    entries: list[RankEntry] = []
    for clip, score, doc in zip(clips[:top_k], scores, top.docs.tolist()):
        start_s = float(starts[doc]) if doc >= 0 and starts is not None else 0.0
        end_s = float(ends[doc]) if doc >= 0 and ends is not None else 0.0
        duration_s = engine.clip_durations_s[clip]
        if duration_s is not None:
            # SPEC 4.2: start_s <= end_s <= clip_duration_s; the float32 span tables,
            # widened, can overshoot the float64 duration by their rounding.
            start_s, end_s = min(start_s, duration_s), min(end_s, duration_s)
        entries.append(RankEntry.fast(clip, engine.clip_names[clip], engine.clip_labels[clip], score,
                                      start_s, end_s, duration_s))
    return clips, scores, tuple(entries)
