"""Cross-corpus tuning protocol: which settings help on data they were not tuned on (a measurement script).

For every candidate setting of a grid (every ``[build]`` default varied in its own group,
candidates, order-aware re-ranking of the top candidates, DTW alone) and every k-means seed,
each dev set is fitted once (leave-one-out: the index holds every clip, each query leaves its
own clip out) and every query's AP and P@10 are kept, in two rankings: leave-one-out, and
cross-style (the clips of the query's own style removed from the ranking and from its relevant
set; bandai1 only, cmu-cc has no style column). Then three tuning protocols pick a setting
where it was tuned and score it where it was not:

- bandai1 -> cmu-cc: the setting with the best bandai1 objective (mean over seeds), scored on cmu-cc;
- cmu-cc -> bandai1: the reverse;
- leave-one-style-out inside bandai1: for each style, the setting best on the other 14 styles'
  queries, scored on that style's queries (the mean over styles is a nested estimate).

Each protocol runs over the whole grid and within each group of settings (a group varies one
default; the default is in every group), so it re-derives each default; the verdict is
``change`` only where every protocol gains out of sample. The objective is cross-style MAP on
bandai1 and MAP on cmu-cc (``--objective p10`` uses P@10). ``--holdout`` also runs the real
cross-style hold-out of bandai1 (vocabulary and index fitted without the held-out style, 15
fits per setting and seed) for the named settings. Features come from the parse cache; each
k-means vocabulary is fitted once per seed and every clip's words once per vocabulary set and
soft assignment, shared by all the settings that need them (run with ``OMP_NUM_THREADS=1`` on
a busy machine: k-means threads spin). ``--quick`` checks the whole path in about a minute.

Usage::

    python tests/bench/cross_corpus.py [--quick] [--settings a,b,...] [--seeds 0,1] [--objective map|p10]
        [--holdout default,name] [--json out.json] [--merge earlier.json ...] [--list]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import dataclass, field, is_dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from quality_variants import dense_documents, query_idf, unit  # noqa: E402

from motionwords.clients.retrieval_metrics import average_precision, precision_at_k  # noqa: E402
from motionwords.daemon.build import ClipData, load_clips, read_labels, vocabulary_blocks, word_counts  # noqa: E402
from motionwords.daemon.config import BuildConfig, load_config  # noqa: E402
from motionwords.daemon.engine.documents import make_documents  # noqa: E402
from motionwords.daemon.engine.dtw import dtw_matrix  # noqa: E402
from motionwords.daemon.engine.index import MotionIndex  # noqa: E402
from motionwords.daemon.engine.order import OrderReranker, RerankParams, make_reranker  # noqa: E402
from motionwords.daemon.engine.rerank import DtwReranker  # noqa: E402
from motionwords.daemon.engine.root_smoothing import smooth_frames, smooth_root_motion  # noqa: E402
from motionwords.daemon.engine.vocabularies import Block, VocabularySet, fit_vocabulary_set  # noqa: E402
from motionwords.daemon.engine.vocabulary import Vocabulary  # noqa: E402

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
MIN_CLIPS_PER_LABEL = 3
K = 10
#: Queries timed per setting (the first of bandai1, first seed): the median is steady by then.
N_TIMED = 40
#: The 38 limb columns (pose and velocity), without root motion.
LIMBS = tuple(range(38))


@dataclass(frozen=True)
class Setting:
    """One candidate: ``[build]`` overrides (the documents' tf is ``build.doc_tf``), an optional re-ranker."""

    name: str
    group: str
    build: tuple[tuple[str, object], ...] = ()
    rerank: tuple[tuple[str, object], ...] = ()
    dtw_only: bool = False
    #: ``order.RerankParams`` fields: the engine's re-ranker (``order.make_reranker``), if any.
    order: tuple[tuple[str, object], ...] = ()

    def config(self, seed: int) -> BuildConfig:
        overrides = {f"build.{k}": v for k, v in self.build}
        overrides["build.seed"] = seed
        return load_config(None, overrides).build

    def fit_key(self, seed: int) -> tuple:
        return (self.build, seed)


def _s(name: str, group: str, rerank: dict | None = None, order: dict | None = None, **build: object) -> Setting:
    return Setting(name, group, tuple(sorted(build.items())), tuple(sorted((rerank or {}).items())),
                   order=tuple(sorted((order or {}).items())))


def make_rerank(setting: Setting, clips: list[ClipData], rate_hz: float) -> DtwReranker | OrderReranker | None:
    """The setting's re-ranker fitted on the library: ``order.make_reranker``'s, or a ``DtwReranker``."""
    if setting.order:
        return make_reranker(RerankParams(**dict(setting.order)), [c.features for c in clips], rate_hz)
    return DtwReranker(**dict(setting.rerank)).fit([c.features for c in clips]) if setting.rerank else None


#: Re-ranking settings of the grid: top-20 DTW on the 38 limb columns, min-max fusion 0.5.
LIMB_RERANK = {"n_candidates": 20, "step": 2, "fusion": "minmax", "alpha": 0.5, "columns": LIMBS}

#: The grid: one group per default re-derived (every group also holds "default"), then
#: candidates the unseen set of issue 15 points at, re-ranking, and the DTW reference.
GRID: tuple[Setting, ...] = (
    # ---- the default, then settings sharing its k-means fits (block weights, soft words, index, re-ranking)
    _s("default", "all"),
    _s("tf-sublinear", "doc_tf", doc_tf="sublinear"),
    _s("tf-bm25", "doc_tf", doc_tf="bm25"),
    _s("root_vocab_weight=.35", "root_vocab_weight", root_vocab_weight=0.35),
    _s("root_vocab_weight=.5", "root_vocab_weight", root_vocab_weight=0.5),
    _s("root_vocab_weight=1", "root_vocab_weight", root_vocab_weight=1.0),
    _s("limb_vocab_weight=.25", "limb_vocab_weight", limb_vocab_weight=0.25),
    _s("limb_vocab_weight=.75", "limb_vocab_weight", limb_vocab_weight=0.75),
    _s("limb_vocab_weight=1", "limb_vocab_weight", limb_vocab_weight=1.0),
    _s("lv.75+rv.35", "candidates", limb_vocab_weight=0.75, root_vocab_weight=0.35),
    _s("lv.75+rv.5", "candidates", limb_vocab_weight=0.75, root_vocab_weight=0.5),
    _s("sublinear+rv.5", "candidates", doc_tf="sublinear", root_vocab_weight=0.5),
    _s("sublinear+lv.75", "candidates", doc_tf="sublinear", limb_vocab_weight=0.75),
    _s("hard-words", "soft_words", soft_words=1),
    _s("soft_words=2", "soft_words", soft_words=2),
    _s("soft_words=5", "soft_words", soft_words=5),
    _s("soft_width=1", "soft_width", soft_width=1.0),
    _s("soft_width=2.5", "soft_width", soft_width=2.5),
    _s("sublinear+soft5", "candidates", doc_tf="sublinear", soft_words=5),
    _s("stop_share=.3", "stop_share", stop_share=0.3),
    _s("stop_share=1", "stop_share", stop_share=1.0),
    _s("segments-1s", "segment_window_s", segment_window_s=1.0),
    _s("segments-3s", "segment_window_s", segment_window_s=3.0),
    _s("hop-.25s", "segment_hop_s", segment_hop_s=0.25),
    _s("hop-1s", "segment_hop_s", segment_hop_s=1.0),
    _s("rerank-limbs-k20-minmax.5", "rerank", rerank=LIMB_RERANK),
    _s("order-k20-minmax.5", "rerank", order={"method": "order"}),
    _s("order-k20-minmax.3", "rerank", order={"method": "order", "alpha": 0.3}),
    _s("order-k30-minmax.5", "rerank", order={"method": "order", "n_candidates": 30}),
    _s("sublinear+rerank", "rerank", doc_tf="sublinear", rerank=LIMB_RERANK),
    _s("sublinear+order", "rerank", doc_tf="sublinear", order={"method": "order"}),
    # ---- settings with k-means fits of their own (vocabularies, root weight, sizes, scaling); DTW alone
    _s("no-root-vocab", "root_words", root_words=0),
    _s("no-limb-vocab", "limb_words", limb_words=0),
    _s("1V-soft", "vocabularies", limb_words=0, root_words=0),
    _s("root_weight=2", "root_weight", root_weight=2.0),
    _s("root_weight=8", "root_weight", root_weight=8.0),
    _s("rw2+rv1", "candidates", root_weight=2.0, root_vocab_weight=1.0),
    _s("root_weight=6", "root_weight", root_weight=6.0),
    _s("n_words=100", "n_words", n_words=100),
    _s("n_words=300", "n_words", n_words=300),
    _s("limb_words=100", "limb_words", limb_words=100),
    _s("limb_words=400", "limb_words", limb_words=400),
    _s("root_words=16", "root_words", root_words=16),
    _s("root_words=64", "root_words", root_words=64),
    _s("sublinear+lw400", "candidates", doc_tf="sublinear", limb_words=400),
    _s("scaling=raw", "scaling", scaling="raw"),
    _s("root_smooth=.25", "root_smooth_s", root_smooth_s=0.25),
    _s("root_smooth=.5", "root_smooth_s", root_smooth_s=0.5),
    _s("root_smooth=.8", "root_smooth_s", root_smooth_s=0.8),
    _s("root_smooth=1", "root_smooth_s", root_smooth_s=1.0),
    _s("smooth.5+order", "rerank", root_smooth_s=0.5, order={"method": "order"}),
    # ---- k-means speed settings (docs/scaling.md, "k-means settings against retrieval quality"); "s16-":
    # fitted on the share of each dev set that the 100,000-frame sample leaves of a 16x library
    # (6,250 frames), with the subset sizes divided by 16 too
    _s("n_init=1", "kmeans", kmeans_n_init=1),
    _s("n_init=2", "kmeans", kmeans_n_init=2),
    _s("n1+init6k", "kmeans", kmeans_n_init=1, kmeans_init_frames=6000),
    _s("n1+it20", "kmeans", kmeans_n_init=1, kmeans_max_iter=20),
    _s("n1+init6k+it20", "kmeans", kmeans_n_init=1, kmeans_init_frames=6000, kmeans_max_iter=20),
    _s("init6k+it20", "kmeans", kmeans_init_frames=6000, kmeans_max_iter=20),
    _s("n1+init20k+it20", "kmeans", kmeans_n_init=1, kmeans_init_frames=20000, kmeans_max_iter=20),
    _s("s16-default", "kmeans-s16", max_fit_frames=6250),
    _s("s16-n_init=1", "kmeans-s16", max_fit_frames=6250, kmeans_n_init=1),
    _s("s16-n_init=2", "kmeans-s16", max_fit_frames=6250, kmeans_n_init=2),
    _s("s16-n1+init1250", "kmeans-s16", max_fit_frames=6250, kmeans_n_init=1, kmeans_init_frames=1250),
    _s("s16-n1+it20", "kmeans-s16", max_fit_frames=6250, kmeans_n_init=1, kmeans_max_iter=20),
    _s("s16-n1+init1250+it20", "kmeans-s16", max_fit_frames=6250, kmeans_n_init=1, kmeans_init_frames=1250,
       kmeans_max_iter=20),
    _s("s16-init1250+it20", "kmeans-s16", max_fit_frames=6250, kmeans_init_frames=1250, kmeans_max_iter=20),
    _s("zhang-2008", "vocabularies", limb_words=0, root_words=0, soft_words=1, scaling="raw", root_weight=0.01),
    Setting("dtw", "reference", dtw_only=True),
    Setting("dtw-limbs", "reference", rerank=(("columns", LIMBS),), dtw_only=True),
)
#: ``--quick``: an end-to-end check in about a minute (one seed; every setting shares the
#: default's k-means fits).
QUICK = ("default", "tf-sublinear", "no-root-vocab", "hard-words", "rerank-limbs-k20-minmax.5")
SETTINGS = {s.name: s for s in GRID}


# --------------------------------------------------------------------------- models

#: Fitted k-means vocabularies, shared by every setting that needs the same one: (clip ids,
#: columns, n_words, column weights, scaling, seed, max_fit_frames, root smoothing, k-means
#: settings) -> Vocabulary. Block weights, soft words, tf, stop list and documents do not
#: change k-means, so they cost no refit.
_VOCABULARIES: dict[tuple, Vocabulary] = {}
#: Every library clip's words under one vocabulary set and soft assignment, shared by the
#: settings that differ only in the index (stop list, tf, documents) or the re-ranker:
#: (vocabulary keys, block weights, soft_words, soft_width) -> [(words, weights or None)].
_WORDS: dict[tuple, list[tuple[np.ndarray, np.ndarray | None]]] = {}


def smoothed(clip: ClipData, n_frames: int) -> ClipData:
    """``clip`` with its root-motion columns averaged over ``n_frames`` (itself when 1), as a build does."""
    if n_frames == 1:
        return clip
    if is_dataclass(clip):
        return replace(clip, features=smooth_root_motion(clip.features, n_frames))
    out = copy.copy(clip)  # a generated clip (quality_sides.py): features and label only
    out.features = smooth_root_motion(clip.features, n_frames)
    return out


def fit_vocabularies(clips: list[ClipData], config: BuildConfig) -> VocabularySet:
    """``build.fit_library``'s vocabulary set, each block's k-means fitted once per process."""
    return _fit_vocabularies(clips, config)[0]


def _fit_vocabularies(clips: list[ClipData], config: BuildConfig) -> tuple[VocabularySet, tuple]:
    blocks, n_words, weights = vocabulary_blocks(config)
    frames = None
    vocabularies, keys = [], []
    for block, k, w in zip(blocks, n_words, weights):
        key = (tuple(c.id for c in clips), block.columns, k, tuple(np.asarray(w).tolist()), config.scaling,
               config.seed, config.max_fit_frames, config.root_smooth_s, config.kmeans_n_init,
               config.kmeans_init_frames, config.kmeans_max_iter)
        if key not in _VOCABULARIES:
            if frames is None:
                frames = np.concatenate([c.features for c in clips])
            _VOCABULARIES[key] = fit_vocabulary_set(frames[:, list(block.columns)], [Block("x", tuple(range(
                len(block.columns))))], [k], column_weights=[w], scaling=config.scaling, seed=config.seed,
                max_fit_frames=config.max_fit_frames, n_init=config.kmeans_n_init,
                init_frames=config.kmeans_init_frames, max_iter=config.kmeans_max_iter).vocabularies[0]
        vocabularies.append(_VOCABULARIES[key])
        keys.append((key, block.weight))
    return VocabularySet(vocabularies, blocks, clips[0].features.shape[1]), tuple(keys)


class Model:
    """One dataset's index fitted with one setting and seed (every clip in the library)."""

    def __init__(self, clips: list[ClipData], config: BuildConfig, tf: str | None = None) -> None:
        self.config = config
        # Clips come with per-frame root motion (BuildConfig() features); build.root_smooth_s here.
        self.smooth_frames = smooth_frames(config.root_smooth_s, config.rate_hz)
        clips = [smoothed(c, self.smooth_frames) for c in clips]
        self.vocabulary, keys = _fit_vocabularies(clips, config)
        documents = make_documents([c.n_frames for c in clips], config.rate_hz, config.segment_window_s,
                                   config.segment_hop_s)
        self.index = MotionIndex(stop_share=config.stop_share, tf=tf or config.doc_tf)
        weighted = self.vocabulary.uses_weighted_words(config.soft_words)
        words_key = (keys, config.soft_words, config.soft_width) if weighted else (keys,)
        if words_key not in _WORDS:
            _WORDS[words_key] = [
                self.vocabulary.transform_soft(c.features, config.soft_words, config.soft_width) if weighted
                else (self.vocabulary.vocabularies[0].transform(c.features), None) for c in clips]
        words = _WORDS[words_key]
        if weighted:
            self.index.fit([w for w, _ in words], self.vocabulary.n_words, documents, config.rate_hz,
                           clip_weights=[q for _, q in words])
        else:
            self.index.fit([w for w, _ in words], self.vocabulary.n_words, documents, config.rate_hz)
        # A library clip's query histogram, exactly ``word_counts`` of its features (same words).
        self.counts = [np.bincount(w.ravel(), weights=None if q is None else q.ravel(),
                                   minlength=self.vocabulary.n_words).astype(np.float64) for w, q in words]
        self.documents, self.idf = dense_documents(self.index), query_idf(self.index)
        doc_clip = np.asarray(self.index.doc_clip_)
        self._order = np.argsort(doc_clip, kind="stable")
        self._bounds = np.flatnonzero(np.diff(doc_clip[self._order], prepend=-1))

    def clip_scores(self, features: np.ndarray, counts: np.ndarray | None = None) -> np.ndarray:
        """Each library clip's best document cosine, float64 (n_clips,); ``counts``: the
        features' word histogram when known (``self.counts[i]`` for library clip ``i``)."""
        if counts is None:
            counts = word_counts(self.vocabulary, smooth_root_motion(features, self.smooth_frames), self.config)
        q = unit(counts * self.idf)
        return np.maximum.reduceat((self.documents @ q)[self._order], self._bounds)

    def query_us(self, features: np.ndarray, counts: np.ndarray, exclude: int,
                 reranker: DtwReranker | OrderReranker | None) -> float:
        """Microseconds of one engine query (words known), plus the re-ranking when given."""
        t0 = time.perf_counter_ns()
        hits = self.index.hits_from_scores(self.index.score_counts(counts), K, exclude)
        if reranker is not None:
            reranker.rerank(features, [h.clip for h in hits], [h.score for h in hits])
        return (time.perf_counter_ns() - t0) / 1e3


@dataclass
class QueryResults:
    """Per-query metrics of one setting, dataset and seed (NaN where a ranking has no relevant clip)."""

    ap: list[float] = field(default_factory=list)
    p10: list[float] = field(default_factory=list)
    xap: list[float] = field(default_factory=list)
    xp10: list[float] = field(default_factory=list)
    us: list[float] = field(default_factory=list)


def metrics(order: np.ndarray, labels: np.ndarray, label: str) -> tuple[float, float]:
    relevant = labels[order] == label
    n_rel = int(relevant.sum())
    if n_rel == 0:
        return float("nan"), float("nan")
    return average_precision(relevant, n_rel), precision_at_k(relevant, K)


def ranking(scores: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Allowed clips by score, best first, ties by clip id."""
    ids = np.flatnonzero(allowed)
    return ids[np.lexsort((ids, -scores[ids]))]


def rerank_order(reranker: DtwReranker | OrderReranker, features: np.ndarray, order: np.ndarray,
                 scores: np.ndarray) -> np.ndarray:
    clips, _ = reranker.rerank(features, order[: reranker.n_candidates], scores[order[: reranker.n_candidates]])
    return np.concatenate([clips, order[reranker.n_candidates:]])


def dtw_rankings(clips: list[ClipData], queries: list[int], columns: tuple[int, ...] | None
                 ) -> dict[int, np.ndarray]:
    """Whole-library DTW scores (negated normalised cost) per query, z-scored features, 10 % band."""
    cols = slice(None) if columns is None else list(columns)
    frames = np.concatenate([c.features[:, cols] for c in clips]).astype(np.float64)
    shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), 1e-3)
    seqs = [(c.features[:, cols] - shift) / scale for c in clips]
    lengths = np.array([s.shape[0] for s in seqs])
    out = {}
    for q in queries:
        dist = dtw_matrix([seqs[q]], 0.1, others=seqs)[0]
        out[q] = -(dist ** 2 / (lengths[q] + lengths))
    return out


def evaluate_setting(setting: Setting, clips: list[ClipData], seed: int, models: dict, dtw_cache: dict,
                     dataset: str, time_queries: bool = False) -> QueryResults:
    labels = np.array([c.label for c in clips], dtype=object)
    styles = np.array([c.meta.get("style", "") for c in clips], dtype=object)
    has_style = bool(styles.any())
    eligible = {lab for lab in set(labels) if lab and (labels == lab).sum() >= MIN_CLIPS_PER_LABEL}
    queries = [i for i in range(len(clips)) if labels[i] in eligible]
    out = QueryResults()
    if setting.dtw_only:
        if (dataset, setting.name) not in dtw_cache:
            dtw_cache[dataset, setting.name] = dtw_rankings(clips, queries, dict(setting.rerank).get("columns"))
        score_of = dtw_cache[dataset, setting.name].__getitem__
        model, reranker = None, None
    else:
        key = (dataset,) + setting.fit_key(seed)
        if key not in models:
            models[key] = Model(clips, setting.config(seed))
        model = models[key]
        reranker = make_rerank(setting, clips, model.config.rate_hz)

        def score_of(q: int) -> np.ndarray:
            return model.clip_scores(clips[q].features, model.counts[q])
    for q in queries:
        scores = score_of(q)
        for cross in (False, True):
            if cross and not has_style:
                out.xap.append(float("nan"))
                out.xp10.append(float("nan"))
                continue
            allowed = np.ones(len(clips), dtype=bool)
            allowed[q] = False
            if cross:
                allowed &= styles != styles[q]
            order = ranking(scores, allowed)
            if reranker is not None:
                order = rerank_order(reranker, clips[q].features, order, scores)
            ap, p10 = metrics(order, labels, labels[q])
            (out.xap if cross else out.ap).append(ap)
            (out.xp10 if cross else out.p10).append(p10)
        if model is not None and time_queries and len(out.us) < N_TIMED:
            out.us.append(model.query_us(clips[q].features, model.counts[q], q, reranker))
    return out


def holdout(setting: Setting, clips: list[ClipData], seed: int) -> tuple[float, float]:
    """Real cross-style hold-out of bandai1: mean over styles of MAP and P@10 (fits without the style)."""
    styles = sorted({c.meta.get("style", "") for c in clips})
    maps, p10s = [], []
    for style in styles:
        library = [c for c in clips if c.meta.get("style") != style]
        labels = np.array([c.label for c in library], dtype=object)
        counts = {lab: int((np.array([c.label for c in clips], dtype=object) == lab).sum()) for lab in set(labels)}
        held = [c for c in clips if c.meta.get("style") == style and c.label in counts
                and counts[c.label] >= MIN_CLIPS_PER_LABEL]
        if not held:
            continue
        model = Model(library, setting.config(seed))
        reranker = make_rerank(setting, library, model.config.rate_hz)
        aps, pks = [], []
        for c in held:
            scores = model.clip_scores(c.features)
            order = ranking(scores, np.ones(len(library), dtype=bool))
            if reranker is not None:
                order = rerank_order(reranker, c.features, order, scores)
            ap, pk = metrics(order, labels, c.label)
            aps.append(ap)
            pks.append(pk)
        maps.append(np.nanmean(aps))
        p10s.append(np.nanmean(pks))
    return float(np.mean(maps)), float(np.mean(p10s))


# --------------------------------------------------------------------------- protocols

def objective(r: QueryResults, dataset: str, kind: str, mask: np.ndarray | None = None) -> float:
    cross = dataset == "bandai1"
    values = np.array((r.xap if cross else r.ap) if kind == "map" else (r.xp10 if cross else r.p10))
    return float(np.nanmean(values if mask is None else values[mask]))


def verdict(pick_b1: str, pick_cmu: str, d_cmu: float, d_b1: float, d_loso: float) -> str:
    """``keep`` the default unless the picks gain where they were not tuned in all three protocols:
    then ``change`` (both corpora pick the same setting) or ``mixed`` (they pick different ones)."""
    if pick_b1 == pick_cmu == "default" or min(d_cmu, d_b1, d_loso) <= 0:
        return "keep"
    return "change" if pick_b1 == pick_cmu else "mixed"


def protocols(names: list[str], results: dict, seeds: list[int], styles: np.ndarray, kind: str) -> list[str]:
    """The three tuning protocols over the whole grid and per group; lines of a table."""
    groups = {"all": names}
    for n in names:
        g = SETTINGS[n].group
        if g not in ("all", "reference"):
            groups.setdefault(g, ["default"] if "default" in names else [])
            groups[g].append(n)
    lines = [f"{'group':<18} {'b1->cmu: chosen':<26} {'cmu d':>7} {'cmu->b1: chosen':<26} {'b1 d':>7} "
             f"{'LOSO b1 d':>9}  {'verdict':<8} LOSO choices"]

    def mean_obj(name: str, ds: str, mask=None) -> float:
        return float(np.mean([objective(results[name][ds][s], ds, kind, mask) for s in seeds]))

    for group, members in groups.items():
        members = [m for m in members if m in results and not SETTINGS[m].dtw_only]
        if len(members) < 2 or "default" not in members:
            continue
        pick_b1 = max(members, key=lambda m: mean_obj(m, "bandai1"))
        pick_cmu = max(members, key=lambda m: mean_obj(m, "cmu-cc"))
        d_cmu = mean_obj(pick_b1, "cmu-cc") - mean_obj("default", "cmu-cc")
        d_b1 = mean_obj(pick_cmu, "bandai1") - mean_obj("default", "bandai1")
        gains, choices = [], {}
        for style in sorted(set(styles)):
            inside, outside = styles != style, styles == style
            pick = max(members, key=lambda m: mean_obj(m, "bandai1", inside))
            choices[pick] = choices.get(pick, 0) + 1
            gains.append(mean_obj(pick, "bandai1", outside) - mean_obj("default", "bandai1", outside))
        chosen = ", ".join(f"{k} x{v}" for k, v in sorted(choices.items(), key=lambda kv: -kv[1]))
        lines.append(f"{group:<18} {pick_b1:<26} {d_cmu:+7.3f} {pick_cmu:<26} {d_b1:+7.3f} "
                     f"{np.mean(gains):+9.3f}  {verdict(pick_b1, pick_cmu, d_cmu, d_b1, float(np.mean(gains))):<8} "
                     f"{chosen}")
    return lines


def load(name: str, data: Path = DATA) -> list[ClipData]:
    folder = data / name
    clips, _ = load_clips(sorted(folder.glob("*.bvh")), BuildConfig(), labels=read_labels(folder / "labels.csv"),
                          progress=None)
    return clips


def run_grid(names: list[str], seeds: list[int], data: dict[str, list[ClipData]], results: dict,
             json_out: str | None) -> None:
    """Evaluate every named setting not in ``results`` yet, printing one line of figures each."""
    models: dict = {}
    dtw_cache: dict = {}
    t_start = time.perf_counter()
    print(f"seeds {seeds}; b1 = bandai1 leave-one-out, x = cross-style (own style removed); "
          f"cmu = cmu-cc leave-one-out; +-seed = half the seed range of b1 xMAP; q ms = median engine "
          f"query (VSM + re-ranking) on bandai1")
    print(f"{'setting':<26} {'b1 MAP':>7} {'b1 P10':>7} {'b1 xMAP':>8} {'b1 xP10':>8} {'cmu MAP':>8} "
          f"{'cmu P10':>8} {'+-seed':>7} {'q ms':>6}")
    for i, name in enumerate(names):
        setting = SETTINGS[name]
        if name not in results or any(s not in results[name]["bandai1"] for s in seeds):
            results[name] = {}
            for ds, clips in data.items():
                results[name][ds] = {}
                for seed in (seeds if not setting.dtw_only else seeds[:1]):
                    results[name][ds][seed] = evaluate_setting(setting, clips, seed, models, dtw_cache, ds,
                                                               time_queries=ds == "bandai1" and seed == seeds[0])
                if setting.dtw_only:
                    for seed in seeds[1:]:
                        results[name][ds][seed] = results[name][ds][seeds[0]]
            if json_out:
                dump = {n: {ds: {str(s): vars(v) for s, v in per.items()} for ds, per in r.items()}
                        for n, r in results.items()}
                Path(json_out).write_text(json.dumps(dump))
            # A fitted index is kept only while a later setting (a re-ranker) uses the same build.
            later = {SETTINGS[n].build for n in names[i + 1:]}
            for key in [k for k in models if k[1] not in later]:
                del models[key]
        print(summary_line(name, results[name], seeds), flush=True)
    print(f"({time.perf_counter() - t_start:.0f} s)")


def summary_line(name: str, r: dict, seeds: list[int]) -> str:
    def m(ds: str, attr: str) -> float:
        return float(np.mean([np.nanmean(getattr(r[ds][s], attr)) for s in seeds]))
    spread = np.ptp([np.nanmean(r["bandai1"][s].xap) for s in seeds]) / 2
    us = r["bandai1"][seeds[0]].us
    q_ms = f"{np.median(us) / 1e3:6.2f}" if us else "     -"
    return (f"{name:<26} {m('bandai1', 'ap'):7.3f} {m('bandai1', 'p10'):7.3f} {m('bandai1', 'xap'):8.3f} "
            f"{m('bandai1', 'xp10'):8.3f} {m('cmu-cc', 'ap'):8.3f} {m('cmu-cc', 'p10'):8.3f} {spread:7.3f} {q_ms}")


def per_seed_lines(names: list[str], results: dict, seeds: list[int], kind: str) -> list[str]:
    """Each setting minus the default per seed; ``both`` where the objective rises on both sets in every seed."""
    lines = []
    for name in names:
        if name == "default" or "default" not in results:
            continue
        parts, wins = [], True
        for seed in seeds:
            d = [np.nanmean(getattr(results[name][ds][seed], a)) - np.nanmean(getattr(results["default"][ds][seed], a))
                 for ds, a in (("bandai1", "xap"), ("bandai1", "xp10"), ("cmu-cc", "ap"), ("cmu-cc", "p10"))]
            parts.append(" ".join(f"{x:+.3f}" for x in d))
            obj = (d[0], d[2]) if kind == "map" else (d[1], d[3])
            wins &= obj[0] > 0 and obj[1] > 0
        lines.append(f"{name:<26} " + " | ".join(parts) + ("   both" if wins else ""))
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", help="comma-separated setting names (default: the whole grid; see --list)")
    parser.add_argument("--quick", action="store_true",
                        help=f"end-to-end check: settings {','.join(QUICK)}, seed 0 (about a minute)")
    parser.add_argument("--seeds", help="k-means seeds (default 0,1; --quick: 0)")
    parser.add_argument("--objective", choices=("map", "p10"), default="map")
    parser.add_argument("--holdout", default="", help="settings to run the real bandai1 style hold-out for")
    parser.add_argument("--json", help="write every per-query figure here (after each setting)")
    parser.add_argument("--merge", nargs="+", default=[], metavar="JSON",
                        help="per-query figures of earlier runs (--json): their settings are not recomputed")
    parser.add_argument("--data", type=Path, default=DATA, help=f"folder of bandai1 and cmu-cc (default {DATA})")
    parser.add_argument("--list", action="store_true")
    args = parser.parse_args()
    if args.list:
        for s in GRID:
            print(f"{s.name:<26} {s.group:<18} build {dict(s.build)} rerank {dict(s.rerank) or dict(s.order)}")
        return
    names = args.settings.split(",") if args.settings else list(QUICK) if args.quick else [s.name for s in GRID]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        raise SystemExit(f"unknown setting(s): {', '.join(unknown)} (see --list)")
    seeds = [int(s) for s in (args.seeds or ("0" if args.quick else "0,1")).split(",")]
    data = {ds: load(ds, args.data) for ds in ("bandai1", "cmu-cc")}
    results: dict = {}
    for path in args.merge:
        for name, per in json.loads(Path(path).read_text()).items():
            results[name] = {ds: {int(s): QueryResults(**v) for s, v in by_seed.items()} for ds, by_seed in per.items()}
    run_grid(names, seeds, data, results, args.json)
    clips = data["bandai1"]
    labels = np.array([c.label for c in clips], dtype=object)
    eligible = {lab for lab in set(labels) if lab and (labels == lab).sum() >= MIN_CLIPS_PER_LABEL}
    styles = np.array([c.meta.get("style", "") for c in clips if c.label in eligible], dtype=object)
    print(f"\ntuning protocols, objective {args.objective} (bandai1: cross-style); d = chosen minus default "
          f"where not tuned (mean over seeds); verdict: change only if every protocol gains out of sample")
    for line in protocols(names, results, seeds, styles, args.objective):
        print(line)
    print("\nper seed, setting minus default (b1 xMAP, b1 xP10, cmu MAP, cmu P10); 'both' = the objective "
          "rises on both sets in every seed")
    for line in per_seed_lines(names, results, seeds, args.objective):
        print(line)
    for name in [n for n in args.holdout.split(",") if n]:
        for seed in seeds:
            t0 = time.perf_counter()
            hmap, hp10 = holdout(SETTINGS[name], data["bandai1"], seed)
            print(f"hold-out bandai1 {name:<26} seed {seed}: MAP {hmap:.3f} P@10 {hp10:.3f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
