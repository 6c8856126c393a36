"""Hands: per-category AP of bandai1's hand motions and the left/right confusion of generated clips.

Two measurements, per build setting (``--set key=value`` groups separated by ``--variant``):

- bandai1, leave-one-out and cross-style (the query's own style removed): AP and P@10 of the
  categories that use the hands (bye, byebye, guide; call and respond have fewer than 3 clips,
  so they are only library clips), and what fills their top 10 (share per label);
- generated clips (``clients/synth``) of wave, punch and kick, each performed right-handed and
  mirrored (``left_handed``), 6 people per side in the library and 3 more per side as queries:
  the share of a query's top 6 that is its own action *and* side, and the share that is its
  action on the other side (the left/right confusion).

Usage::

    python tests/bench/quality_hands.py [--variant name key=value ...] ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cross_corpus import Model, load, ranking  # noqa: E402

from motionwords.clients import synth  # noqa: E402
from motionwords.clients.retrieval_metrics import average_precision, precision_at_k  # noqa: E402
from motionwords.daemon.config import load_config, parse_overrides  # noqa: E402
from motionwords.daemon.parse_files import clip_features  # noqa: E402
from motionwords.protocol import rigs  # noqa: E402
from motionwords.protocol.kinematics import forward_kinematics  # noqa: E402

HAND_LABELS = ("bye", "byebye", "guide")
SIDED_ACTIONS = ("wave", "punch", "kick")
N_LIBRARY, N_QUERIES = 6, 3


class Synthetic:
    """A generated clip: features, label ``action-side``."""

    def __init__(self, spec: synth.ClipSpec) -> None:
        motion = synth.generate(spec)
        mapping = rigs.map_joints(motion.skeleton.names)
        self.features = clip_features(forward_kinematics(motion)[:, mapping.indices], motion.frame_time_s, 30.0)
        self.action = spec.action
        self.side = "left" if spec.left_handed else "right"
        self.label = f"{spec.action}-{self.side}"
        self.n_frames = self.features.shape[0]
        self.meta: dict[str, str] = {}
        self.id = f"{self.label}-{spec.seed}"


def synthetic(seed_base: int, n: int) -> list[Synthetic]:
    out = []
    for action in SIDED_ACTIONS:
        for left in (False, True):
            for i in range(n):
                rng = np.random.default_rng([seed_base, i, int(left), SIDED_ACTIONS.index(action)])
                out.append(Synthetic(synth.ClipSpec(
                    action, speed=float(rng.uniform(0.8, 1.25)), size=float(rng.uniform(0.85, 1.15)),
                    style=float(rng.uniform(0.75, 1.25)), heading_deg=float(rng.uniform(0, 360)),
                    duration_s=float(rng.uniform(3.0, 5.0)), seed=seed_base * 1000 + i, left_handed=left)))
    return out


def bandai_hands(config, clips) -> list[str]:
    model = Model(clips, config, "linear")
    labels = np.array([c.label for c in clips], dtype=object)
    styles = np.array([c.meta.get("style", "") for c in clips], dtype=object)
    lines = []
    for cross in (False, True):
        for lab in HAND_LABELS:
            aps, pks, fill = [], [], {}
            for q in np.flatnonzero(labels == lab):
                allowed = np.ones(len(clips), dtype=bool)
                allowed[q] = False
                if cross:
                    allowed &= styles != styles[q]
                order = ranking(model.clip_scores(clips[q].features), allowed)
                rel = labels[order] == lab
                aps.append(average_precision(rel, int(rel.sum())))
                pks.append(precision_at_k(rel, 10))
                for other in labels[order[:10]]:
                    fill[other] = fill.get(other, 0) + 1
            total = sum(fill.values())
            top = ", ".join(f"{k} {v / total:.2f}" for k, v in sorted(fill.items(), key=lambda kv: -kv[1])[:4])
            lines.append(f"  {'cross-style' if cross else 'leave-one-out':<13} {lab:<7} AP {np.mean(aps):.3f} "
                         f"P@10 {np.mean(pks):.3f}   top 10: {top}")
    return lines


def sided_confusion(config, library, queries) -> str:
    model = Model(library, config, "linear")
    own, flipped = [], []
    for q in queries:
        order = ranking(model.clip_scores(q.features), np.ones(len(library), dtype=bool))[:N_LIBRARY]
        own.append(np.mean([library[i].label == q.label for i in order]))
        flipped.append(np.mean([library[i].action == q.action and library[i].side != q.side for i in order]))
    return (f"  generated: own action and side in the top {N_LIBRARY} {np.mean(own):.3f}, "
            f"same action other side {np.mean(flipped):.3f} (left/right confusion)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", nargs="+", action="append", metavar="NAME [KEY=VALUE ...]",
                        help="a named build setting (default: the defaults)")
    args = parser.parse_args()
    variants = args.variant or [["default"]]
    clips = load("bandai1")
    library, queries = synthetic(1, N_LIBRARY), synthetic(2, N_QUERIES)
    for name, *items in variants:
        overrides = {k if k.startswith("build.") else f"build.{k}": v for k, v in parse_overrides(items).items()}
        config = load_config(None, overrides).build
        print(f"{name}: {items or 'defaults'}", flush=True)
        for line in bandai_hands(config, clips):
            print(line)
        # The generated library is small (36 clips): the vocabularies shrink to its size.
        small = {**overrides, "build.n_words": 64, "build.limb_words": 64 if config.limb_words else 0,
                 "build.root_words": 16 if config.root_words else 0}
        print(sided_confusion(load_config(None, small).build, library, queries), flush=True)


if __name__ == "__main__":
    main()
