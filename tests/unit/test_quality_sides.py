"""Left, right, both: motions that differ only by side stay apart through features, words and index.

Generated clips (``clients/synth``) of one action performed right-handed, mirrored
(``ClipSpec(left_handed=True)``, an exact mirror of the body-frame pose) and, for the wave,
with both hands (the right-handed take with the left arm's joint channels taken from its
mirror) must not be confused: the mirror swaps the per-side feature columns exactly, the
both-hands take carries each arm's motion, and with the default build (three vocabularies,
z-scoring, root-motion weight, soft words) -- and with raw scaling or a heavier root weight --
every query ranks the clips of its own action *and* side first. A control build whose
root-motion weight swamps the single vocabulary shows that the check can fail.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.build import fit_library, word_counts
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.features import FEATURE_NAMES, N_POSE_FEATURES
from motionwords.daemon.parse_files import clip_features
from motionwords.protocol import rigs
from motionwords.protocol.bvh import Motion
from motionwords.protocol.kinematics import forward_kinematics

SIDES = ("right", "left", "both")
#: Action -> the sides generated. A kick has no "both"; a punch is left out because the
#: generated one alternates both fists (its mirror changes only the stance).
SIDED = {"wave": SIDES, "kick": ("right", "left")}
_ARM = ("Shoulder", "UpperArm", "LowerArm", "Hand")


def _motion(spec: synth.ClipSpec, side: str) -> Motion:
    """``spec`` performed with the right hand, the left (the mirror) or both."""
    if side != "both":
        return synth.generate(dataclasses.replace(spec, left_handed=side == "left"))
    right = synth.generate(dataclasses.replace(spec, left_handed=False))
    left = synth.generate(dataclasses.replace(spec, left_handed=True))
    values = right.values.copy()
    for j, name in enumerate(right.skeleton.names):
        if name.startswith("Left") and name[len("Left"):] in _ARM:
            # Joint j > 0 has three rotation channels after the root's six.
            values[:, 3 + 3 * j: 6 + 3 * j] = left.values[:, 3 + 3 * j: 6 + 3 * j]
    return dataclasses.replace(right, values=values)


class SidedClip:
    """The parts of ``build.ClipData`` that ``fit_library`` reads."""

    def __init__(self, spec: synth.ClipSpec, side: str = "right") -> None:
        motion = _motion(spec, side)
        mapping = rigs.map_joints(motion.skeleton.names)
        positions = forward_kinematics(motion)[:, mapping.indices]
        self.features = clip_features(positions, motion.frame_time_s, 30.0)
        self.label = f"{spec.action}-{side}"
        self.n_frames = self.features.shape[0]
        self.id = f"{self.label}-{spec.seed}"


def sided_spec(action: str, side: str, i: int, seed_base: int) -> synth.ClipSpec:
    rng = np.random.default_rng([seed_base, i, SIDES.index(side)])
    return synth.ClipSpec(action, speed=float(rng.uniform(0.85, 1.2)), size=float(rng.uniform(0.9, 1.1)),
                          style=float(rng.uniform(0.8, 1.2)), heading_deg=float(rng.uniform(0, 360)),
                          duration_s=float(rng.uniform(3.0, 4.5)), seed=seed_base * 100 + i)


def sided_clips(seed_base: int, n: int) -> list[SidedClip]:
    """``n`` generated people per action and side of :data:`SIDED` (``seed_base`` picks them)."""
    return [SidedClip(sided_spec(a, s, i, seed_base), s) for a, sides in SIDED.items() for s in sides
            for i in range(n)]


N_LIBRARY = 4  # clips per action and side in the library (2 more of each query it)


@pytest.fixture(scope="module")
def sided():
    return sided_clips(1, N_LIBRARY), sided_clips(2, 2)


def _swap_sides(names: tuple[str, ...]) -> list[int]:
    """Column permutation that exchanges every r_* feature with its l_* twin."""
    def twin(name: str) -> str:
        for a, b in (("r_", "l_"), ("l_", "r_")):
            for prefix in ("", "d_"):
                if name.startswith(prefix + a):
                    return prefix + b + name[len(prefix + a):]
        return name
    return [names.index(twin(n)) for n in names]


def test_a_mirrored_performance_swaps_the_per_side_columns_exactly():
    right = SidedClip(synth.ClipSpec("wave", duration_s=2.0, seed=3))
    left = SidedClip(synth.ClipSpec("wave", duration_s=2.0, seed=3), "left")
    swap = _swap_sides(FEATURE_NAMES)
    limbs = slice(0, 2 * N_POSE_FEATURES)
    np.testing.assert_allclose(left.features[:, swap][:, limbs], right.features[:, limbs], atol=1e-4)
    # ... and the waving hand's height is not a small difference: it spans most of a body unit.
    r_up, l_up = FEATURE_NAMES.index("r_hand_up"), FEATURE_NAMES.index("l_hand_up")
    assert (right.features[:, r_up] - right.features[:, l_up]).mean() > 0.5


def test_a_both_hands_take_moves_each_arm_as_its_one_handed_take():
    spec = synth.ClipSpec("wave", duration_s=2.0, seed=3)
    right, left, both = (SidedClip(spec, side) for side in SIDES)
    col = FEATURE_NAMES.index
    # An elbow's bend depends on its own arm's joints only: each is the one-handed take's.
    np.testing.assert_allclose(both.features[:, col("r_elbow_bend")], right.features[:, col("r_elbow_bend")],
                               atol=1e-4)
    np.testing.assert_allclose(both.features[:, col("l_elbow_bend")], left.features[:, col("l_elbow_bend")],
                               atol=1e-4)
    # Both hands up: each as high as the waving hand of a one-handed take, far above the idle one.
    r_up, l_up = both.features[:, col("r_hand_up")].mean(), both.features[:, col("l_hand_up")].mean()
    assert abs(l_up - left.features[:, col("l_hand_up")].mean()) < 0.2
    assert min(r_up, l_up) - right.features[:, col("l_hand_up")].mean() > 0.5


def _ranked_labels(config: BuildConfig, library, queries) -> list[list[str]]:
    """Each query's ranking of the library, as labels, best first (one fit for all queries)."""
    vocabulary, index, _ = fit_library(library, config)
    return [[library[h.clip].label for h in index.hits_from_scores(
        index.score_counts(word_counts(vocabulary, q.features, config)), None)] for q in queries]


