"""Relational features, resampling and the live StreamFeaturizer (engine/features.py, engine/stream_features.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionwords.daemon.engine.features import (
    ANALYSIS_RATE_HZ,
    FEATURE_NAMES,
    FEATURES,
    N_FEATURES,
    N_POSE_FEATURES,
    ROOT_MOTION_NAMES,
    column_weights,
    frame_times,
    pose_features,
    relational_features,
    resample,
)
from motionwords.daemon.engine.stream_features import StreamFeaturizer, finish_many
from motionwords.protocol.rigs import CANONICAL_JOINTS

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
COL = {name: i for i, name in enumerate(FEATURE_NAMES)}

# Hand-built T-pose, facing +Z (its right is -X), humerus 0.3 on both sides; the right
# forearm points forward: elbow (-0.5, 1.5, 0) -> wrist (-0.5, 1.5, 0.3).
T_POSE = np.array(
    [
        [0.0, 1.0, 0.0],  # root
        [0.0, 1.5, 0.0],  # neck
        [0.0, 1.7, 0.0],  # head
        [0.1, 1.0, 0.0],  # l_hip
        [0.1, 0.55, 0.0],  # l_knee
        [0.1, 0.1, 0.0],  # l_ankle
        [-0.1, 1.0, 0.0],  # r_hip
        [-0.1, 0.55, 0.0],  # r_knee
        [-0.1, 0.1, 0.0],  # r_ankle
        [0.2, 1.5, 0.0],  # l_shoulder
        [0.5, 1.5, 0.0],  # l_elbow
        [0.8, 1.5, 0.0],  # l_wrist
        [-0.2, 1.5, 0.0],  # r_shoulder
        [-0.5, 1.5, 0.0],  # r_elbow
        [-0.5, 1.5, 0.3],  # r_wrist
    ]
)

# s = 0.3; e_r = (-1, 0, 0), e_f = e_u x e_r = (0, 0, 1). Every value by hand:
T_POSE_EXPECTED = {
    "r_hand_front": 0.3 / 0.3,  # wrist z 0.3 ahead of root z 0 -> exactly 1 humerus
    "l_hand_front": 0.0,
    "r_foot_front": 0.0,
    "l_foot_front": 0.0,
    "r_hand_side": 0.5 / 0.3,  # (-0.5 - 0) * -1
    "l_hand_side": 0.8 / 0.3,  # (0.8 - 0) * -(-1)
    "r_hand_up": 0.0,  # wrist y 1.5 = neck y 1.5
    "l_hand_up": 0.0,
    "r_foot_up": -0.9 / 0.3,  # ankle y 0.1 - root y 1.0
    "l_foot_up": -0.9 / 0.3,
    "r_hand_head": math.sqrt(0.5**2 + 0.2**2 + 0.3**2) / 0.3,  # |(-0.5, -0.2, 0.3)|
    "l_hand_head": math.sqrt(0.8**2 + 0.2**2) / 0.3,  # |(0.8, -0.2, 0)|
    "hands_apart": math.sqrt(1.3**2 + 0.3**2) / 0.3,  # |(-1.3, 0, 0.3)|
    "feet_apart": 0.2 / 0.3,
    "r_elbow_bend": math.pi / 2,  # upper arm along -X, forearm along +Z
    "l_elbow_bend": 0.0,
    "r_knee_bend": 0.0,
    "l_knee_bend": 0.0,
    "torso_tilt": 0.0,
}


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def random_poses(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    """A T-pose with joint noise per frame: plausible, never degenerate."""
    return T_POSE + rng.normal(scale=0.08, size=(n_frames, 15, 3))


def random_walk(rng: np.random.Generator, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Smoothly drifting poses at jittered ~100 Hz times starting at 3.7 s."""
    pos = T_POSE + np.cumsum(rng.normal(scale=0.01, size=(n_frames, 15, 3)), axis=0)
    times = 3.7 + np.cumsum(rng.uniform(0.004, 0.016, size=n_frames))
    return pos, times


