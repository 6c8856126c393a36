"""Left, right: motions that differ only by side stay apart through features, words and index.

Generated clips (``clients/synth``) of one action performed right-handed and mirrored
(``ClipSpec(left_handed=True)``, an exact mirror of the body-frame pose) must not be
confused: the mirror swaps the per-side feature columns exactly, and with the default build
(three vocabularies, z-scoring, root-motion weight, soft words) every query of one side
ranks the clips of its own side first. A control build whose root-motion weight swamps the
single vocabulary shows that the check can fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.build import clip_features, fit_engine, word_counts
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.features import FEATURE_NAMES, N_POSE_FEATURES
from motionwords.protocol import rigs
from motionwords.protocol.kinematics import forward_kinematics


class _Clip:
    """The parts of ``build.ClipData`` that ``fit_engine`` reads."""

    def __init__(self, spec: synth.ClipSpec) -> None:
        motion = synth.generate(spec)
        mapping = rigs.map_joints(motion.skeleton.names)
        positions = forward_kinematics(motion)[:, mapping.indices]
        self.features = clip_features(positions, motion.frame_time_s, 30.0)
        self.label = f"{spec.action}-{'left' if spec.left_handed else 'right'}"
        self.n_frames = self.features.shape[0]


def _spec(action: str, left: bool, i: int, seed_base: int) -> synth.ClipSpec:
    rng = np.random.default_rng([seed_base, i, int(left)])
    return synth.ClipSpec(action, speed=float(rng.uniform(0.85, 1.2)), size=float(rng.uniform(0.9, 1.1)),
                          style=float(rng.uniform(0.8, 1.2)), heading_deg=float(rng.uniform(0, 360)),
                          duration_s=float(rng.uniform(3.0, 4.5)), seed=seed_base * 100 + i, left_handed=left)


ACTIONS = ("wave", "kick")


@pytest.fixture(scope="module")
def sided():
    library = [_Clip(_spec(a, left, i, 1)) for a in ACTIONS for left in (False, True) for i in range(4)]
    queries = [_Clip(_spec(a, left, i, 2)) for a in ACTIONS for left in (False, True) for i in range(2)]
    return library, queries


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
    right = _Clip(synth.ClipSpec("wave", duration_s=2.0, seed=3))
    left = _Clip(synth.ClipSpec("wave", duration_s=2.0, seed=3, left_handed=True))
    swap = _swap_sides(FEATURE_NAMES)
    limbs = slice(0, 2 * N_POSE_FEATURES)
    np.testing.assert_allclose(left.features[:, swap][:, limbs], right.features[:, limbs], atol=1e-4)
    # ... and the waving hand's height is not a small difference: it spans most of a body unit.
    r_up, l_up = FEATURE_NAMES.index("r_hand_up"), FEATURE_NAMES.index("l_hand_up")
    assert (right.features[:, r_up] - right.features[:, l_up]).mean() > 0.5


def _ranked_labels(config: BuildConfig, library, queries) -> list[list[str]]:
    """Each query's ranking of the library, as labels, best first (one fit for all queries)."""
    vocabulary, index, _ = fit_engine(library, config)
    return [[library[h.clip].label for h in index.hits_from_scores(
        index.score_counts(word_counts(vocabulary, q.features, config)), None)] for q in queries]


def _same_side_share(config: BuildConfig, library, queries, k: int = 4) -> float:
    """Share of each query's top k that is the query's own action and side (4 are in the library;
    clips sharing no scored word with the query are not ranked and count as misses)."""
    tops = [ranked[:k] for ranked in _ranked_labels(config, library, queries)]
    return float(np.mean([sum(lab == q.label for lab in top) / k for top, q in zip(tops, queries)]))


DEFAULT_SMALL = BuildConfig(n_words=24, limb_words=24, root_words=8)  # the defaults, sized for 16 clips


def test_default_build_ranks_the_queries_own_side_first(sided):
    library, queries = sided
    for q, ranked in zip(queries, _ranked_labels(DEFAULT_SMALL, library, queries)):
        assert ranked[:4] == [q.label] * 4, (q.label, ranked[:4])


def test_control_root_weight_swamping_one_vocabulary_confuses_sides(sided):
    # With the root columns weighted 100 in a single vocabulary (no limb words), the limbs
    # barely move a frame's word: the check above must then fail, or it could not fail at all.
    library, queries = sided
    swamped = BuildConfig(n_words=24, limb_words=0, root_words=0, root_weight=100.0, soft_words=1)
    assert _same_side_share(swamped, library, queries) < 0.5
