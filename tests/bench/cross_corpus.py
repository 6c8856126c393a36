"""Cross-corpus tuning protocol: which settings help on data they were not tuned on (a measurement script).

For every candidate setting of a grid (build settings, the documents' tf variant, DTW
re-ranking of the top candidates) and every k-means seed, each dev set is fitted once
(leave-one-out: the index holds every clip, each query leaves its own clip out) and every
query's AP and P@10 are kept, in two rankings: leave-one-out, and cross-style (the clips of the
query's own style removed from the ranking and from its relevant set; bandai1 only, cmu-cc has
no style column). Then three tuning protocols pick a setting where it was tuned and score it
where it was not:

- bandai1 -> cmu-cc: the setting with the best bandai1 objective (mean over seeds), scored on cmu-cc;
- cmu-cc -> bandai1: the reverse;
- leave-one-style-out inside bandai1: for each style, the setting best on the other 14 styles'
  queries, scored on that style's queries (the mean over styles is a nested estimate).

Each protocol runs over the whole grid and within each group of settings (a group varies one
default; the default is in every group), so it re-derives each default. The objective is
cross-style MAP on bandai1 and MAP on cmu-cc (``--objective p10`` uses P@10). ``--holdout``
also runs the real cross-style hold-out of bandai1 (vocabulary and index fitted without the
held-out style, 15 fits per setting and seed) for the named settings. Features are loaded once
per dataset (parse cache) and each distinct build is fitted once per seed.

Usage::

    python tests/bench/cross_corpus.py [--settings a,b,...] [--seeds 0,1] [--objective map|p10]
        [--holdout default,name] [--json out.json] [--list]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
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
from motionwords.daemon.engine.rerank import DtwReranker  # noqa: E402
from motionwords.daemon.engine.vocabularies import Block, VocabularySet, fit_vocabulary_set  # noqa: E402
from motionwords.daemon.engine.vocabulary import Vocabulary  # noqa: E402

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
MIN_CLIPS_PER_LABEL = 3
K = 10
#: The 38 limb columns (pose and velocity), without root motion.
LIMBS = tuple(range(38))


@dataclass(frozen=True)
class Setting:
    """One candidate: ``[build]`` overrides, the documents' tf variant, an optional re-ranker."""

    name: str
    group: str
    build: tuple[tuple[str, object], ...] = ()
    tf: str = "linear"
    rerank: tuple[tuple[str, object], ...] = ()
    dtw_only: bool = False

    def config(self, seed: int) -> BuildConfig:
        overrides = {f"build.{k}": v for k, v in self.build}
        overrides["build.seed"] = seed
        return load_config(None, overrides).build

    def fit_key(self, seed: int) -> tuple:
        return (self.build, self.tf, seed)


def _s(name: str, group: str, tf: str = "linear", rerank: dict | None = None, **build: object) -> Setting:
    return Setting(name, group, tuple(sorted(build.items())), tf, tuple(sorted((rerank or {}).items())))


