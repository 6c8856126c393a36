"""``motionwords eval`` on a small subset of the real Bandai Namco clips (../shared/data).

The subset (4 contents x 5 styles) is linked into a temporary folder with its own labels CSV,
so the whole path runs: labels, parsing (into a temporary parse cache), features, VSM and DTW
leave-one-out and style hold-out, the printed table and the JSON file.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json

import pytest

from motionwords.clients.evaluate import main, run_eval
from motionwords.daemon.config import BuildConfig

pytestmark = pytest.mark.shared_data

CONTENTS = ("bow", "run", "walk-left", "byebye")
STYLES = ("active", "angry", "childish", "normal", "tired")


@pytest.fixture(scope="module")
def subset(shared_data, tmp_path_factory):
    """A folder of symlinks to 20 bandai1 clips plus their labels.csv rows."""
    source = shared_data / "bandai1"
    folder = tmp_path_factory.mktemp("bandai1-subset")
    with open(source / "labels.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    chosen = [r for r in rows if r["label"] in CONTENTS and r["style"] in STYLES
              and r["file"].endswith("_001.bvh")]
    if len(chosen) != len(CONTENTS) * len(STYLES):
        pytest.skip(f"bandai1 subset incomplete: found {len(chosen)} of {len(CONTENTS) * len(STYLES)} clips")
    with open(folder / "labels.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(chosen)
    for r in chosen:
        (folder / r["file"]).symlink_to(source / r["file"])
    return folder


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    return BuildConfig(n_words=48, cache_dir=str(tmp_path_factory.mktemp("parse-cache")))


def test_leave_one_out_report_and_json(subset, config, tmp_path):
    out = io.StringIO()
    result = run_eval(subset, baseline="dtw", config=config, json_out=tmp_path / "eval.json",
                      stream=out, progress=None)
    assert result["n_clips"] == 20 and not result["failures"]
    assert result["categories"] == {c: 5 for c in sorted(CONTENTS)}
    for method in ("vsm", "dtw"):
        r = result[method]
        assert set(r["per_category_ap"]) == set(CONTENTS)
        assert len(r["queries"]) == 20
        # 4 relevant among 19 candidates: chance MAP is about 0.21.
        assert r["chance"] == pytest.approx(4 / 19)
        assert r["map"] > 2 * r["chance"], (method, r["map"])
        assert r["query_us"]["median"] > 0
    assert result["dtw_vsm_time_ratio"] > 0
    text = out.getvalue()
    for needle in ("MAP", "P@10", "AP dtw", "walk-left", "DTW / VSM"):
        assert needle in text
    saved = json.loads((tmp_path / "eval.json").read_text(encoding="utf-8"))
    assert saved["vsm"]["map"] == pytest.approx(result["vsm"]["map"])


def test_style_holdout_from_the_command_line(subset, config, tmp_path, capsys):
    code = main([str(subset), "--holdout", "style", "--quiet", "--json", str(tmp_path / "h.json"),
                 "--set", "n_words=48", "--set", f"cache_dir={config.cache_dir}"])
    assert code == 0
    result = json.loads((tmp_path / "h.json").read_text(encoding="utf-8"))
    assert result["protocol"] == "hold-out by style"
    assert set(result["vsm"]["folds"]) == set(STYLES)
    assert all(f["n_queries"] == 4 for f in result["vsm"]["folds"].values())
    assert result["vsm"]["map"] > 2 * result["vsm"]["chance"]
    assert "MAP per fold" in capsys.readouterr().out


def test_root_motion_tells_walking_left_from_the_rest(subset, config):
    # walk-left shares its poses with walking; only the root's sideways motion sets it apart.
    on = run_eval(subset, config=config, stream=None, progress=None)["vsm"]
    # Off: the root columns all but switched off in the words and no root vocabulary (which
    # sees the root columns whatever their weight).
    off = run_eval(subset, config=dataclasses.replace(config, root_weight=0.01, root_words=0), stream=None,
                   progress=None)["vsm"]
    # Measured (root_smooth_s 0.5): walk-left AP 0.96 with, 0.82 without; MAP 0.97 against 0.86.
    assert on["per_category_ap"]["walk-left"] > off["per_category_ap"]["walk-left"] + 0.1
    assert on["map"] > off["map"]