def analytic_motion(times: np.ndarray) -> np.ndarray:
    """Walk forward at 1 m/s while turning 0.5 rad/s, arms swinging at 1 Hz, knee bending."""
    t = np.asarray(times)[:, None]
    pos = np.repeat(T_POSE[None], t.shape[0], axis=0)
    swing = 0.2 * np.sin(2 * np.pi * t)
    pos[:, J["r_wrist"], 2] = 0.3 * np.cos(2 * np.pi * t[:, 0])
    pos[:, J["l_wrist"], 1] = 1.5 + swing[:, 0]
    pos[:, J["l_ankle"], 2] = 0.3 * np.sin(np.pi * t[:, 0])
    yaw = 0.5 * t[:, 0]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x, z = pos[..., 0].copy(), pos[..., 2].copy()
    pos[..., 0], pos[..., 2] = c * x + s * z, -s * x + c * z + t
    return pos


def offline(pos: np.ndarray, times: np.ndarray, rate_hz: float = ANALYSIS_RATE_HZ) -> np.ndarray:
    return relational_features(resample(pos, times, rate_hz)[0], rate_hz)


def push_in_chunks(sf: StreamFeaturizer, pos, times, sizes) -> np.ndarray:
    out, i = [], 0
    for size in sizes:
        out.append(sf.push(pos[i : i + size], times[i : i + size]))
        i += size
    assert i == len(times), "chunk sizes must cover the sequence"
    return np.concatenate(out)


# --- the table ---------------------------------------------------------------------


def test_table_has_19_pose_features_then_their_velocities():
    assert N_POSE_FEATURES == len(FEATURES) == 19 and N_FEATURES == 41
    names = [f.name for f in FEATURES]
    assert len(set(names)) == 19
    assert ROOT_MOTION_NAMES == ("root_forward", "root_right", "turn_left")
    assert FEATURE_NAMES == tuple(names) + tuple(f"d_{n}" for n in names) + ROOT_MOTION_NAMES
    for spec in FEATURES:
        assert set(spec.joints) <= set(CANONICAL_JOINTS), spec
        assert spec.kind in {"front", "right", "left", "above", "distance", "bend", "tilt"}
        assert spec.unit == ("rad" if spec.kind in ("bend", "tilt") else "body")
        assert spec.description.strip()
    with pytest.raises(AttributeError):
        FEATURES[0].name = "x"  # type: ignore[misc]


# --- hand-worked poses -------------------------------------------------------------


@pytest.mark.parametrize("name", list(T_POSE_EXPECTED))
def test_t_pose_by_hand(name):
    f = pose_features(T_POSE[None])
    assert f.dtype == np.float32 and f.shape == (1, 19)
    assert f[0, COL[name]] == pytest.approx(T_POSE_EXPECTED[name], abs=1e-6)


def test_raised_hand_bent_knee_and_lying_torso_by_hand():
    p = T_POSE.copy()
    p[J["l_wrist"]] = [0.5, 1.8, 0.0]  # forearm straight up from the elbow: 0.3 above neck
    p[J["r_ankle"]] = [-0.1, 0.55, -0.45]  # shank straight back from the knee: 90 deg bend
    f = pose_features(p[None])[0]
    assert f[COL["l_hand_up"]] == pytest.approx(1.0, abs=1e-6)  # (1.8 - 1.5) / 0.3
    assert f[COL["l_elbow_bend"]] == pytest.approx(math.pi / 2, abs=1e-6)
    assert f[COL["r_knee_bend"]] == pytest.approx(math.pi / 2, abs=1e-6)
    assert f[COL["r_foot_front"]] == pytest.approx(-1.5, abs=1e-6)  # z -0.45 / 0.3
    assert f[COL["r_foot_up"]] == pytest.approx(-1.5, abs=1e-6)  # (0.55 - 1.0) / 0.3

    lying = T_POSE.copy()
    lying[J["neck"]] = [0.0, 1.0, 0.5]  # spine along +Z, horizontal
    assert pose_features(lying[None])[0, COL["torso_tilt"]] == pytest.approx(math.pi / 2, abs=1e-6)


def test_hand_ahead_stays_in_front_whichever_way_the_body_faces():
    # Facing +X: rotate the T-pose by +90 deg about Y; the right hand is still 1 ahead.
    turned = T_POSE @ rot_y(math.pi / 2).T
    assert turned[J["r_wrist"], 0] == pytest.approx(0.3)  # sanity: wrist moved to +X
    assert pose_features(turned[None])[0, COL["r_hand_front"]] == pytest.approx(1.0, abs=1e-6)
    behind = T_POSE.copy()
    behind[J["r_wrist"], 2] = -0.3
    assert pose_features(behind[None])[0, COL["r_hand_front"]] == pytest.approx(-1.0, abs=1e-6)