#: The grid: one group per default re-derived (every group also holds "default"), plus ideas.
GRID: tuple[Setting, ...] = (
    _s("default", "all"),
    _s("1V-soft", "vocabularies", limb_words=0, root_words=0),
    _s("no-limb-vocab", "vocabularies", limb_words=0),
    _s("no-root-vocab", "vocabularies", root_words=0),
    _s("zhang-2008", "vocabularies", limb_words=0, root_words=0, soft_words=1, scaling="raw", root_weight=0.01),
    _s("root_weight=1", "root_weight", root_weight=1.0),
    _s("root_weight=2", "root_weight", root_weight=2.0),
    _s("root_weight=8", "root_weight", root_weight=8.0),
    _s("rw2+rootvocab1.0", "root_weight", root_weight=2.0, root_vocab_weight=1.0),
    _s("limb_vocab_weight=1", "vocab_weights", limb_vocab_weight=1.0),
    _s("root_vocab_weight=1", "vocab_weights", root_vocab_weight=1.0),
    _s("hard-words", "soft_words", soft_words=1),
    _s("soft_words=5", "soft_words", soft_words=5),
    _s("segments-1s", "segments", segment_window_s=1.0),
    _s("segments-3s", "segments", segment_window_s=3.0),
    _s("stop_share=1", "stop_share", stop_share=1.0),
    _s("tf-sublinear", "tf", tf="sublinear"),
    _s("tf-bm25", "tf", tf="bm25"),
    _s("rerank-s2-k10-rank.5", "rerank", rerank={"n_candidates": 10, "step": 2, "fusion": "rank", "alpha": 0.5}),
    _s("rerank-s2-k20-rank.5", "rerank", rerank={"n_candidates": 20, "step": 2, "fusion": "rank", "alpha": 0.5}),
    _s("rerank-s2-k20-rank.7", "rerank", rerank={"n_candidates": 20, "step": 2, "fusion": "rank", "alpha": 0.7}),
    _s("rerank-s2-k20-minmax.5", "rerank",
       rerank={"n_candidates": 20, "step": 2, "fusion": "minmax", "alpha": 0.5}),
    _s("rerank-s3-k20-rank.5", "rerank", rerank={"n_candidates": 20, "step": 3, "fusion": "rank", "alpha": 0.5}),
    _s("rerank-limbs-s2-k20-rank.5", "rerank",
       rerank={"n_candidates": 20, "step": 2, "fusion": "rank", "alpha": 0.5, "columns": LIMBS}),
    _s("rerank-limbs-s2-k30-rank.5", "rerank",
       rerank={"n_candidates": 30, "step": 2, "fusion": "rank", "alpha": 0.5, "columns": LIMBS}),
    _s("rerank-limbs-s2-k20-minmax.5", "rerank",
       rerank={"n_candidates": 20, "step": 2, "fusion": "minmax", "alpha": 0.5, "columns": LIMBS}),
    _s("rerank-L32-k10-rank.5", "rerank", rerank={"n_candidates": 10, "length": 32, "fusion": "rank", "alpha": 0.5}),
    _s("rerank-L32-k20-rank.5", "rerank", rerank={"n_candidates": 20, "length": 32, "fusion": "rank", "alpha": 0.5}),
    _s("bm25+rerank", "combined", tf="bm25",
       rerank={"n_candidates": 20, "step": 2, "fusion": "minmax", "alpha": 0.5, "columns": LIMBS}),
    _s("sublinear+rerank", "combined", tf="sublinear",
       rerank={"n_candidates": 20, "step": 2, "fusion": "minmax", "alpha": 0.5, "columns": LIMBS}),
    Setting("dtw", "reference", dtw_only=True),
    Setting("dtw-limbs", "reference", rerank=(("columns", LIMBS),), dtw_only=True),
)
SETTINGS = {s.name: s for s in GRID}


# --------------------------------------------------------------------------- models

#: Fitted k-means vocabularies, shared by every setting that needs the same one: (clip ids,
#: columns, n_words, column weights, scaling, seed, max_fit_frames) -> Vocabulary. Block weights,
#: soft words, tf, stop list and documents do not change k-means, so they cost no refit.
_VOCABULARIES: dict[tuple, Vocabulary] = {}


def fit_vocabularies(clips: list[ClipData], config: BuildConfig) -> VocabularySet:
    """``build.fit_engine``'s vocabulary set, each block's k-means fitted once per process."""
    blocks, n_words, weights = vocabulary_blocks(config)
    frames = None
    vocabularies = []
    for block, k, w in zip(blocks, n_words, weights):
        key = (tuple(c.id for c in clips), block.columns, k, tuple(np.asarray(w).tolist()), config.scaling,
               config.seed, config.max_fit_frames)
        if key not in _VOCABULARIES:
            if frames is None:
                frames = np.concatenate([c.features for c in clips])
            _VOCABULARIES[key] = fit_vocabulary_set(frames[:, list(block.columns)], [Block("x", tuple(range(
                len(block.columns))))], [k], column_weights=[w], scaling=config.scaling, seed=config.seed,
                max_fit_frames=config.max_fit_frames).vocabularies[0]
        vocabularies.append(_VOCABULARIES[key])
    return VocabularySet(vocabularies, blocks, clips[0].features.shape[1])


