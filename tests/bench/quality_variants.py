"""Retrieval quality of scoring variants that were tried and not shipped (a measurement script).

It reproduces the rows of the README's "Quality / What was tried" table that are no
``motionwords eval`` option: average query expansion (AQE), segment "chamfer" scoring, DTW
re-ranking of the vector-space top K, run-length word bigrams as an extra block of words,
and summed cosines of separately indexed vocabularies (the design the shipped
``VocabularySet``, one index over every block's words, replaced). Each dataset is fitted
once per fold with the project's own ``fit_library``; every variant then ranks the library
for every query of that fit (plus the extra fits a variant needs), and MAP and P@10 come
from ``motionwords.clients.retrieval_metrics``. Queries are the clips whose label has at
least 3 clips, left out of their own ranking (``--holdout COLUMN`` instead holds out each
value of a labels column in turn). The baseline is the single vocabulary of Zhang (2008)
(``limb_words=0``, ``root_words=0``), as the table was measured; ``--set key=value``
changes any ``[build]`` setting, e.g. ``--set limb_words=200 --set root_words=32`` runs
the variants on top of the shipped vocabularies. None of these variants is part of the
engine: the README table says why (gains within the k-means seed spread, or a slower,
non-incremental live path).

Usage::

    python tests/bench/quality_variants.py [--data bandai1 cmu-cc] [--variants a,b]
        [--holdout style] [--set key=value ...] [--list]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from motionwords.clients.eval_dtw import decimate
from motionwords.clients.retrieval_metrics import average_precision, precision_at_k
from motionwords.daemon.build import ClipData, fit_library, load_clips, read_labels, vocabulary_blocks, word_counts
from motionwords.daemon.config import BuildConfig, load_config, parse_overrides
from motionwords.daemon.engine.documents import make_documents
from motionwords.daemon.engine.dtw import dtw_matrix
from motionwords.daemon.engine.features import N_FEATURES, N_POSE_FEATURES, column_weights
from motionwords.daemon.engine.index import MotionIndex
from motionwords.daemon.engine.vocabulary import Vocabulary
from motionwords.protocol.errors import ConfigError

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
DATASETS = ("bandai1", "cmu-cc")
#: Build overrides applied before ``--set``: the single vocabulary the table compares against.
BASELINE_OVERRIDES = {"build.limb_words": 0, "build.root_words": 0}
MIN_CLIPS_PER_LABEL = 3
P_AT_K = 10
#: Sakoe-Chiba band of the DTW re-ranking, as a share of the longer sequence.
DTW_BAND = 0.1
#: Column groups and word counts of the separately indexed vocabularies.
GROUPS = {"limbs": (slice(0, 2 * N_POSE_FEATURES), 200), "root": (slice(2 * N_POSE_FEATURES, N_FEATURES), 32)}


def unit(v: np.ndarray) -> np.ndarray:
    """``v / ||v||`` (``v`` itself when 0); the norm is one dot product, like ``np.linalg.norm``."""
    norm = np.sqrt(v @ v)
    return v / norm if norm > 0 else v


def dense_documents(index: MotionIndex) -> np.ndarray:
    """The index's postings as a dense float64 (n_docs, n_words) matrix of ``weight_dw``."""
    out = np.zeros((index.n_docs_, index.n_words))
    posting_word = np.repeat(np.arange(index.n_words), np.diff(index.indptr_))
    out[index.docs_, posting_word] = index.weights_
    return out


def query_idf(index: MotionIndex) -> np.ndarray:
    """Query weight of each word: ``idf_w``, 0 for stop words (float64 (n_words,))."""
    return np.where(index.stop_, 0.0, index.idf_)


def soft_counts(words: np.ndarray, weights: np.ndarray, n_words: int) -> np.ndarray:
    """Histogram float64 (n_words,) of (n_frames, m) words weighted by ``weights``."""
    return np.bincount(words.ravel(), weights=weights.ravel(), minlength=n_words)