def test_body_size_falls_back_to_extent_without_a_humerus():
    p = T_POSE.copy()
    p[J["l_elbow"]], p[J["r_elbow"]] = p[J["l_shoulder"]], p[J["r_shoulder"]]
    # Largest root distance: l_wrist (0.8, 0.5, 0) -> s = sqrt(0.64 + 0.25) = sqrt(0.89).
    f = pose_features(p[None])[0]
    assert f[COL["feet_apart"]] == pytest.approx(0.2 / math.sqrt(0.89), rel=1e-6)


def test_a_far_flung_joint_does_not_rescale_the_others():
    p = T_POSE.copy()
    p[J["r_wrist"]] = [-0.5, 1.5, 30.0]  # a tracking glitch 100 humeri ahead
    f = pose_features(p[None])[0]
    assert f[COL["r_hand_front"]] == pytest.approx(100.0, rel=1e-6)
    assert f[COL["feet_apart"]] == pytest.approx(0.2 / 0.3, rel=1e-6)  # s is still 0.3


# --- invariance --------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_invariant_to_translation_yaw_and_uniform_scale(seed):
    rng = np.random.default_rng(seed)
    pos = random_poses(rng, 20)
    scale = 10.0 ** rng.uniform(-2, 2)  # 0.01 .. 100
    moved = scale * (pos @ rot_y(rng.uniform(-np.pi, np.pi)).T) + rng.normal(scale=50, size=3)
    ref, got = relational_features(pos), relational_features(moved)
    np.testing.assert_allclose(got[:, :19], ref[:, :19], atol=2e-5)
    np.testing.assert_allclose(got[:, 19:], ref[:, 19:], atol=2e-3)  # * 30 Hz


@pytest.mark.parametrize("scale", [0.01, 1.0, 100.0])
def test_invariance_holds_at_the_scale_extremes(scale):
    pos = random_poses(np.random.default_rng(7), 5)
    np.testing.assert_allclose(pose_features(scale * pos), pose_features(pos), atol=2e-5)


def test_a_tilt_of_the_vertical_does_change_features():
    # Guard against a vacuous invariance test: rotating about X is not a symmetry.
    c, s = math.cos(0.5), math.sin(0.5)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    ref, tipped = pose_features(T_POSE[None]), pose_features((T_POSE @ rot_x.T)[None])
    assert tipped[0, COL["torso_tilt"]] == pytest.approx(0.5, abs=1e-6)
    assert not np.allclose(ref, tipped, atol=1e-3)


def test_a_frame_gives_the_same_bits_alone_or_in_a_batch():
    pos = random_poses(np.random.default_rng(3), 50)
    batch = pose_features(pos)
    alone = np.concatenate([pose_features(pos[i : i + 1]) for i in range(50)])
    assert np.array_equal(batch, alone)


# --- degenerate input --------------------------------------------------------------


def vertical_hips(shoulders_too: bool) -> np.ndarray:
    p = T_POSE.copy()  # hips (and shoulders) stacked vertically, spine along +Z
    p[[J["l_hip"], J["r_hip"]]] = [[0.0, 1.1, 0.0], [0.0, 0.9, 0.0]]
    p[J["neck"]] = [0.0, 1.0, 0.5]
    if shoulders_too:
        p[[J["l_shoulder"], J["r_shoulder"]]] = [[0.0, 1.2, 0.5], [0.0, 0.8, 0.5]]
    return p


def degenerate_poses() -> list[np.ndarray]:
    side = vertical_hips(shoulders_too=True)  # lying on its side: the spine decides
    spine_only = side.copy()  # ... with a vertical spine too: world +X is the last resort
    spine_only[J["neck"]] = [0.0, 1.5, 0.0]
    one_point = np.ones((15, 3)) * 2.5
    one_joint_off = np.zeros((15, 3))
    one_joint_off[J["head"]] = [0.0, 0.0, 1e-300]
    rng = np.random.default_rng(11)
    merged = random_poses(rng, 1)[0]
    merged[rng.choice(15, 7, replace=False)] = merged[0]
    return [side, spine_only, one_point, np.zeros((15, 3)), one_joint_off, merged]