class Model:
    """One dataset's index fitted with one setting and seed (every clip in the library)."""

    def __init__(self, clips: list[ClipData], config: BuildConfig, tf: str) -> None:
        self.config = config
        self.vocabulary = fit_vocabularies(clips, config)
        documents = make_documents([c.n_frames for c in clips], config.rate_hz, config.segment_window_s,
                                   config.segment_hop_s)
        self.index = MotionIndex(stop_share=config.stop_share, tf=tf)
        if config.soft_words > 1 or not self.vocabulary.is_plain:
            soft = [self.vocabulary.transform_soft(c.features, config.soft_words, config.soft_width) for c in clips]
            self.index.fit([w for w, _ in soft], self.vocabulary.n_words, documents, config.rate_hz,
                           clip_weights=[q for _, q in soft])
        else:
            words = [self.vocabulary.vocabularies[0].transform(c.features) for c in clips]
            self.index.fit(words, self.vocabulary.n_words, documents, config.rate_hz)
        self.documents, self.idf = dense_documents(self.index), query_idf(self.index)
        doc_clip = np.asarray(self.index.doc_clip_)
        self._order = np.argsort(doc_clip, kind="stable")
        self._bounds = np.flatnonzero(np.diff(doc_clip[self._order], prepend=-1))

    def clip_scores(self, features: np.ndarray) -> np.ndarray:
        """Each library clip's best document cosine, float64 (n_clips,)."""
        q = unit(word_counts(self.vocabulary, features, self.config) * self.idf)
        return np.maximum.reduceat((self.documents @ q)[self._order], self._bounds)

    def query_us(self, features: np.ndarray, exclude: int, reranker: DtwReranker | None) -> float:
        """Microseconds of one engine query (words known), plus the re-ranking when given."""
        counts = word_counts(self.vocabulary, features, self.config)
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


def rerank_order(reranker: DtwReranker, features: np.ndarray, order: np.ndarray, scores: np.ndarray) -> np.ndarray:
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
                     dataset: str) -> QueryResults:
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
            models[key] = Model(clips, setting.config(seed), setting.tf)
        model = models[key]
        reranker = DtwReranker(**dict(setting.rerank)).fit([c.features for c in clips]) if setting.rerank else None

        def score_of(q: int) -> np.ndarray:
            return model.clip_scores(clips[q].features)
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
        if model is not None:
            out.us.append(model.query_us(clips[q].features, q, reranker))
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
        model = Model(library, setting.config(seed), setting.tf)
        reranker = DtwReranker(**dict(setting.rerank)).fit([c.features for c in library]) if setting.rerank else None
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


def protocols(names: list[str], results: dict, seeds: list[int], styles: np.ndarray, kind: str) -> list[str]:
    """The three tuning protocols over the whole grid and per group; lines of a table."""
    groups = {"all": names}
    for n in names:
        g = SETTINGS[n].group
        if g not in ("all", "reference"):
            groups.setdefault(g, ["default"] if "default" in names else [])
            groups[g].append(n)
    lines = [f"{'group':<14} {'b1->cmu: chosen':<22} {'cmu d':>7} {'cmu->b1: chosen':<22} {'b1 d':>7} "
             f"{'LOSO b1 d':>9}  LOSO choices"]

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
        lines.append(f"{group:<14} {pick_b1:<22} {d_cmu:+7.3f} {pick_cmu:<22} {d_b1:+7.3f} "
                     f"{np.mean(gains):+9.3f}  {chosen}")
    return lines