def fit_index(library: list[ClipData], config: BuildConfig, frame_words: Callable, n_words: int
              ) -> tuple[MotionIndex, np.ndarray, np.ndarray]:
    """Index of the library's documents over ``frame_words(features) -> (words, weights)``;
    returns the index, its dense documents and its query idf."""
    soft = [frame_words(c.features) for c in library]
    documents = make_documents([c.n_frames for c in library], config.rate_hz,
                               config.segment_window_s, config.segment_hop_s)
    index = MotionIndex(stop_share=config.stop_share).fit(
        [w for w, _ in soft], n_words, documents, config.rate_hz, clip_weights=[q for _, q in soft])
    return index, dense_documents(index), query_idf(index)


class GroupModel:
    """A vocabulary and index of their own over one column group (a separately indexed block)."""

    def __init__(self, library: list[ClipData], config: BuildConfig, columns: slice, n_words: int) -> None:
        self.columns, self.config = columns, config
        frames = np.concatenate([c.features[:, columns] for c in library])
        self.vocabulary = Vocabulary(n_words=n_words, scaling=config.scaling, seed=config.seed,
                                     max_fit_frames=config.max_fit_frames).fit(frames)
        self.index, self.documents, self.idf = fit_index(library, config, self._words, n_words)

    def _words(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.vocabulary.transform_soft(features[:, self.columns], self.config.soft_words,
                                              self.config.soft_width)

    def doc_scores(self, features: np.ndarray) -> np.ndarray:
        """Cosine of every document (float64 (n_docs,)) against a clip of float (n_frames, 41) features."""
        counts = soft_counts(*self._words(features), self.vocabulary.n_words)
        return self.documents @ unit(counts * self.idf)


class BigramModel:
    """The baseline's words plus word bigrams: one index over both, bigrams weighted ``weight``.

    Frames map to the hard words of a coarse vocabulary of ``n_coarse`` words (all columns,
    root columns weighted ``root_weight``); each change of word adds the bigram (previous
    run's word, new word), so a run of equal words counts once however long it lasts.
    """

    def __init__(self, base: FoldModel, n_coarse: int, weight: float) -> None:
        config = base.config
        self.base, self.n_coarse, self.weight = base, n_coarse, weight
        self.coarse = Vocabulary(n_words=n_coarse, scaling=config.scaling, seed=config.seed,
                                 max_fit_frames=config.max_fit_frames,
                                 weights=column_weights(config.root_weight))
        self.coarse.fit(np.concatenate([c.features for c in base.library]))
        self.n_words = base.vocabulary.n_words + n_coarse * n_coarse
        self.index, self.documents, self.idf = fit_index(base.library, config, self._words, self.n_words)

    def _words(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        words, weights = self.base.frame_words(features)
        coarse = self.coarse.transform(features)
        change = np.r_[False, coarse[1:] != coarse[:-1]]
        run = np.cumsum(change)
        run_word = coarse[np.r_[0, np.flatnonzero(change)]]
        previous = np.r_[run_word[0], run_word[:-1]]
        bigram = (previous[run] * self.n_coarse + coarse).astype(np.int32)[:, None]
        bigram_weight = change.astype(np.float32)[:, None] * self.weight
        return (np.concatenate([words, bigram + self.base.vocabulary.n_words], axis=1),
                np.concatenate([weights, bigram_weight], axis=1))

    def doc_scores(self, features: np.ndarray) -> np.ndarray:
        """Cosine of every document (float64 (n_docs,)) against a clip's words and bigrams."""
        return self.documents @ unit(soft_counts(*self._words(features), self.n_words) * self.idf)


class FoldModel:
    """The baseline engine fitted on one fold's library, and the extra models fitted on demand."""

    def __init__(self, library: list[ClipData], config: BuildConfig) -> None:
        self.library, self.config = library, config
        self.vocabulary, self.index, _ = fit_library(library, config)
        self.documents, self.idf = dense_documents(self.index), query_idf(self.index)
        doc_clip = np.asarray(self.index.doc_clip_)
        # Every clip has its whole-clip document, so each clip is one group of the sort.
        self._clip_order = np.argsort(doc_clip, kind="stable")
        self._clip_bounds = np.flatnonzero(np.diff(doc_clip[self._clip_order], prepend=-1))
        self._extras: dict[tuple, object] = {}

    def clip_max(self, doc_scores: np.ndarray) -> np.ndarray:
        """Best document score of each clip: float (..., n_docs) -> (..., n_clips)."""
        return np.maximum.reduceat(doc_scores[..., self._clip_order], self._clip_bounds, axis=-1)

    def query_vector(self, features: np.ndarray) -> np.ndarray:
        """Unit tf-idf query vector float64 (n_words,) of a clip, as every query of the engine counts it."""
        return unit(word_counts(self.vocabulary, features, self.config) * self.idf)

    def frame_words(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each frame's words and weights, (n_frames, m) int32 and float32, as ``word_counts`` counts them."""
        if self.vocabulary.uses_weighted_words(self.config.soft_words):
            return self.vocabulary.transform_soft(features, self.config.soft_words, self.config.soft_width)
        words = self.vocabulary.transform(features)
        return words, np.ones(words.shape, dtype=np.float32)

    def segment_vectors(self, features: np.ndarray, window_s: float, hop_s: float) -> np.ndarray:
        """Unit query vectors float64 (n_segments, n_words) of a clip cut into segments.

        Segments of ``window_s`` start every ``hop_s``, plus one ending at the last frame;
        a clip shorter than a window is one segment.
        """
        words, weights = self.frame_words(features)
        n_frames, rate_hz = features.shape[0], self.config.rate_hz
        window, hop = max(1, round(window_s * rate_hz)), max(1, round(hop_s * rate_hz))
        starts = np.arange(0, max(1, n_frames - window + 1), hop)
        if n_frames > window and starts[-1] + window < n_frames:
            starts = np.append(starts, n_frames - window)
        lengths = np.minimum(starts + window, n_frames) - starts
        frames = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(lengths.sum())
        segment = np.repeat(np.arange(starts.shape[0]), lengths)
        n_words = self.vocabulary.n_words
        keys = segment[:, None] * n_words + words[frames]
        counts = np.bincount(keys.ravel(), weights=weights[frames].ravel(), minlength=starts.shape[0] * n_words)
        # One dot product per row, so each segment is normalised exactly like a whole query.
        return np.array([unit(row) for row in counts.reshape(-1, n_words) * self.idf])

    def group(self, name: str) -> GroupModel:
        """The separately indexed vocabulary ``name`` of :data:`GROUPS`, fitted on first use."""
        if ("group", name) not in self._extras:
            columns, n_words = GROUPS[name]
            self._extras[("group", name)] = GroupModel(self.library, self.config, columns, n_words)
        return self._extras[("group", name)]

    def bigrams(self, n_coarse: int, weight: float) -> BigramModel:
        """The words-plus-bigrams index, fitted on first use."""
        key = ("bigrams", n_coarse, weight)
        if key not in self._extras:
            self._extras[key] = BigramModel(self, n_coarse, weight)
        return self._extras[key]

    def dtw_sequences(self, step: int) -> tuple[list[np.ndarray], Callable[[np.ndarray], np.ndarray]]:
        """Library clips z-scored over the library and averaged over ``step`` frames, and the
        function preparing a query the same way."""
        key = ("dtw", step)
        if key not in self._extras:
            frames = np.concatenate([c.features for c in self.library]).astype(np.float64)
            shift, scale = frames.mean(axis=0), np.maximum(frames.std(axis=0), 1e-3)

            def prepare(features: np.ndarray) -> np.ndarray:
                return decimate((np.asarray(features, dtype=np.float64) - shift) / scale, step)

            self._extras[key] = ([prepare(c.features) for c in self.library], prepare)
        return self._extras[key]


# --------------------------------------------------------------------------- variants

def score_baseline(model: FoldModel, features: np.ndarray, exclude: int | None) -> np.ndarray:
    """The engine's ranking: each clip's best document cosine."""
    return model.clip_max(model.documents @ model.query_vector(features))


def _without(scores: np.ndarray, exclude: int | None) -> np.ndarray:
    out = scores.copy()
    if exclude is not None:
        out[exclude] = -np.inf
    return out


def score_aqe(model: FoldModel, features: np.ndarray, exclude: int | None, *, n_expand: int,
              alpha: float) -> np.ndarray:
    """Average query expansion: add ``alpha`` times the mean whole-clip vector of the top
    ``n_expand`` clips to the query, renormalise, rank again."""
    q = model.query_vector(features)
    ranked = _without(model.clip_max(model.documents @ q), exclude)
    top = np.argsort(-ranked, kind="stable")[:n_expand]
    # Documents 0 .. n_clips-1 are the whole clips, in clip order (make_documents).
    expanded = unit(q + alpha * model.documents[top].mean(axis=0))
    return model.clip_max(model.documents @ expanded)


def score_chamfer(model: FoldModel, features: np.ndarray, exclude: int | None, *, window_s: float,
                  hop_s: float, mix: float) -> np.ndarray:
    """Per clip, the mean over query segments of the segment's best document cosine,
    mixed ``mix : 1 - mix`` with the whole-clip score."""
    whole = score_baseline(model, features, exclude)
    segments = model.segment_vectors(features, window_s, hop_s)
    best = model.clip_max(segments @ model.documents.T)  # (n_segments, n_clips)
    return mix * whole + (1 - mix) * best.mean(axis=0)


def score_dtw_rerank(model: FoldModel, features: np.ndarray, exclude: int | None, *, n_rerank: int,
                     alpha: float, step: int) -> np.ndarray:
    """Re-rank the top ``n_rerank`` clips by the fused rank ``alpha * vsm + (1 - alpha) * dtw``
    (DTW on z-scored features, ``step`` frames averaged, squared distance over summed lengths)."""
    scores = score_baseline(model, features, exclude)
    ranked = _without(scores, exclude)
    top = np.argsort(-ranked, kind="stable")[:n_rerank]
    library, prepare = model.dtw_sequences(step)
    query, others = prepare(features), [library[c] for c in top]
    dist = dtw_matrix([query], DTW_BAND, others=others)[0]
    dist = dist ** 2 / (query.shape[0] + np.array([o.shape[0] for o in others]))
    fused = alpha * np.arange(top.shape[0]) + (1 - alpha) * np.argsort(np.argsort(dist, kind="stable"))
    out = scores.copy()
    # The re-ranked clips go above every other clip, in fused order (ties keep the VSM order).
    out[top[np.argsort(fused, kind="stable")]] = ranked[top[0]] + 1.0 + np.arange(top.shape[0])[::-1] * 1e-3
    return out


def score_bigrams(model: FoldModel, features: np.ndarray, exclude: int | None, *, n_coarse: int,
                  weight: float) -> np.ndarray:
    """Cosine over the baseline's words plus run-length bigrams of a coarse vocabulary."""
    return model.clip_max(model.bigrams(n_coarse, weight).doc_scores(features))


def score_summed(model: FoldModel, features: np.ndarray, exclude: int | None, *,
                 weights: tuple[tuple[str, float], ...]) -> np.ndarray:
    """Weighted sum of document cosines from separate indexes (``"base"``: the baseline's)."""
    total = 0.0
    for name, weight in weights:
        doc_scores = model.documents @ model.query_vector(features) if name == "base" else \
            model.group(name).doc_scores(features)
        total = total + weight * doc_scores
    return model.clip_max(total)


Scorer = Callable[[FoldModel, np.ndarray, "int | None"], np.ndarray]


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    score: Scorer


VARIANTS = {v.name: v for v in (
    Variant("baseline", "the engine's cosine ranking", score_baseline),
    Variant("aqe-m5-a1", "AQE, top 5 whole-clip vectors, alpha 1.0", partial(score_aqe, n_expand=5, alpha=1.0)),
    Variant("aqe-m3-a2", "AQE, top 3 whole-clip vectors, alpha 2.0", partial(score_aqe, n_expand=3, alpha=2.0)),
    Variant("chamfer-w2-h0.5", "segments 2 s every 0.5 s, mean best cosine, mix 0",
            partial(score_chamfer, window_s=2.0, hop_s=0.5, mix=0.0)),
    Variant("dtw-k10-a0.5", "DTW re-rank of the top 10, rank fusion alpha 0.5, step 2",
            partial(score_dtw_rerank, n_rerank=10, alpha=0.5, step=2)),
    Variant("bigrams-k32-l2", "RLE bigrams of 32 coarse words, weight 2.0",
            partial(score_bigrams, n_coarse=32, weight=2.0)),
    Variant("sum-base+.5limbs+.5root", "cosines summed: base + 0.5 limbs (200) + 0.5 root (32)",
            partial(score_summed, weights=(("base", 1.0), ("limbs", 0.5), ("root", 0.5)))),
    Variant("sum-limbs", "limb vocabulary (38 columns, 200 words) alone",
            partial(score_summed, weights=(("limbs", 1.0),))),
    Variant("sum-base+limbs", "cosines summed: base + 1.0 limbs (200)",
            partial(score_summed, weights=(("base", 1.0), ("limbs", 1.0)))),
)}


# --------------------------------------------------------------------------- evaluation

@dataclass(frozen=True)
class Fold:
    name: str
    library: list[int]
    queries: list[int]
    leave_one_out: bool


def make_folds(clips: list[ClipData], holdout: str | None) -> list[Fold]:
    """Leave-one-out over the whole set, or one fold per value of the labels column ``holdout``."""
    labels = [c.label for c in clips]
    eligible = {lab for lab in labels if lab is not None and labels.count(lab) >= MIN_CLIPS_PER_LABEL}
    everything = list(range(len(clips)))
    if holdout is None:
        return [Fold("all", everything, [i for i in everything if labels[i] in eligible], True)]
    folds = []
    for group in sorted({c.meta.get(holdout, "") for c in clips}):
        library = [i for i in everything if clips[i].meta.get(holdout, "") != group]
        known = {labels[i] for i in library}
        queries = [i for i in everything if clips[i].meta.get(holdout, "") == group
                   and labels[i] in eligible and labels[i] in known]
        if queries:
            folds.append(Fold(group, library, queries, False))
    return folds


def rank_metrics(scores: np.ndarray, library_labels: np.ndarray, label: str,
                 exclude: int | None) -> tuple[float, float]:
    """AP and P@10 of one query's clip scores; equal scores rank by clip id."""
    s = _without(np.asarray(scores, dtype=np.float64), exclude)
    order = np.lexsort((np.arange(s.shape[0]), -s))
    if exclude is not None:
        order = order[order != exclude]
    relevant = library_labels[order] == label
    return average_precision(relevant, int(relevant.sum())), precision_at_k(relevant, P_AT_K)


def evaluate(clips: list[ClipData], config: BuildConfig, variants: list[Variant],
             holdout: str | None) -> tuple[dict[str, tuple[float, float, float]], float]:
    """MAP, P@10 (means over folds of per-query means) and seconds of each variant; fit seconds."""
    fold_results = {v.name: ([], [], 0.0) for v in variants}
    fit_s = 0.0
    for fold in make_folds(clips, holdout):
        t0 = time.perf_counter()
        library = [clips[i] for i in fold.library]
        model = FoldModel(library, config)
        fit_s += time.perf_counter() - t0
        labels = np.array([c.label for c in library], dtype=object)
        position = {clip: p for p, clip in enumerate(fold.library)}
        for variant in variants:
            t0 = time.perf_counter()
            aps, pks = [], []
            for q in fold.queries:
                exclude = position[q] if fold.leave_one_out else None
                ap, pk = rank_metrics(variant.score(model, clips[q].features, exclude), labels,
                                      clips[q].label, exclude)
                aps.append(ap)
                pks.append(pk)
            maps, p10s, seconds = fold_results[variant.name]
            maps.append(np.mean(aps))
            p10s.append(np.mean(pks))
            fold_results[variant.name] = (maps, p10s, seconds + time.perf_counter() - t0)
    results = {name: (float(np.mean(m)), float(np.mean(p)), s) for name, (m, p, s) in fold_results.items()}
    return results, fit_s


def build_config(items: list[str]) -> tuple[BuildConfig, dict]:
    """The ``[build]`` settings: :data:`BASELINE_OVERRIDES`, then ``--set`` items (section optional)."""
    overrides = dict(BASELINE_OVERRIDES)
    for key, value in parse_overrides(items).items():
        section, dot, _ = key.partition(".")
        if dot and section != "build":
            raise ConfigError("only [build] settings change these measurements", key=key)
        overrides[key if dot else f"build.{key}"] = value
    return load_config(None, overrides).build, overrides


def describe_baseline(config: BuildConfig, overrides: dict) -> str:
    blocks, n_words, _ = vocabulary_blocks(config)
    vocab = " + ".join(f"{b.name} {k}" + (f" x{b.weight:g}" if b.weight != 1 else "")
                       for b, k in zip(blocks, n_words))
    kind = "single vocabulary" if len(blocks) == 1 else f"{len(blocks)} vocabularies, one index"
    settings = ", ".join(f"{k.removeprefix('build.')}={v}" for k, v in overrides.items())
    return (f"baseline: {vocab} words ({kind}); root_weight {config.root_weight:g}, "
            f"soft_words {config.soft_words}, seed {config.seed}  [build overrides: {settings}]")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", nargs="+", default=list(DATASETS),
                        help=f"dataset folders, or names under {DATA} (default: %(default)s)")
    parser.add_argument("--variants", help="comma-separated variant names (default: all; see --list)")
    parser.add_argument("--holdout", metavar="COLUMN", help="hold out each value of this labels column "
                        "(e.g. style) instead of leave-one-out")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="[build] setting, e.g. limb_words=200 (applied after limb_words=0, root_words=0)")
    parser.add_argument("--list", action="store_true", help="list the variants and exit")
    args = parser.parse_args()
    if args.list:
        for v in VARIANTS.values():
            print(f"{v.name:<26} {v.description}")
        return
    names = args.variants.split(",") if args.variants else list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    try:
        config, overrides = build_config(args.overrides)
    except ConfigError as exc:
        raise SystemExit(f"--set: {exc}") from exc
    print(describe_baseline(config, overrides))
    protocol = f"hold-out by {args.holdout}" if args.holdout else "leave-one-out"
    print(f"{protocol}; queries: labels with >= {MIN_CLIPS_PER_LABEL} clips")
    print(f"{'dataset':<10} {'variant':<26} {'MAP':>7} {'P@10':>7} {'seconds':>8}")
    for item in args.data:
        folder = Path(item) if Path(item).is_dir() else DATA / item
        if not (folder / "labels.csv").is_file():
            raise SystemExit(f"no dataset at {folder} (a folder of .bvh files with labels.csv)")
        t0 = time.perf_counter()
        clips, _ = load_clips(sorted(folder.glob("*.bvh")), config, labels=read_labels(folder / "labels.csv"),
                              progress=None)
        load_s = time.perf_counter() - t0
        results, fit_s = evaluate(clips, config, [VARIANTS[n] for n in names], args.holdout)
        for name, (mean_ap, p10, seconds) in results.items():
            print(f"{folder.name:<10} {name:<26} {mean_ap:7.4f} {p10:7.4f} {seconds:8.1f}", flush=True)
        print(f"{folder.name:<10} ({len(clips)} clips; load {load_s:.1f} s, baseline fit {fit_s:.1f} s; "
              f"extra fits are counted in the first variant needing them)", flush=True)


if __name__ == "__main__":
    main()