def test_degenerate_poses_give_finite_features_without_warnings():
    pos = np.stack(degenerate_poses())
    out = relational_features(pos)  # filterwarnings=error turns numpy warnings into errors
    assert np.isfinite(out).all()
    assert np.array_equal(out[2:4, :19], np.zeros((2, 19), dtype=np.float32))


@pytest.mark.parametrize("shoulders_too", [False, True])
def test_the_fallback_axes_are_still_yaw_invariant(shoulders_too):
    p = vertical_hips(shoulders_too)
    turned = p @ rot_y(1.1).T + [3.0, 0.0, -2.0]
    np.testing.assert_allclose(pose_features(turned[None]), pose_features(p[None]), atol=1e-5)


def test_the_fallback_axes_point_the_expected_way():
    # Shoulders from (-0.2, 1.5, 0) to (0.2, 1.5, 0): right = -X as in the T-pose.
    f = pose_features(vertical_hips(shoulders_too=False)[None])[0]
    assert f[COL["r_hand_front"]] == pytest.approx(1.0, abs=1e-6)
    # Spine along +Z is taken as forward: right = (-f_z, 0, f_x) = -X again. The moved
    # shoulders change the humeri: |(0.5, 0.3, -0.5)| = sqrt(0.59), |(-0.5, 0.7, -0.5)| =
    # sqrt(0.99), s = (sqrt(0.59) + sqrt(0.99)) / 2 = 0.88155.
    s = (math.sqrt(0.59) + math.sqrt(0.99)) / 2
    f = pose_features(vertical_hips(shoulders_too=True)[None])[0]
    assert f[COL["r_hand_front"]] == pytest.approx(0.3 / s, abs=1e-6)
    assert f[COL["r_hand_side"]] == pytest.approx(0.5 / s, abs=1e-6)  # -0.5 * -1


# --- velocities --------------------------------------------------------------------


def test_velocity_of_a_linear_motion_is_constant_and_zero_at_the_first_frame():
    # Right wrist moves forward at 0.6 m/s = 2 humeri/s, sampled at 30 Hz.
    n = 10
    pos = np.repeat(T_POSE[None], n, axis=0)
    pos[:, J["r_wrist"], 2] = 0.3 + 0.6 * np.arange(n) / 30.0
    out = relational_features(pos, 30.0)
    d = out[:, COL["d_r_hand_front"]]
    assert d[0] == 0.0
    np.testing.assert_allclose(d[1:], 2.0, atol=1e-5)
    expected = 1.0 + 2.0 * np.arange(n) / 30
    np.testing.assert_allclose(out[:, COL["r_hand_front"]], expected, atol=1e-6)
    assert np.all(out[:, COL["d_r_hand_side"]] == 0.0)  # the wrist does not move sideways


def test_velocity_is_a_backward_difference():
    # Quadratic motion: backward, forward and central differences all differ.
    n = 6
    pos = np.repeat(T_POSE[None], n, axis=0)
    pos[:, J["r_wrist"], 2] = 0.3 * np.arange(n) ** 2
    out = relational_features(pos, 10.0)
    f = out[:, COL["r_hand_front"]].astype(np.float64)  # 0, 1, 4, 9, 16, 25
    np.testing.assert_allclose(f, np.arange(n) ** 2, atol=1e-5)
    # d[i] = (f[i] - f[i-1]) * 10 = (2i - 1) * 10
    expected = (2 * np.arange(1, n) - 1) * 10
    np.testing.assert_allclose(out[1:, COL["d_r_hand_front"]], expected, atol=1e-4)


# --- root motion -------------------------------------------------------------------


def test_root_motion_of_a_straight_walk_by_hand():
    # T-pose facing +Z (right = -X, s = 0.3) moving 0.6 m/s forward and 0.3 m/s to its
    # right (world -X), 30 Hz: forward 0.6 / 0.3 = 2, right 0.3 / 0.3 = 1 body units/s.
    n = 8
    t = np.arange(n) / 30.0
    pos = T_POSE + np.stack([-0.3 * t, 0.0 * t, 0.6 * t], axis=1)[:, None, :]
    out = relational_features(pos, 30.0)
    fwd, right, turn = (out[:, COL[n]] for n in ROOT_MOTION_NAMES)
    assert fwd[0] == right[0] == turn[0] == 0.0  # no past frame: 0, like the velocities
    np.testing.assert_allclose(fwd[1:], 2.0, atol=1e-5)
    np.testing.assert_allclose(right[1:], 1.0, atol=1e-5)
    np.testing.assert_allclose(turn, 0.0, atol=1e-6)
    # The pose itself does not change, so every other velocity is 0.
    assert np.abs(out[:, N_POSE_FEATURES : 2 * N_POSE_FEATURES]).max() < 1e-4


