"""Retrieval metrics on hand-worked rankings, and both evaluators on a synthetic clip set."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pytest

from motionwords.clients import evaluate as ev
from motionwords.clients.eval_dtw import decimate
from motionwords.clients.evaluate import (
    average_precision,
    category_means,
    evaluate_dtw,
    evaluate_vsm,
    format_report,
    interpolated_precision,
    mean_average_precision,
    precision_at_k,
    precision_recall,
    top_k_error_matrix,
)
from motionwords.daemon.build import fit_library
from motionwords.daemon.config import BuildConfig
from motionwords.daemon.engine.features import N_FEATURES

# --------------------------------------------------------------------------- metrics

def test_average_precision_hand_worked():
    # Relevant at ranks 1 and 3: (1/1 + 2/3) / 2 = 5/6.
    assert average_precision([1, 0, 1, 0]) == pytest.approx(5 / 6)
    # Relevant at ranks 2 and 3: (1/2 + 2/3) / 2 = 7/12.
    assert average_precision([0, 1, 1]) == pytest.approx(7 / 12)
    assert average_precision([True, True, False]) == 1.0
    # A truncated ranking with 3 relevant in the library, one found at rank 2: (1/2) / 3.
    assert average_precision([0, 1], n_relevant=3) == pytest.approx(1 / 6)


def test_average_precision_refuses_undefined_cases():
    with pytest.raises(ValueError, match="no relevant"):
        average_precision([0, 0, 0])
    with pytest.raises(ValueError, match="already holds"):
        average_precision([1, 1], n_relevant=1)
    with pytest.raises(ValueError, match="1-D"):
        average_precision([[1, 0]])


def test_precision_at_k():
    assert precision_at_k([1, 0, 1, 0], k=1) == 1.0
    assert precision_at_k([1, 0, 1, 0], k=3) == pytest.approx(2 / 3)
    assert precision_at_k([1, 1], k=10) == pytest.approx(0.2)  # short rankings still divide by k
    with pytest.raises(ValueError):
        precision_at_k([1], k=0)


def test_precision_recall_and_interpolation():
    # [0, 1, 0, 1]: recall 0, .5, .5, 1; precision 0, 1/2, 1/3, 1/2.
    recall, precision = precision_recall([0, 1, 0, 1])
    np.testing.assert_allclose(recall, [0, 0.5, 0.5, 1])
    np.testing.assert_allclose(precision, [0, 1 / 2, 1 / 3, 1 / 2])
    # Interpolated: best precision at recall >= r: r=0 -> 1/2, r=.5 -> 1/2, r=.75 and 1 -> 1/2.
    np.testing.assert_allclose(interpolated_precision([0, 1, 0, 1], [0, 0.5, 0.75, 1]), [0.5] * 4)
    # [1, 0, 0, 1]: precision 1, 1/2, 1/3, 1/2 -> r <= .5 gives 1, beyond gives 1/2.
    np.testing.assert_allclose(interpolated_precision([1, 0, 0, 1], [0, 0.5, 0.6, 1]), [1, 1, 0.5, 0.5])
    # Never reaching recall 1 (one of two relevant missed): precision 0 there.
    np.testing.assert_allclose(interpolated_precision([1, 0], [0.5, 1.0], n_relevant=2), [1, 0])


def test_category_means_and_map():
    assert category_means(["walk", "run", "walk"], [1.0, 0.5, 0.0]) == {"run": 0.5, "walk": 0.5}
    assert mean_average_precision([1.0, 0.5, 0.0]) == 0.5
    with pytest.raises(ValueError):
        mean_average_precision([])
    with pytest.raises(ValueError):
        category_means(["a"], [1.0, 2.0])


def test_error_matrix_hand_worked_and_rows_sum_to_one():
    queries = ["a", "a", "b"]
    ranked = [["a", "b", "c", "a"], ["b", "b"], ["a", None, "b", "b"]]
    rows, cols, share = top_k_error_matrix(queries, ranked, k=3)
    assert rows == ["a", "b"]
    assert cols == ["(none)", "a", "b", "c"]
    # a: query 1 top-3 = a, b, c (1/3 each); query 2 = b, b (1). Mean: a 1/6, b 2/3, c 1/6.
    np.testing.assert_allclose(share[0], [0, 1 / 6, 2 / 3, 1 / 6])
    # b: a, (none), b -> 1/3 each.
    np.testing.assert_allclose(share[1], [1 / 3, 1 / 3, 1 / 3, 0])
    np.testing.assert_allclose(share.sum(axis=1), 1.0)


# --------------------------------------------------------------------------- synthetic clips

@dataclass
class FakeClip:
    """The ClipData fields the evaluators read."""

    id: str
    label: str | None
    features: np.ndarray
    meta: dict[str, str] = field(default_factory=dict)


def synthetic_clips(n_per_category: int = 4, seed: int = 0) -> list[FakeClip]:
    """Three categories far apart in feature space, each cycling through its own 4 poses with
    random hold times (a time-warped motion); two styles alternate within each category;
    one unlabelled clip."""
    rng = np.random.default_rng(seed)
    poses = rng.normal(scale=6.0, size=(3, 4, N_FEATURES))
    clips = []
    for k, label in enumerate(["bow", "kick", "wave"]):
        for i in range(n_per_category):
            holds = rng.integers(3, 9, size=8)
            states = np.repeat(np.arange(8) % 4, holds)
            n_frames = states.shape[0]
            x = poses[k][states] + rng.normal(scale=0.5, size=(n_frames, N_FEATURES))
            clips.append(FakeClip(f"{label}{i}", label, x.astype(np.float32), {"style": f"s{i % 2}"}))
    clips.append(FakeClip("noise", None, rng.normal(size=(50, N_FEATURES)).astype(np.float32), {"style": "s0"}))
    return clips


# Hard assignment: these tests check the evaluator's bookkeeping on separable toy data, and
# soft assignment to 3 of only 12 words blurs the toy categories (it is tested on its own).
CONFIG = BuildConfig(n_words=12, max_fit_frames=1000, soft_words=1)


@pytest.fixture(scope="module")
def clips():
    return synthetic_clips()


@pytest.fixture(scope="module")
def vsm_loo(clips):
    return evaluate_vsm(clips, CONFIG)


def test_vsm_leave_one_out_separates_categories(vsm_loo):
    r = vsm_loo
    assert len(r["queries"]) == 12  # the unlabelled clip never queries
    assert r["map"] > 0.95
    assert set(r["per_category_ap"]) == {"bow", "kick", "wave"}
    # 3 relevant of 12 candidates per query: P@10 is at most 3/10.
    assert r["p_at_10"] == pytest.approx(0.3)
    assert r["chance"] == pytest.approx(3 / 12)
    np.testing.assert_allclose(np.sum(r["error_matrix"]["share"], axis=1), 1.0)
    # Columns list every library category, the unlabelled clip included, found or not.
    assert r["error_matrix"]["cols"] == ["(none)", "bow", "kick", "wave"]
    assert r["query_us"]["median"] > 0 and r["query_us"]["p95"] >= r["query_us"]["median"]


def test_vsm_top_k_cut_keeps_the_true_relevant_count(clips, vsm_loo):
    full = vsm_loo
    cut = evaluate_vsm(clips, CONFIG, top_k=1)
    # With one result, AP is at most 1/3 (one of three relevant found at rank 1).
    assert max(q["ap"] for q in cut["queries"]) <= 1 / 3 + 1e-12
    assert cut["map"] < full["map"]


def test_min_per_category_filters_queries(clips):
    r = evaluate_vsm(clips[:4] + clips[4:6] + clips[8:], CONFIG, min_per_category=3)
    # bow has 4 clips, kick 2 (too few), wave 4: kick clips stay in the library only.
    assert set(r["per_category_ap"]) == {"bow", "wave"}
    with pytest.raises(ev.MotionwordsError, match=">= 9"):
        evaluate_vsm(clips, CONFIG, min_per_category=9)


def test_vsm_holdout_averages_over_styles(clips):
    r = evaluate_vsm(clips, CONFIG, holdout_column="style")
    assert set(r["folds"]) == {"s0", "s1"}
    assert r["map"] == pytest.approx(np.mean([f["map"] for f in r["folds"].values()]))
    # Each style's 6 queries see a library of the other style: 2 relevant clips each.
    assert all(f["n_queries"] == 6 for f in r["folds"].values())
    assert r["map"] > 0.9
    with pytest.raises(ev.MotionwordsError, match="no clip has"):
        evaluate_vsm(clips, CONFIG, holdout_column="mood")


def test_dtw_leave_one_out_separates_categories(clips):
    r = evaluate_dtw(clips, band=0.2)
    assert r["map"] > 0.95
    assert len(r["queries"]) == 12
    assert r["settings"]["band"] == 0.2
    r2 = evaluate_dtw(clips, band=None, step=3, normalise=False, holdout_column="style")
    assert set(r2["folds"]) == {"s0", "s1"} and r2["map"] > 0.9
    with pytest.raises(ValueError, match="step"):
        evaluate_dtw(clips, step=0)


def test_decimate_averages_runs_of_frames():
    x = np.arange(10, dtype=np.float64)[:, None]
    # Runs of 4: mean(0..3) = 1.5, mean(4..7) = 5.5, mean(8, 9) = 8.5.
    np.testing.assert_allclose(decimate(x, 4)[:, 0], [1.5, 5.5, 8.5])
    assert decimate(x, 1) is not None and decimate(x, 1).shape == (10, 1)


def test_report_json_and_plots(clips, vsm_loo, tmp_path):
    vsm, dtw = vsm_loo, evaluate_dtw(clips)
    result = {"dataset": "synthetic", "labels": "-", "protocol": "leave-one-out", "n_clips": len(clips),
              "failures": [], "categories": {"bow": 4, "kick": 4, "wave": 4}, "min_per_category": 3,
              "rate_hz": 30.0, "vsm": vsm, "dtw": dtw, "dtw_vsm_time_ratio": 2.0}
    text = format_report(result)
    for needle in ("MAP", "P@10", "query median (us)", "bow", "DTW / VSM", "top-10 results"):
        assert needle in text
    json.loads(json.dumps(result))  # JSON-able as is
    pytest.importorskip("matplotlib")
    files, note = ev.write_plots(result, tmp_path / "plots")
    assert note == "" and len(files) == 2
    assert all((tmp_path / "plots" / name).stat().st_size > 1000 for name in ("pr_curves.png", "error_matrix.png"))


def test_main_exits_1_when_the_evaluation_cannot_run_and_2_on_usage_errors(tmp_path, capsys):
    def one_line() -> str:
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("motionwords eval: ") and "Traceback" not in err[0], err
        return err[0]

    # The job fails (exit 1): the dataset or its labels are not there.
    assert ev.main([str(tmp_path / "missing")]) == 1
    assert "not a folder" in one_line()
    assert ev.main([str(tmp_path)]) == 1  # no labels.csv
    assert "labels CSV" in one_line()
    # Usage (exit 2): a bad setting, a bad flag value (checked before the dataset is read).
    assert ev.main([str(tmp_path), "--set", "n_words=1"]) == 2
    assert "build.n_words" in one_line()
    assert ev.main([str(tmp_path), "--dtw-band", "wide"]) == 2
    assert "--dtw-band" in one_line()
    assert ev.main([str(tmp_path), "--dtw-step", "0"]) == 2  # refused by argparse: its usage, then the error
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "motionwords eval: error: argument --dtw-step: must be an integer >= 1, got 0")
    assert ev.main(["-h"]) == 0 and "DATASET_DIR" in capsys.readouterr().out


def test_fit_library_weighs_the_root_motion_columns(clips):
    # zscore: scale_ = max(std, MIN_STD) / weight, weight root_weight on the last 3 columns.
    from motionwords.daemon.engine.vocabulary import MIN_STD

    vocabulary, index, words = fit_library(clips, BuildConfig(n_words=12, max_fit_frames=1000,
                                                                root_weight=4.0, limb_words=10, root_words=4))
    std = np.maximum(np.concatenate([c.features for c in clips]).astype(np.float64).std(axis=0), MIN_STD)
    full, limbs, root = vocabulary.vocabularies
    np.testing.assert_allclose(full.scale_[:38], std[:38], rtol=1e-5)
    np.testing.assert_allclose(full.scale_[38:], std[38:] / 4.0, rtol=1e-5)
    # The extra vocabularies read their own columns, unweighted.
    np.testing.assert_allclose(limbs.scale_, std[:38], rtol=1e-5)
    np.testing.assert_allclose(root.scale_, std[38:], rtol=1e-5)
    assert [(b.name, b.columns[0], b.columns[-1], b.weight) for b in vocabulary.blocks] == [
        ("all", 0, 40, 1.0), ("limbs", 0, 37, 0.5), ("root", 38, 40, 0.7)]
    assert index.n_words == vocabulary.n_words == 12 + 10 + 4
    assert index.n_clips_ == len(clips) and [w.shape[0] for w in words] == [c.features.shape[0] for c in clips]


def test_extra_vocabularies_can_be_left_out(clips):
    vocabulary, index, _ = fit_library(clips, BuildConfig(n_words=12, max_fit_frames=1000, limb_words=0,
                                                          root_words=0, soft_words=1))
    assert vocabulary.is_plain and index.n_words == 12
    vocabulary, index, _ = fit_library(clips, BuildConfig(n_words=12, max_fit_frames=1000, limb_words=0,
                                                          root_words=4, soft_words=1))
    assert [b.name for b in vocabulary.blocks] == ["all", "root"] and index.n_words == 16


def test_soft_assignment_evaluates_and_separates_categories(clips, vsm_loo):
    # The toy's 12 poses are random points in 41-D, all about equally far apart, so a
    # frame's 2nd and 3rd words belong to any category: wide soft weights blur the
    # categories (real poses are not like that), narrow ones keep them apart.
    single = {"limb_words": 0, "root_words": 0}  # the soft width of one vocabulary is under test
    narrow = evaluate_vsm(clips, BuildConfig(n_words=12, max_fit_frames=1000, soft_words=3,
                                             soft_width=0.2, **single))
    wide = evaluate_vsm(clips, BuildConfig(n_words=12, max_fit_frames=1000, soft_words=3,
                                           soft_width=5.0, **single))
    assert narrow["settings"]["soft_words"] == 3
    assert narrow["map"] > 0.95 and narrow["p_at_10"] == pytest.approx(0.3)
    assert wide["chance"] < wide["map"] < narrow["map"]
