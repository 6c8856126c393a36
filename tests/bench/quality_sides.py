"""Left, right, both: bandai1's hand categories and generated one- and two-handed clips, per build setting.

A measurement script (figures, no assertions; the assertions are in
``tests/unit/test_quality_sides.py``). For each named build setting and k-means seed:

- bandai1, leave-one-out and cross-style (the query's own style removed from its ranking and
  its relevant set): AP and P@10 of the categories that use the hands as queries (bye = wave
  one hand, byebye = wave both, guide; call has 2 clips of one style, so leave-one-out only;
  respond has 1 and is only a library clip), and the confusion among them: the share of
  each category's top 10 taken by bye, byebye, guide, call, respond, bow and the rest;
- generated clips (the unit test's generator): wave with the right hand, the left (the
  mirror) and both, and kick right / left, 6 people per class in the library and 3 more per
  class querying: the share of a query's top 6 that is its own action and side, and the
  side confusion (its action, another side).

Labels only score. Usage::

    python tests/bench/quality_sides.py [--seeds 0,1] [--variant NAME key=value ...] ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))

from cross_corpus import Model, load, ranking  # noqa: E402
from test_quality_sides import SidedClip, sided_clips  # noqa: E402

from motionwords.clients.retrieval_metrics import average_precision, precision_at_k  # noqa: E402
from motionwords.daemon.config import BuildConfig, load_config, parse_overrides  # noqa: E402

QUERY_LABELS = ("bye", "byebye", "guide", "call")
COLUMNS = ("bye", "byebye", "guide", "call", "respond", "bow")
N_LIBRARY, N_QUERIES = 6, 3
K = 10


def hand_figures(model: Model, clips: list, cross: bool) -> dict[str, tuple[float, float, dict[str, float]]]:
    """Per query label: mean AP, mean P@10 and the shares of its top 10 by label (COLUMNS + other)."""
    labels = np.array([c.label for c in clips], dtype=object)
    styles = np.array([c.meta.get("style", "") for c in clips], dtype=object)
    out = {}
    for lab in QUERY_LABELS:
        aps, pks, fill = [], [], dict.fromkeys(COLUMNS + ("other",), 0)
        for q in np.flatnonzero(labels == lab):
            allowed = np.ones(len(clips), dtype=bool)
            allowed[q] = False
            if cross:
                allowed &= styles != styles[q]
            order = ranking(model.clip_scores(clips[q].features, model.counts[q]), allowed)
            rel = labels[order] == lab
            if not rel.any():
                continue
            aps.append(average_precision(rel, int(rel.sum())))
            pks.append(precision_at_k(rel, K))
            for other in labels[order[:K]]:
                fill[other if other in COLUMNS else "other"] += 1
        if aps:
            total = sum(fill.values())
            out[lab] = (float(np.mean(aps)), float(np.mean(pks)), {k: v / total for k, v in fill.items()})
    return out


def side_figures(config: BuildConfig, library: list[SidedClip], queries: list[SidedClip]) -> tuple[float, float]:
    """Own action and side in the top N_LIBRARY; same action, another side (the side confusion)."""
    model = Model(library, config)  # type: ignore[arg-type]  # SidedClip has the parts of ClipData it reads
    own, other_side = [], []
    for q in queries:
        order = ranking(model.clip_scores(q.features), np.ones(len(library), dtype=bool))[:N_LIBRARY]
        action = q.label.split("-")[0]
        own.append(np.mean([library[i].label == q.label for i in order]))
        other_side.append(np.mean([library[i].label != q.label and library[i].label.startswith(action + "-")
                                   for i in order]))
    return float(np.mean(own)), float(np.mean(other_side))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", nargs="+", action="append", metavar="NAME [KEY=VALUE ...]",
                        help="a named build setting (default: the defaults)")
    parser.add_argument("--seeds", default="0,1", help="k-means seeds (default 0,1)")
    args = parser.parse_args()
    variants = args.variant or [["default"]]
    seeds = [int(s) for s in args.seeds.split(",")]
    clips = load("bandai1")
    library, queries = sided_clips(11, N_LIBRARY), sided_clips(12, N_QUERIES)
    print(f"seeds {seeds}; AP / P@10 mean over seeds; top-10 shares by label: {', '.join(COLUMNS)}, other")
    for name, *items in variants:
        overrides = {k if k.startswith("build.") else f"build.{k}": v for k, v in parse_overrides(items).items()}
        print(f"\n{name}: {' '.join(items) or 'defaults'}", flush=True)
        figures = {}
        for seed in seeds:
            model = Model(clips, load_config(None, {**overrides, "build.seed": seed}).build)
            for cross in (False, True):
                for lab, fig in hand_figures(model, clips, cross).items():
                    figures.setdefault((cross, lab), []).append(fig)
        for (cross, lab), figs in figures.items():
            shares = {k: np.mean([f[2][k] for f in figs]) for k in COLUMNS + ("other",)}
            print(f"  {'cross-style' if cross else 'leave-one-out':<13} {lab:<7} "
                  f"AP {np.mean([f[0] for f in figs]):.3f} "
                  f"P@10 {np.mean([f[1] for f in figs]):.3f}   top 10: "
                  + " ".join(f"{shares[k]:.2f}" for k in COLUMNS + ("other",)))
        # The generated library is small (30 clips): the vocabularies shrink to its size.
        small = {**overrides, "build.n_words": 48, "build.limb_words": 48 if "build.limb_words" not in overrides
                 or overrides["build.limb_words"] else 0,
                 "build.root_words": 12 if "build.root_words" not in overrides or overrides["build.root_words"] else 0}
        sides = [side_figures(load_config(None, {**small, "build.seed": seed}).build, library, queries)
                 for seed in seeds]
        print(f"  generated (wave right/left/both, kick right/left): own action and side in the top {N_LIBRARY} "
              f"{np.mean([s[0] for s in sides]):.3f}, same action other side {np.mean([s[1] for s in sides]):.3f}",
              flush=True)


if __name__ == "__main__":
    main()