def _same_side_share(config: BuildConfig, library, queries, k: int = N_LIBRARY) -> float:
    """Share of each query's top k that is the query's own action and side (k are in the library;
    clips sharing no scored word with the query are not ranked and count as misses)."""
    tops = [ranked[:k] for ranked in _ranked_labels(config, library, queries)]
    return float(np.mean([sum(lab == q.label for lab in top) / k for top, q in zip(tops, queries)]))


SMALL = {"n_words": 24, "limb_words": 24, "root_words": 8}  # the defaults' vocabularies, sized for 20 clips


@pytest.mark.parametrize("overrides", [{}, {"scaling": "raw"}, {"root_weight": 8.0}],
                         ids=["defaults", "raw-scaling", "root-weight-8"])
def test_every_query_ranks_its_own_action_and_side_first(sided, overrides):
    library, queries = sided
    config = BuildConfig(**SMALL, **overrides)
    for q, ranked in zip(queries, _ranked_labels(config, library, queries)):
        assert ranked[:N_LIBRARY] == [q.label] * N_LIBRARY, (q.label, ranked[:N_LIBRARY])


def test_control_root_weight_swamping_one_vocabulary_confuses_sides(sided):
    # With the root columns weighted 100 in a single vocabulary (no limb words), the limbs
    # barely move a frame's word: the check above must then fail, or it could not fail at all.
    library, queries = sided
    swamped = BuildConfig(n_words=24, limb_words=0, root_words=0, root_weight=100.0, soft_words=1)
    assert _same_side_share(swamped, library, queries) < 0.5
