"""Per-action AP and the confusions issue 15 names: walks against walking turns, hand gestures (a measurement script).

For each named build setting (``--variant NAME key=value ...``) and k-means seed, each dev set is
fitted once with every clip in the library (cross_corpus.py's ``Model``) and every query of a
category with at least 3 clips is ranked leave-one-out and, on bandai1, cross-style (the
query's own style removed from its ranking and relevant set), by the cosine alone and with the
shipped order re-rank (``[rerank]`` defaults, ``order.make_reranker``). Printed:

- per action: AP (leave-one-out, cross-style) for cosine and cosine + re-rank, mean over seeds;
  cmu-cc's actions leave-one-out;
- the confusion inside two groups: the share of each query category's cross-style top 10 taken
  by every label of its group (walk, walk-back, walk-left, walk-right; bye, byebye, guide,
  call, respond, bow) and by the rest;
- where the root-motion signal goes: per vocabulary block, its words, how many the stop list
  drops and the share of the block's word mass the walking clips lose to it;
- the root-motion columns per walking category (mean and spread of the forward and sideways
  speed and the turn rate over each clip, heading change over the clip).

Labels only score. Usage::

    OMP_NUM_THREADS=1 python tests/bench/quality_actions.py [--seeds 0,1] [--variant NAME [key=value ...]] ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cross_corpus import MIN_CLIPS_PER_LABEL, K, Model, load, metrics, ranking  # noqa: E402

from motionwords.daemon.config import load_config, parse_overrides  # noqa: E402
from motionwords.daemon.engine.features import FEATURE_NAMES  # noqa: E402
from motionwords.daemon.engine.order import RerankParams, make_reranker  # noqa: E402

WALKS = ("walk", "walk-back", "walk-left", "walk-right")
HANDS = ("bye", "byebye", "guide", "call", "respond", "bow")
GROUPS = {"walks": WALKS, "hands": HANDS}


def build_overrides(items: list[str]) -> dict[str, object]:
    """``key=value`` items as ``build.key`` config overrides (a ``section.`` prefix is kept)."""
    return {k if "." in k else f"build.{k}": v for k, v in parse_overrides(items).items()}


def rank_all(model: Model, clips: list, reranker, cross: bool) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Every eligible query's ranking (cosine, re-ranked), leave-one-out or cross-style."""
    labels = np.array([c.label for c in clips], dtype=object)
    styles = np.array([c.meta.get("style", "") for c in clips], dtype=object)
    eligible = {lab for lab in set(labels) if lab and (labels == lab).sum() >= MIN_CLIPS_PER_LABEL}
    out = {}
    for q in (i for i in range(len(clips)) if labels[i] in eligible):
        scores = model.clip_scores(clips[q].features, model.counts[q])
        allowed = np.ones(len(clips), dtype=bool)
        allowed[q] = False
        if cross:
            allowed &= styles != styles[q]
        order = ranking(scores, allowed)
        n = reranker.n_candidates
        top, _ = reranker.rerank(clips[q].features, order[:n], scores[order[:n]])
        out[q] = (order, np.concatenate([top, order[n:]]))
    return out


def action_figures(clips: list, rankings: dict) -> dict[str, tuple[float, float, float, float]]:
    """Per label: AP cosine, AP re-ranked, P@10 cosine, P@10 re-ranked."""
    labels = np.array([c.label for c in clips], dtype=object)
    per: dict[str, list[tuple[float, float, float, float]]] = {}
    for q, (plain, reranked) in rankings.items():
        ap0, p0 = metrics(plain, labels, labels[q])
        ap1, p1 = metrics(reranked, labels, labels[q])
        if not np.isnan(ap0):
            per.setdefault(labels[q], []).append((ap0, ap1, p0, p1))
    return {lab: tuple(np.mean(v, axis=0)) for lab, v in per.items()}  # type: ignore[misc]


def confusion(clips: list, rankings: dict, group: tuple[str, ...], which: int) -> dict[str, dict[str, float]]:
    """Share of each group label's top 10 taken by each group label and by the rest."""
    labels = np.array([c.label for c in clips], dtype=object)
    out = {}
    for lab in group:
        fill = dict.fromkeys(group + ("other",), 0.0)
        qs = [q for q in rankings if labels[q] == lab]
        for q in qs:
            for other in labels[rankings[q][which][:K]]:
                fill[other if other in group else "other"] += 1.0 / (K * len(qs))
        if qs:
            out[lab] = fill
    return out


def stop_mass(model: Model, clips: list) -> list[str]:
    """Per vocabulary block: words, stop words, and the share of walking clips' word mass stopped."""
    stop = model.index.stop_
    offsets = model.vocabulary.offsets_
    labels = [c.label for c in clips]
    lines = []
    for b, block in enumerate(model.vocabulary.blocks):
        lo, hi = int(offsets[b]), int(offsets[b + 1])
        shares = []
        for group in (WALKS, ("run", "dash"), HANDS):
            mass = sum(model.counts[i][lo:hi] for i, lab in enumerate(labels) if lab in group)
            shares.append(float(mass[stop[lo:hi]].sum() / max(mass.sum(), 1e-12)))
        lines.append(f"  block {block.name:<6} {hi - lo:4d} words, {int(stop[lo:hi].sum()):3d} stopped; word mass "
                     f"stopped: walks {shares[0]:.2f}, run/dash {shares[1]:.2f}, hands {shares[2]:.2f}")
    return lines