@pytest.mark.parametrize("rate", [-0.5, 1.5])
def test_turn_rate_by_hand_and_its_sign(rate):
    # rot_y(a) takes the forward axis (0, 0, 1) to (sin a, 0, cos a): towards +X, the
    # body's left. Turning about the root keeps the root still: both speeds are 0.
    t = np.arange(12) / 30.0
    pos = np.stack([T_POSE @ rot_y(rate * ti).T for ti in t])
    out = relational_features(pos, 30.0)
    np.testing.assert_allclose(out[1:, COL["turn_left"]], rate, atol=1e-5)
    np.testing.assert_allclose(out[:, [COL["root_forward"], COL["root_right"]]], 0.0, atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_root_motion_is_invariant_to_translation_yaw_and_uniform_scale(seed):
    rng = np.random.default_rng(seed)
    t = frame_times(60, 1 / 30)
    pos = analytic_motion(t)  # walks 1 m/s while turning 0.5 rad/s
    scale = 10.0 ** rng.uniform(-2, 2)
    moved = scale * (pos @ rot_y(rng.uniform(-np.pi, np.pi)).T) + rng.normal(scale=50, size=3)
    ref, got = relational_features(pos), relational_features(moved)
    root = [COL[n] for n in ROOT_MOTION_NAMES]
    np.testing.assert_allclose(got[:, root], ref[:, root], rtol=1e-4, atol=1e-4)
    # Not vacuous: the walk has real forward speed and a turn of 0.5 rad/s.
    assert np.abs(ref[1:, COL["root_forward"]]).min() > 1.0
    np.testing.assert_allclose(ref[1:, COL["turn_left"]], 0.5, atol=1e-4)


def test_column_weights_weigh_only_the_root_motion_columns():
    w = column_weights(3.0)
    assert w.shape == (N_FEATURES,)
    assert np.all(w[: 2 * N_POSE_FEATURES] == 1.0) and np.all(w[2 * N_POSE_FEATURES :] == 3.0)
    assert np.all(column_weights() == 1.0)
    for bad in (0.0, -1.0, np.inf):
        with pytest.raises(ValueError, match="root_weight"):
            column_weights(bad)


def test_root_motion_sees_what_a_still_pose_hides():
    # Walking backward and forward with the very same pose give the same 38 pose and
    # velocity columns and opposite forward speeds.
    t = np.arange(6) / 30.0
    step = np.stack([0.0 * t, 0.0 * t, 0.9 * t], axis=1)[:, None, :]
    ahead, back = relational_features(T_POSE + step), relational_features(T_POSE - step)
    np.testing.assert_allclose(ahead[:, : 2 * N_POSE_FEATURES], back[:, : 2 * N_POSE_FEATURES], atol=1e-6)
    np.testing.assert_allclose(ahead[1:, COL["root_forward"]], 3.0, atol=1e-5)
    np.testing.assert_allclose(back[1:, COL["root_forward"]], -3.0, atol=1e-5)


# --- resampling --------------------------------------------------------------------


def test_grid_runs_from_the_first_time_to_the_last_inclusive():
    pos = analytic_motion(frame_times(121, 1 / 120))  # 0 .. 1 s at 120 Hz
    grid, t = resample(pos, frame_times(121, 1 / 120), 30.0)
    assert grid.shape == (31, 15, 3) and t.shape == (31,)
    np.testing.assert_allclose(t, np.arange(31) / 30.0, atol=1e-12)
    _, t = resample(pos[:2], [5.0, 5.05], 30.0)  # 5.0 and 5.0333; 5.0667 is past the end
    np.testing.assert_allclose(t, [5.0, 5.0 + 1 / 30], atol=1e-12)
    one, t = resample(pos[:1], [2.0], 30.0)
    assert np.array_equal(one, pos[:1]) and t.tolist() == [2.0]


def test_resampling_reproduces_a_linear_motion_exactly():
    rng = np.random.default_rng(5)
    times = np.cumsum(rng.uniform(0.003, 0.05, size=40))
    velocity = rng.normal(size=(15, 3))
    grid, t = resample(T_POSE + times[:, None, None] * velocity, times, 30.0)
    np.testing.assert_allclose(grid, T_POSE + t[:, None, None] * velocity, atol=1e-12)


def test_30_and_120_hz_samplings_give_the_same_features():
    t30, t120 = frame_times(61, 1 / 30), frame_times(241, 1 / 120)  # 2 s each
    f30 = offline(analytic_motion(t30), t30)
    f120 = offline(analytic_motion(t120), t120)
    assert f30.shape == f120.shape == (61, 41)
    np.testing.assert_allclose(f120, f30, atol=1e-4)


def test_an_unaligned_100_hz_sampling_agrees_within_interpolation_error():
    t30 = frame_times(61, 1 / 30)
    t100 = 0.0 + frame_times(201, 1 / 100)
    t100[1:-1] += np.random.default_rng(2).uniform(-0.003, 0.003, size=199)  # jitter
    f30, f100 = offline(analytic_motion(t30), t30), offline(analytic_motion(t100), t100)
    # Linear interpolation error ~ h^2/8 * |x''|: ~2e-4 m on 0.3 m humeri -> < 2e-3.
    np.testing.assert_allclose(f100[:, :19], f30[:, :19], atol=3e-3)
    np.testing.assert_allclose(f100[:, 19:], f30[:, 19:], atol=0.2)
    assert np.abs(f30[:, 19:]).max() > 3.0  # the velocities compared are not all ~0


def test_frame_times():
    assert frame_times(3, 0.5).tolist() == [0.0, 0.5, 1.0]
    assert frame_times(0, 0.1).shape == (0,)
    with pytest.raises(ValueError, match="frame_time_s"):
        frame_times(3, 0.0)
    with pytest.raises(ValueError, match="n_frames"):
        frame_times(-1, 0.1)


# --- the live twin -----------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_stream_equals_offline_over_random_chunkings(seed):
    rng = np.random.default_rng(seed)
    pos, times = random_walk(rng, 300)
    ref = offline(pos, times)
    sizes = []
    while sum(sizes) < 300:
        sizes.append(int(min(rng.choice([0, 1, 1, 1, 2, 3, 7, 20]), 300 - sum(sizes))))
    got = push_in_chunks(StreamFeaturizer(), pos, times, sizes)
    assert got.dtype == np.float32 and got.shape == ref.shape
    assert np.array_equal(got, ref)


def test_stream_one_frame_at_a_time_at_30_hz_and_all_at_once():
    pos = analytic_motion(frame_times(90, 1 / 30))
    times = frame_times(90, 1 / 30)
    ref = offline(pos, times)
    assert np.array_equal(push_in_chunks(StreamFeaturizer(), pos, times, [1] * 90), ref)
    assert np.array_equal(StreamFeaturizer().push(pos, times), ref)


def test_stream_at_another_rate_matches_offline_at_that_rate():
    pos, times = random_walk(np.random.default_rng(9), 200)
    got = push_in_chunks(StreamFeaturizer(rate_hz=60.0), pos, times, [1] * 200)
    assert np.array_equal(got, offline(pos, times, 60.0))


def test_stream_keeps_no_reference_to_the_callers_buffer():
    pos, times = random_walk(np.random.default_rng(4), 60)
    sf, buf, rows = StreamFeaturizer(), np.empty((1, 15, 3)), []
    for i in range(60):
        buf[:] = pos[i]
        rows.append(sf.push(buf, times[i : i + 1]))
        buf[:] = 0.0  # the service reuses its decode buffer
    assert np.array_equal(np.concatenate(rows), offline(pos, times))


@pytest.mark.parametrize("seed", range(3))
def test_finishing_many_streams_steps_as_one_batch_gives_each_one_s_bits(seed):
    # Three featurizers fed one frame at a time, interleaved at random, with a gap (new
    # segment) on one and a reset on another: rows from one finish_many over all their
    # steps must equal, bit for bit, what each featurizer's own push returns.
    rng = np.random.default_rng(seed)
    streams = [random_walk(rng, 120) for _ in range(3)]
    streams[1][1][60:] += 2.0  # a 2 s hole: the second half is a new segment
    order = rng.permutation(np.repeat(np.arange(3), 120))
    ref = [StreamFeaturizer(rate_hz=rate) for rate in (30.0, 30.0, 60.0)]
    got = [StreamFeaturizer(rate_hz=rate) for rate in (30.0, 30.0, 60.0)]
    expected, rows, steps, nxt = [], [], [], [0, 0, 0]
    for k, s in enumerate(order.tolist()):
        i = nxt[s]
        nxt[s] += 1
        pos, times = streams[s]
        if s == 2 and i == 70:
            ref[2].reset()
            got[2].reset()  # between two steps of the same batch
        expected.append(ref[s].push(pos[i : i + 1], times[i : i + 1]))
        step = got[s].advance(pos[i].copy(), float(times[i]))
        if step is not None:
            steps.append(step)
        if k % 25 == 24 or k == len(order) - 1:  # batches of 25 frames, then the rest
            rows += finish_many(steps)
            steps = []
    expected = np.concatenate(expected)
    assert expected.shape[0] > 120 and sum(r.shape[0] for r in rows) == expected.shape[0]
    assert np.array_equal(np.concatenate(rows), expected)
    assert got[1].n_gap_restarts == ref[1].n_gap_restarts == 1


def test_rows_hint_counts_the_rows_the_next_frame_completes():
    # ~100 Hz frames onto a 30 Hz grid, with a 2 s hole: 0, 1 or (after the hole) 1 row.
    pos, times = random_walk(np.random.default_rng(14), 200)
    times[100:] += 2.0
    sf, counts = StreamFeaturizer(), set()
    for i in range(200):
        hint = sf.rows_at(float(times[i]))
        assert hint == sf.push(pos[i : i + 1], times[i : i + 1]).shape[0]
        counts.add(hint)
    assert counts == {0, 1}
    assert sf.rows_at(float(times[-1])) == 0  # a repeated time completes nothing


def test_out_of_order_and_repeated_frames_are_dropped_and_counted():
    pos, times = random_walk(np.random.default_rng(6), 40)
    order = list(range(40))
    # Arrivals: a late frame (index 5 after 9), a repeat of 20, both inside chunks.
    arrivals = order[:10] + [5] + order[10:21] + [20] + order[21:]
    sf = StreamFeaturizer()
    got = push_in_chunks(sf, pos[arrivals], times[arrivals], [3, 9, 1, 1, 10, len(arrivals) - 24])
    assert sf.n_dropped_out_of_order == 2
    assert np.array_equal(got, offline(pos, times))
    assert sf.push(pos[:1], times[:1]).shape == (0, 41)  # far in the past
    assert sf.n_dropped_out_of_order == 3


def test_a_gap_restarts_the_grid_and_the_velocity():
    rng = np.random.default_rng(8)
    pos, times = random_walk(rng, 80)
    times[40:] += 2.5  # a 2.5 s hole, larger than max_gap_s = 1 s
    expected = np.concatenate([offline(pos[:40], times[:40]), offline(pos[40:], times[40:])])
    for sizes in ([1] * 80, [30, 30, 20], [80]):
        sf = StreamFeaturizer(max_gap_s=1.0)
        got = push_in_chunks(sf, pos, times, sizes)
        assert sf.n_gap_restarts == 1
        assert np.array_equal(got, expected)
    n_first = offline(pos[:40], times[:40]).shape[0]
    assert np.all(expected[n_first, 19:] == 0.0)  # velocity starts again at 0
    # The offline function interpolates straight across the same hole (no gap rule).
    assert offline(pos, times).shape[0] > expected.shape[0]


@pytest.mark.parametrize("sizes", [[3], [1, 1, 1]])
def test_a_step_of_exactly_max_gap_s_is_not_a_gap(sizes):
    pos = np.repeat(T_POSE[None], 3, axis=0)
    sf = StreamFeaturizer(rate_hz=10.0, max_gap_s=0.5)
    got = push_in_chunks(sf, pos, np.array([0.0, 0.5, 1.0]), sizes)
    assert sf.n_gap_restarts == 0 and got.shape == (11, 41)  # 0.0, 0.1, ..., 1.0


@pytest.mark.parametrize("sizes", [[4], [1, 1, 1, 1]])
def test_a_repeated_time_with_other_data_is_dropped(sizes):
    pos, times = random_walk(np.random.default_rng(12), 3)
    impostor = pos[1:2] + 5.0  # same time as frame 1, different (garbage) positions
    arrivals = np.concatenate((pos[:2], impostor, pos[2:]))
    sf = StreamFeaturizer()
    got = push_in_chunks(sf, arrivals, times[[0, 1, 1, 2]], sizes)
    assert sf.n_dropped_out_of_order == 1
    assert np.array_equal(got, offline(pos, times))


def test_reset_forgets_the_stream_and_the_counters():
    pos, times = random_walk(np.random.default_rng(10), 50)
    sf = StreamFeaturizer()
    first = sf.push(pos, times)
    sf.push(pos[:1], times[:1])  # dropped
    sf.reset()
    assert sf.n_dropped_out_of_order == 0 and sf.n_gap_restarts == 0
    assert np.array_equal(sf.push(pos, times), first)


def test_empty_input_gives_empty_output():
    empty = np.empty((0, 15, 3))
    assert pose_features(empty).shape == (0, 19)
    assert relational_features(empty).shape == (0, 41)
    grid, t = resample(empty, np.empty(0))
    assert grid.shape == (0, 15, 3) and t.shape == (0,)
    assert StreamFeaturizer().push(empty, np.empty(0)).shape == (0, 41)


# --- validation --------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(4, 14, 3), (15, 3), (4, 15, 2), (4, 15, 3, 1)])
def test_wrong_shape_is_refused_with_the_rule_and_the_shape(shape):
    bad = np.zeros(shape)
    def push(p):
        return StreamFeaturizer().push(p, [0.0] * len(p))

    for call in (pose_features, relational_features, push):
        with pytest.raises(ValueError, match=r"\(n_frames, 15, 3\); got shape " + re_shape(shape)):
            call(bad)


def re_shape(shape: tuple[int, ...]) -> str:
    return r"\(" + r", ".join(str(n) for n in shape) + (r",\)" if len(shape) == 1 else r"\)")


def test_non_finite_and_non_numeric_input_is_refused():
    nan = T_POSE[None].repeat(3, axis=0)
    nan[2, 4, 1] = np.nan
    with pytest.raises(ValueError, match="finite; frame 2"):
        pose_features(nan)
    with pytest.raises(ValueError, match="real numbers"):
        pose_features(np.full((1, 15, 3), "a"))
    with pytest.raises(ValueError, match="finite"):
        StreamFeaturizer().push(T_POSE[None], [np.inf])


@pytest.mark.parametrize("rate", [0.0, -30.0, float("nan"), float("inf"), "fast"])
def test_bad_rates_are_refused(rate):
    with pytest.raises(ValueError, match="rate_hz"):
        relational_features(T_POSE[None], rate)
    with pytest.raises(ValueError, match="rate_hz"):
        StreamFeaturizer(rate_hz=rate)
    with pytest.raises(ValueError, match="max_gap_s"):
        StreamFeaturizer(max_gap_s=rate)


def test_resample_refuses_bad_times():
    pos = np.repeat(T_POSE[None], 3, axis=0)
    with pytest.raises(ValueError, match=r"shape \(3,\).*got shape \(2,\)"):
        resample(pos, [0.0, 0.1])
    with pytest.raises(ValueError, match=r"strictly increasing; times_s\[2\]"):
        resample(pos, [0.0, 0.1, 0.1])
    with pytest.raises(ValueError, match="finite"):
        resample(pos, [0.0, np.nan, 0.2])
    with pytest.raises(ValueError, match=r"\(n_frames, n_joints, 3\)"):
        resample(pos[..., :2], [0.0, 0.1, 0.2])


def test_integer_and_float32_input_are_accepted():
    as_int = np.round(T_POSE * 1000).astype(np.int64)[None]  # millimetres
    np.testing.assert_allclose(pose_features(as_int), pose_features(T_POSE[None]), atol=1e-5)
    as_f32 = T_POSE.astype(np.float32)[None]
    np.testing.assert_allclose(pose_features(as_f32), pose_features(T_POSE[None]), atol=1e-5)
