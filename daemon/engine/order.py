"""Cheap order-aware re-ranking: banded DTW on a reduced representation, all candidates at once.

A bag of motion words ignores the order of a motion's phases. :class:`OrderReranker` keeps
every library clip as a short sequence: the feature columns (default the 38 limb columns)
z-scored over the library's frames, optionally projected on their ``dims`` principal axes (0,
the default, keeps every column: fewer lost quality, tests/bench/quality_order.py), and
averaged down to ``rate_hz`` (5 Hz by default: a 3 s clip is 15 frames, not 90). The candidates a
cosine query returns are then scored by banded DTW against the query prepared the same way:
dtaidistance's C code when the ``dtw`` extra is installed, else every candidate at once in
numpy (``order_dtw.banded_dtw``: one pass per query frame over a (candidates, band) strip),
the same numbers to rounding; and re-ordered by a fusion of cosine and DTW cost
(``rerank.fuse``). The full-resolution reference is ``rerank.DtwReranker``.

Live (``order_live.py``: ``LiveOrder``, ``rerank_top``), the window's rows are reduced the same way as
they arrive and each hop's candidates are scored by subsequence DTW (the window may match any
part of a clip: free start and end in the clip), around the span of the candidate's best
document; the clips change places, the ranking's scores stay in place (best first). The
matcher's start/end events follow the cosine's clips (``live_events = "cosine"``, default;
``LiveOrder.events_top``): the stage sees the re-ordered ranking, the events stay those of the
plain window; or, with ``"reranked"``, the re-ordered clips.

``order_store.py`` writes and reads the library side beside an index (``order.npz``).
Everything is behind ``[rerank]`` (:class:`RerankParams`). The default, ``method = "order"``
with ``live = false``, re-ranks offline queries (``motionwords query``, ``eval``) and leaves
the live window's order to the cosine; ``method = "none"`` builds nothing and keeps the
cosine order everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motionwords.daemon.engine.dtw import band_frames, fast_dtw_module
from motionwords.daemon.engine.order_dtw import banded_dtw
from motionwords.daemon.engine.rerank import FUSIONS, DtwReranker, decimate, fuse

__all__ = ["METHODS", "COLUMN_SETS", "LIVE_EVENTS", "RerankParams", "OrderReranker", "make_reranker"]

#: Accepted values of ``[rerank] method``: no re-ranking, the reduced DTW of this module,
#: or full-resolution DTW (``rerank.DtwReranker``, 15 Hz, every dimension; offline only).
METHODS: tuple[str, ...] = ("none", "order", "dtw")
#: Accepted values of ``[rerank] columns``: the 38 limb columns (pose and velocity, no root
#: motion, which the cosine's root vocabulary already weighs) or all 41.
COLUMN_SETS: dict[str, tuple[int, ...] | None] = {"limbs": tuple(range(38)), "all": None}
#: Accepted values of ``[rerank] live_events``: which candidates the live matcher's start and end
#: events follow when ``live`` re-orders the rankings (``order_live.LiveOrder.events_top``).
LIVE_EVENTS: tuple[str, ...] = ("reranked", "cosine")
#: Floor of a column's standard deviation (as ``vocabulary.MIN_STD``).
_MIN_STD = 1e-3
#: Library frames the projection is fitted on at most (an even stride over the frames).
_MAX_FIT_FRAMES = 50_000


@dataclass(frozen=True, slots=True)
class RerankParams:
    """``[rerank]``: order-aware re-ranking of the cosine's top candidates.

    Parameters
    ----------
    method : {"none", "order", "dtw"}
        ``"order"`` (default) the reduced DTW of this module; ``"none"`` keeps the cosine order.
    n_candidates : int in [2, 200]
        Best cosine candidates re-ordered (offline; live: the candidates of each hop).
    alpha : float in [0, 1]
        Weight of the cosine in the fusion (1 keeps the cosine order).
    fusion : {"rank", "minmax"}
        See ``rerank.fuse``.
    rate_hz : float in (0, 60]
        Rate the sequences are averaged down to (``"order"``).
    dims : int in [0, 41]
        Principal axes kept (``"order"``); 0 (default) keeps every column.
    band : float in (0, 1]
        Sakoe-Chiba window as a share of the longer sequence.
    columns : {"limbs", "all"}
        Feature columns compared.
    live : bool
        Also re-order each live hop's candidates (``order_live.py``); offline queries use the
        index's ``order.npz`` whenever it is there.
    live_events : {"reranked", "cosine"}
        With ``live``, the candidates the matcher's start/end events follow: the hop's cosine
        order (``"cosine"``, default: the events are those of ``live = false``, the rankings a
        stage sees are re-ordered) or the re-ordered ranking (``"reranked"``). Like ``live``,
        it is read when the daemon starts (``streams.LiveParams``), not from ``order.npz``.
    """

    method: str = "order"
    n_candidates: int = 20
    alpha: float = 0.5
    fusion: str = "minmax"
    rate_hz: float = 5.0
    dims: int = 0
    band: float = 0.1
    columns: str = "limbs"
    live: bool = False
    live_events: str = "cosine"

    def __post_init__(self) -> None:
        if not isinstance(self.live, bool):
            raise ValueError(f"rerank.live must be true or false; got {self.live!r}")
        if self.method not in METHODS:
            raise ValueError(f"rerank.method must be one of {', '.join(METHODS)}; got {self.method!r}")
        if self.fusion not in FUSIONS:
            raise ValueError(f"rerank.fusion must be one of {', '.join(FUSIONS)}; got {self.fusion!r}")
        if self.live_events not in LIVE_EVENTS:
            raise ValueError(f"rerank.live_events must be one of {', '.join(LIVE_EVENTS)}; got {self.live_events!r}")
        if self.columns not in COLUMN_SETS:
            raise ValueError(f"rerank.columns must be one of {', '.join(COLUMN_SETS)}; got {self.columns!r}")
        for name, lo, hi in (("n_candidates", 2, 200), ("dims", 0, 41)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"rerank.{name} must be an integer in [{lo}, {hi}]; got {v!r}")
        for name, low, high in (("alpha", 0.0, 1.0), ("rate_hz", 0.0, 60.0), ("band", 0.0, 1.0)):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, Real) or not math.isfinite(float(x)) \
                    or not low <= float(x) <= high or (name != "alpha" and float(x) == 0.0):
                raise ValueError(f"rerank.{name} must be a number in {'[' if name == 'alpha' else '('}"
                                 f"{low:g}, {high:g}]; got {x!r}")


class OrderReranker:
    """Re-rank a cosine ranking's top candidates by DTW on reduced sequences (see the module doc).

    Parameters
    ----------
    params : RerankParams
        ``n_candidates``, ``alpha``, ``fusion``, ``rate_hz``, ``dims``, ``band``, ``columns``
        are used (``method`` is the caller's choice of class).
    source_rate_hz : float
        Rate of the feature rows given to :meth:`fit` and every query (``build.rate_hz``).

    Attributes
    ----------
    step : int
        Source frames averaged into one: ``max(1, round(source_rate_hz / rate_hz))``.
    shift_, scale_ : float64 (n_columns,)
        Column means and standard deviations (floored) of the library's frames.
    axes_ : float64 (n_columns, dims)
        Principal axes of the scaled frames (identity when ``dims`` is 0 or >= the columns).
    seqs_ : float64 (n_clips, max_len, dims)
        Every library clip, reduced, zero-padded; ``lengths_`` its frames.
    frames_ : float64 (sum of lengths_, dims)
        The same clips one after the other; clip ``c`` starts at row ``starts_[c]``.
    """

    def __init__(self, params: RerankParams, source_rate_hz: float) -> None:
        self.params = params
        self.step = max(1, round(float(source_rate_hz) / params.rate_hz))
        cols = COLUMN_SETS[params.columns]
        # A run of columns (the limbs are 0..37) as a slice: the same values as the list, no gather.
        runs = cols is not None and cols == tuple(range(cols[0], cols[0] + len(cols)))
        self._cols: slice | list[int] = (slice(None) if cols is None else
                                         slice(cols[0], cols[0] + len(cols)) if runs else list(cols))

    def fit(self, clip_features: Sequence[ArrayLike]) -> OrderReranker:
        """Learn the scaling and projection from the library's frames; reduce every clip.

        Parameters
        ----------
        clip_features : sequence of float (n_frames_i, n_features)
            Library clips in index order (clip id = position), at ``source_rate_hz``.
        """
        clips = [np.asarray(c, dtype=np.float64)[:, self._cols] for c in clip_features]
        if not clips or any(c.ndim != 2 or c.shape[0] < 1 or c.shape[1] != clips[0].shape[1] for c in clips):
            raise ValueError("clip_features must be non-empty 2-D arrays of one width")
        frames = np.concatenate(clips)
        self.shift_ = frames.mean(axis=0)
        self.scale_ = np.maximum(frames.std(axis=0), _MIN_STD)
        width = frames.shape[1]
        if 0 < self.params.dims < width:
            scaled = (frames[:: max(1, frames.shape[0] // _MAX_FIT_FRAMES)] - self.shift_) / self.scale_
            _, vectors = np.linalg.eigh(np.cov(scaled, rowvar=False))
            axes = vectors[:, ::-1][:, : self.params.dims]
            # eigh's signs are arbitrary; fix them (largest entry positive) so fits repeat exactly.
            axes *= np.where(axes[np.abs(axes).argmax(axis=0), np.arange(axes.shape[1])] < 0, -1.0, 1.0)
            self.axes_ = np.ascontiguousarray(axes)
        else:
            self.axes_ = np.eye(width)
        self.set_sequences([self._reduce(c) for c in clips])
        return self

    def set_sequences(self, reduced: list[NDArray[np.float64]]) -> None:
        """Keep these reduced library clips (float64 (m_i, dims) each, in clip order)."""
        self.lengths_ = np.array([r.shape[0] for r in reduced], dtype=np.intp)
        self.seqs_ = np.zeros((len(reduced), int(self.lengths_.max()), self.axes_.shape[1]))
        for i, r in enumerate(reduced):
            self.seqs_[i, : r.shape[0]] = r
        self.clip_sequences = [np.ascontiguousarray(r) for r in reduced]
        self.frames_ = np.concatenate(self.clip_sequences)
        self.starts_ = np.concatenate(([0], np.cumsum(self.lengths_)[:-1])).astype(np.intp)

    @property
    def n_candidates(self) -> int:
        return self.params.n_candidates

    def prepare(self, features: ArrayLike) -> NDArray[np.float64]:
        """A feature sequence reduced as the library's were: float64 (ceil(n / step), dims)."""
        return self._reduce(np.asarray(features, dtype=np.float64)[:, self._cols])

    def reduce_rows(self, rows: ArrayLike) -> NDArray[np.float64]:
        """Rows scaled and projected, not averaged: float64 (n, dims) (live accumulates them)."""
        return ((np.asarray(rows)[:, self._cols] - self.shift_) / self.scale_) @ self.axes_

    def _reduce(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return decimate(((x - self.shift_) / self.scale_) @ self.axes_, self.step)

    def costs(self, query: NDArray[np.float64], clips: Sequence[int] | NDArray[np.integer]
              ) -> NDArray[np.float64]:
        """Length-normalised DTW cost ``D / (n + m)`` of a prepared query against library clips."""
        ids = np.asarray(clips, dtype=np.intp)
        lengths = self.lengths_[ids]
        n, band = query.shape[0], self.params.band
        fast = fast_dtw_module()
        if fast is not None:  # dtaidistance's C code (the dtw extra): the same number, ~5x faster
            q = np.ascontiguousarray(query)
            total = np.array([fast.distance_fast(q, self.clip_sequences[i], window=band_frames(band, n, int(m)))
                              for i, m in zip(ids.tolist(), lengths.tolist())]) ** 2
        else:  # numpy: every candidate in one banded pass (order_dtw.banded_dtw)
            total = banded_dtw(query, self.frames_, self.starts_[ids], lengths, band)
        return total / (n + lengths)

    def rerank(self, query_features: ArrayLike, clips: ArrayLike, scores: ArrayLike
               ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Re-order the first ``n_candidates`` of a ranking (clips best first, their cosines).

        Returns the clips and scores in the new order; the scores stay the cosines.
        """
        c = np.asarray(clips, dtype=np.int64)
        s = np.asarray(scores, dtype=np.float64)
        perm = self.order(query_features, c, s)
        return c[perm], s[perm]

    def order(self, query_features: ArrayLike, clips: ArrayLike, scores: ArrayLike) -> NDArray[np.intp]:
        """Positions into a ranking (clips best first, their cosines), re-ranked best first:
        the first ``n_candidates`` by the fusion, the rest in place."""
        c = np.asarray(clips, dtype=np.int64)
        s = np.asarray(scores, dtype=np.float64)
        k = min(self.params.n_candidates, c.shape[0])
        if k < 2:
            return np.arange(c.shape[0])
        head = fuse(s[:k], self.costs(self.prepare(query_features), c[:k]), self.params.fusion, self.params.alpha)
        return np.concatenate([head, np.arange(k, c.shape[0])])


def make_reranker(params: RerankParams, clip_features: Sequence[ArrayLike], source_rate_hz: float
                  ) -> OrderReranker | DtwReranker | None:
    """The re-ranker ``params.method`` names, fitted on the library (None for ``"none"``).

    ``"dtw"`` is the full-resolution reference: ``DtwReranker`` at half the source rate (step
    2), 10 % band, on ``params.columns``, with the same candidates and fusion.
    """
    if params.method == "none":
        return None
    if params.method == "dtw":
        return DtwReranker(n_candidates=params.n_candidates, band=params.band, step=2, fusion=params.fusion,
                           alpha=params.alpha, columns=COLUMN_SETS[params.columns]).fit(clip_features)
    return OrderReranker(params, source_rate_hz).fit(clip_features)