def root_columns(clips: list) -> list[str]:
    """Root-motion columns per walking category: clip means (spread over clips) and the in-clip std."""
    cols = [FEATURE_NAMES.index(n) for n in ("root_forward", "root_right", "turn_left")]
    lines = []
    for lab in WALKS + ("run", "dash"):
        fs = [c.features[:, cols].astype(np.float64) for c in clips if c.label == lab]
        if not fs:
            continue
        means = np.array([f.mean(axis=0) for f in fs])
        stds = np.array([f.std(axis=0) for f in fs])
        heading = np.array([f[:, 2].sum() / 30.0 for f in fs])
        lines.append(f"  {lab:<10} n {len(fs):2d}  forward {means[:, 0].mean():+5.2f} (in-clip std "
                     f"{stds[:, 0].mean():.2f})  right {means[:, 1].mean():+5.2f} [{means[:, 1].min():+.2f}, "
                     f"{means[:, 1].max():+.2f}] (std {stds[:, 1].mean():.2f})  turn {means[:, 2].mean():+.3f} rad/s "
                     f"(std {stds[:, 2].mean():.2f})  heading change {heading.mean():+.2f} "
                     f"[{heading.min():+.2f}, {heading.max():+.2f}] rad")
    return lines


def run_variant(name: str, items: list[str], seeds: list[int], data: dict[str, list]) -> None:
    overrides = build_overrides(items)
    print(f"\n== {name}: {' '.join(items) or 'defaults'}", flush=True)
    figs: dict[tuple[str, bool], list[dict]] = {}
    conf: dict[tuple[str, int], list[dict]] = {}
    for seed in seeds:
        config = load_config(None, {**overrides, "build.seed": seed})
        params = RerankParams(**{**vars_of(config.rerank), "method": "order"})
        for ds, clips in data.items():
            model = Model(clips, config.build)
            reranker = make_reranker(params, [c.features for c in clips], config.build.rate_hz)
            for cross in (False, True) if ds == "bandai1" else (False,):
                rankings = rank_all(model, clips, reranker, cross)
                figs.setdefault((ds, cross), []).append(action_figures(clips, rankings))
                if ds == "bandai1" and cross:
                    for which in (0, 1):
                        for g, group in GROUPS.items():
                            conf.setdefault((g, which), []).append(confusion(clips, rankings, group, which))
            if ds == "bandai1" and seed == seeds[0]:
                for line in stop_mass(model, clips):
                    print(line)
    print(f"  {'set':<8} {'action':<11} {'LOO AP':>7} {'+order':>7} {'x AP':>7} {'+order':>7}   (mean of seeds)")
    for ds in data:
        loo = figs[(ds, False)]
        cross = figs.get((ds, True))
        all_maps = []
        for lab in sorted(loo[0]):
            a = np.mean([f[lab] for f in loo], axis=0)
            x = np.mean([f[lab] for f in cross], axis=0) if cross else [np.nan] * 4
            all_maps.append((a, x))
            print(f"  {ds:<8} {lab:<11} {a[0]:7.3f} {a[1]:7.3f} {x[0]:7.3f} {x[1]:7.3f}")
    for (g, which), per_seed in sorted(conf.items()):
        group = GROUPS[g]
        print(f"  cross-style top-10 shares, {'cosine' if which == 0 else '+ order re-rank'}: "
              + " ".join(f"{lab:>8}" for lab in group + ("other",)))
        for lab in group:
            if lab not in per_seed[0]:
                continue
            row = [np.mean([s[lab][o] for s in per_seed]) for o in group + ("other",)]
            print(f"    {lab:<10}" + " ".join(f"{v:8.2f}" for v in row))


def vars_of(params: object) -> dict:
    return {f: getattr(params, f) for f in params.__dataclass_fields__}  # type: ignore[attr-defined]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", nargs="+", action="append", metavar="NAME [KEY=VALUE ...]",
                        help="a named build setting (default: the defaults)")
    parser.add_argument("--seeds", default="0,1", help="k-means seeds (default 0,1)")
    parser.add_argument("--roots", action="store_true", help="also print bandai1's root-motion columns per walk")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    data = {ds: load(ds) for ds in ("bandai1", "cmu-cc")}
    if args.roots:
        print("bandai1 root-motion columns, per clip (body units/s, rad/s; heading change = turn summed over the clip)")
        for line in root_columns(data["bandai1"]):
            print(line)
    for name, *items in args.variant or [["default"]]:
        run_variant(name, items, seeds, data)


if __name__ == "__main__":
    main()
