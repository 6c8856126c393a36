"""build.root_smooth_s (engine/root_smoothing.py): the root-motion columns averaged over the last frames,
the same bits offline and live, and 0 keeping every feature as it was."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.build import build_index, fit_library, load_clips, word_counts
from motionwords.daemon.config import BuildConfig, build_config_from_index, load_config
from motionwords.daemon.engine.features import FEATURE_NAMES, N_FEATURES, S_ROOT
from motionwords.daemon.engine.root_smoothing import RootSmoother, smooth_frames, smooth_root_motion
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.parse_files import clip_features
from motionwords.daemon.streams import LiveParams, StreamPipeline, feature_rows
from motionwords.protocol import rigs
from motionwords.protocol.errors import ConfigError
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame

TURN = FEATURE_NAMES.index("turn_left")


def random_rows(n: int, seed: int = 0) -> np.ndarray:
    rows = np.random.default_rng(seed).normal(size=(n, N_FEATURES)).astype(np.float32)
    rows[0, S_ROOT] = 0.0  # a segment's frame 0 has no root motion
    return rows


def test_each_frame_is_the_mean_of_its_last_n_frames_frame_0_not_counted():
    rows = random_rows(40)
    out = smooth_root_motion(rows, 5)
    raw = rows[:, S_ROOT].astype(np.float64)
    assert np.all(out[0, S_ROOT] == 0.0)
    for i in range(1, 40):
        window = raw[max(1, i - 4): i + 1]
        np.testing.assert_allclose(out[i, S_ROOT], window.mean(axis=0), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(out[:, :S_ROOT.start], rows[:, :S_ROOT.start])  # limb columns untouched
    assert out.dtype == np.float32 and out is not rows


def test_one_frame_or_zero_seconds_leaves_the_rows_as_they_are():
    rows = random_rows(10)
    assert smooth_root_motion(rows, 1) is rows
    assert smooth_frames(0.0, 30.0) == 1 and smooth_frames(0.5, 30.0) == 15 and smooth_frames(0.5, 120.0) == 60
    with pytest.raises(ValueError, match="n_frames"):
        RootSmoother(0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batches_of_any_size_give_the_bits_of_the_whole_clip(seed):
    rng = np.random.default_rng(seed)
    rows = random_rows(300, seed)
    whole = smooth_root_motion(rows, 15)
    smoother, parts, i = RootSmoother(15), [], 0
    while i < rows.shape[0]:
        k = int(rng.integers(0, 20))
        parts.append(smoother.apply(rows[i: i + k], first=i == 0))
        i += k
    assert np.array_equal(np.concatenate(parts), whole)


def test_a_new_segment_starts_afresh():
    a, b = random_rows(50, 1), random_rows(30, 2)
    smoother = RootSmoother(10)
    live = np.concatenate([smoother.apply(a, first=True), smoother.apply(b[:7], first=True),
                           smoother.apply(b[7:], first=False)])
    assert np.array_equal(live, np.concatenate([smooth_root_motion(a, 10), smooth_root_motion(b, 10)]))


def test_a_turn_hidden_by_sway_frame_by_frame_stands_out_once_averaged():
    # A gait's yaw sway (+-0.8 rad/s at 2 steps/s) around a straight walk and a slow left turn (0.3 rad/s).
    t = np.arange(1, 151) / 30.0
    sway = 0.8 * np.sin(2 * np.pi * 2.0 * t)
    straight, turning = np.zeros((151, N_FEATURES), np.float32), np.zeros((151, N_FEATURES), np.float32)
    straight[1:, TURN], turning[1:, TURN] = sway, sway + 0.3
    raw_overlap = np.mean(turning[30:, TURN] < straight[30:, TURN].max())
    assert raw_overlap > 0.5  # frame by frame most of the turn lies inside the straight walk's range
    s, u = smooth_root_motion(straight, 15)[30:, TURN], smooth_root_motion(turning, 15)[30:, TURN]
    assert u.min() > s.max()  # averaged over one step's period, every frame tells them apart


def test_the_key_defaults_to_half_a_second_and_is_range_checked():
    assert load_config().build.root_smooth_s == 0.5
    assert load_config(None, {"build.root_smooth_s": 0.0}).build.root_smooth_s == 0.0  # off
    for bad in (-0.1, 5.5):
        with pytest.raises(ConfigError, match="build.root_smooth_s"):
            load_config(None, {"build.root_smooth_s": bad})


@pytest.fixture(scope="module")
def smoothed_index(tmp_path_factory):
    lib = tmp_path_factory.mktemp("smooth-lib")
    specs = [synth.ClipSpec(a, duration_s=3.0, seed=i) for i, a in enumerate(("walk", "wave", "squat"))]
    paths = synth.write_library(lib, specs)
    config = load_config(None, {"build.n_words": 32, "build.n_jobs": 1, "build.root_smooth_s": 0.5,
                                "build.cache_dir": str(tmp_path_factory.mktemp("smooth-cache"))})
    out = tmp_path_factory.mktemp("smooth-idx") / "index"
    build_index([lib], out, config.build, labels_csv=lib / "labels.csv", progress=None)
    return out, paths, config


def test_the_build_smooths_the_clip_features_and_records_it(smoothed_index):
    out, paths, config = smoothed_index
    assert Engine.load(out).root_smooth_frames == 15
    smoothed, _ = load_clips([paths[0]], config.build, progress=None)
    plain, _ = load_clips([paths[0]], load_config(None, {"build.n_jobs": 1, "build.root_smooth_s": 0.0}).build,
                          progress=None)
    assert np.array_equal(smoothed[0].features, smooth_root_motion(plain[0].features, 15))
    assert not np.array_equal(smoothed[0].features, plain[0].features)


def test_live_rows_of_a_smoothed_index_are_the_offline_rows(smoothed_index):
    out, _, config = smoothed_index
    engine = Engine.load(out)
    motion = synth.generate(synth.ClipSpec("walk", duration_s=3.0, seed=3, heading_deg=40.0))
    names = tuple(motion.skeleton.names)
    positions = forward_kinematics(motion).astype(np.float32)
    canonical = positions[:, rigs.map_joints(names).indices].astype(np.float64)
    offline = smooth_root_motion(clip_features(canonical, motion.frame_time_s, 30.0), 15)
    pipeline = StreamPipeline("s", engine, LiveParams.from_config(config), names, "y")
    steps, rows = [], []
    for i, p in enumerate(positions):
        step = pipeline.advance(Frame(stream="s", seq=i, t=i * motion.frame_time_s, positions=p, joints=names), 0.0)
        if step is None:
            continue
        steps.append(step)
        if len(steps) == 3 or i % 7 == 0:  # groups of several steps, and steps alone
            rows += feature_rows(steps) if len(steps) > 1 else [steps[0].rows()]
            steps = []
    rows += feature_rows(steps) if steps else []
    live = np.concatenate(rows)
    assert live.shape[0] >= offline.shape[0] - 1
    assert np.array_equal(live, offline[: live.shape[0]])
    assert np.abs(live[:, S_ROOT]).max() > 0  # the walk moves: a real comparison


def test_smoothed_root_motion_keeps_left_right_and_both_hands_apart():
    # tests/unit/test_quality_sides.py's generated waves (right, left, both) and kicks (right, left),
    # every clip's root motion averaged over 0.5 s as a build with build.root_smooth_s = 0.5 does.
    from test_quality_sides import N_LIBRARY, SMALL, sided_clips

    def smoothed(clips):
        out = []
        for c in clips:
            c = copy.copy(c)
            c.features = smooth_root_motion(c.features, smooth_frames(0.5, 30.0))
            out.append(c)
        return out

    library, queries = smoothed(sided_clips(1, N_LIBRARY)), smoothed(sided_clips(2, 2))
    config = BuildConfig(**SMALL, root_smooth_s=0.5)
    vocabulary, index, _ = fit_library(library, config)
    for q in queries:
        hits = index.hits_from_scores(index.score_counts(word_counts(vocabulary, q.features, config)), N_LIBRARY)
        assert [library[h.clip].label for h in hits] == [q.label] * N_LIBRARY, q.label


def test_an_index_that_does_not_record_the_key_is_served_as_it_was_built(smoothed_index, tmp_path):
    # Indexes written before build.root_smooth_s existed were built with per-frame root
    # columns: loading one must not apply today's default (0.5 s) to its live and query rows.
    out, _, _ = smoothed_index
    old = tmp_path / "old"
    shutil.copytree(out, old)
    manifest = json.loads((old / "manifest.json").read_text(encoding="utf-8"))
    recorded = manifest["config"]["build"] if "build" in manifest["config"] else manifest["config"]
    assert recorded.pop("root_smooth_s") == 0.5
    (old / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    assert Engine.load(out).root_smooth_frames == 15
    assert Engine.load(old).root_smooth_frames == 1
    assert build_config_from_index(recorded).root_smooth_s == 0.0
    assert load_config().build.root_smooth_s == 0.5  # while new builds smooth