def load(name: str) -> list[ClipData]:
    folder = DATA / name
    clips, _ = load_clips(sorted(folder.glob("*.bvh")), BuildConfig(), labels=read_labels(folder / "labels.csv"),
                          progress=None)
    return clips


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", help="comma-separated setting names (default: the whole grid; see --list)")
    parser.add_argument("--seeds", default="0,1", help="k-means seeds (default 0,1)")
    parser.add_argument("--objective", choices=("map", "p10"), default="map")
    parser.add_argument("--holdout", default="", help="settings to run the real bandai1 style hold-out for")
    parser.add_argument("--json", help="write every per-query figure here (after each setting)")
    parser.add_argument("--merge", nargs="+", default=[], metavar="JSON",
                        help="per-query figures of earlier runs (--json): their settings are not recomputed")
    parser.add_argument("--list", action="store_true")
    args = parser.parse_args()
    if args.list:
        for s in GRID:
            print(f"{s.name:<22} {s.group:<14} build {dict(s.build)} tf {s.tf} rerank {dict(s.rerank)}")
        return
    names = args.settings.split(",") if args.settings else [s.name for s in GRID]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        raise SystemExit(f"unknown setting(s): {', '.join(unknown)} (see --list)")
    seeds = [int(s) for s in args.seeds.split(",")]
    data = {ds: load(ds) for ds in ("bandai1", "cmu-cc")}
    models: dict = {}
    dtw_cache: dict = {}
    results: dict = {}
    t_start = time.perf_counter()
    hdr = (f"{'setting':<22} {'b1 MAP':>7} {'b1 P10':>7} {'b1 xMAP':>8} {'b1 xP10':>8} {'cmu MAP':>8} "
           f"{'cmu P10':>8} {'+-seed':>7} {'q ms':>6}")
    print(f"seeds {seeds}; b1 = bandai1 leave-one-out, x = cross-style (own style removed); "
          f"cmu = cmu-cc leave-one-out; +-seed = half the seed range of b1 xMAP; q ms = median engine "
          f"query (VSM + re-ranking) on bandai1")
    print(hdr)
    for path in args.merge:
        for name, per in json.loads(Path(path).read_text()).items():
            results[name] = {ds: {int(s): QueryResults(**v) for s, v in by_seed.items()} for ds, by_seed in per.items()}
    for name in names:
        setting = SETTINGS[name]
        if name not in results or any(s not in results[name]["bandai1"] for s in seeds):
            results[name] = {}
            for ds, clips in data.items():
                results[name][ds] = {}
                for seed in (seeds if not setting.dtw_only else seeds[:1]):
                    results[name][ds][seed] = evaluate_setting(setting, clips, seed, models, dtw_cache, ds)
                if setting.dtw_only:
                    for seed in seeds[1:]:
                        results[name][ds][seed] = results[name][ds][seeds[0]]
            if args.json:
                dump = {n: {ds: {str(s): vars(v) for s, v in per.items()} for ds, per in r.items()}
                        for n, r in results.items()}
                Path(args.json).write_text(json.dumps(dump))
        r = results[name]

        def m(ds: str, attr: str) -> float:
            return float(np.mean([np.nanmean(getattr(r[ds][s], attr)) for s in seeds]))
        spread = np.ptp([np.nanmean(r["bandai1"][s].xap) for s in seeds]) / 2
        us = r["bandai1"][seeds[0]].us
        q_ms = f"{np.median(us) / 1e3:6.2f}" if us else "     -"
        print(f"{name:<22} {m('bandai1', 'ap'):7.3f} {m('bandai1', 'p10'):7.3f} {m('bandai1', 'xap'):8.3f} "
              f"{m('bandai1', 'xp10'):8.3f} {m('cmu-cc', 'ap'):8.3f} {m('cmu-cc', 'p10'):8.3f} {spread:7.3f} {q_ms}",
              flush=True)
    print(f"({time.perf_counter() - t_start:.0f} s)")
    clips = data["bandai1"]
    labels = np.array([c.label for c in clips], dtype=object)
    eligible = {lab for lab in set(labels) if lab and (labels == lab).sum() >= MIN_CLIPS_PER_LABEL}
    styles = np.array([c.meta.get("style", "") for c in clips if c.label in eligible], dtype=object)
    print(f"\ntuning protocols, objective {args.objective} (bandai1: cross-style); d = chosen minus default "
          f"where not tuned (mean over seeds)")
    for line in protocols(names, results, seeds, styles, args.objective):
        print(line)
    print("\nper seed, setting minus default (b1 xMAP, b1 xP10, cmu MAP, cmu P10); 'both' = the objective "
          "rises on both sets in every seed")
    for name in names:
        if name == "default" or "default" not in results:
            continue
        parts, wins = [], True
        for seed in seeds:
            d = [np.nanmean(getattr(results[name][ds][seed], a)) - np.nanmean(getattr(results["default"][ds][seed], a))
                 for ds, a in (("bandai1", "xap"), ("bandai1", "xp10"), ("cmu-cc", "ap"), ("cmu-cc", "p10"))]
            parts.append(" ".join(f"{x:+.3f}" for x in d))
            obj = (d[0], d[2]) if args.objective == "map" else (d[1], d[3])
            wins &= obj[0] > 0 and obj[1] > 0
        print(f"{name:<22} " + " | ".join(parts) + ("   both" if wins else ""))
    for name in [n for n in args.holdout.split(",") if n]:
        for seed in seeds:
            t0 = time.perf_counter()
            hmap, hp10 = holdout(SETTINGS[name], data["bandai1"], seed)
            print(f"hold-out bandai1 {name:<22} seed {seed}: MAP {hmap:.3f} P@10 {hp10:.3f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
