"""The eval report's text table (long category names keep a gap) and the query command's flags."""

from __future__ import annotations

import pytest

from motionwords.clients.eval_report import format_report
from motionwords.daemon.cli import build_parser

LONG = "raise-up-both-hands"  # 19 characters: wider than the old fixed 14-character column


def _method(categories: list[str]) -> dict:
    n = len(categories)
    share = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    return {
        "settings": {"n_words": 200, "scaling": "robust", "stop_share": 0.5, "segment_window_s": 2.0,
                     "segment_hop_s": 1.0},
        "queries": list(range(2 * n)), "per_category_ap": {c: 0.5 for c in categories},
        "per_category_p_at_10": {c: 0.25 for c in categories}, "map": 0.5, "p_at_10": 0.25, "chance": 0.1,
        "query_us": {"median": 120.0, "p95": 300.0}, "folds": {"all": {"map": 0.5}},
        "error_matrix": {"k": 10, "rows": categories, "cols": categories, "share": share},
    }


def _result(categories: list[str]) -> dict:
    return {"dataset": "toy", "n_clips": 2 * len(categories), "failures": [], "protocol": "leave-one-out",
            "min_per_category": 2, "categories": {c: 2 for c in categories}, "rate_hz": 30.0,
            "vsm": _method(categories)}


def test_a_long_category_name_keeps_a_gap_in_the_error_matrix_and_the_table():
    text = format_report(_result([LONG, "walk"]))
    lines = text.splitlines()
    # Error matrix rows: the name, at least two spaces, then "<column> <share>".
    assert f"  {LONG}  {LONG} 1.00" in lines
    assert f"  {'walk':<{len(LONG) + 2}}walk 1.00" in lines
    assert LONG + LONG not in text
    # The category table: the name column fits the longest name and the columns line up.
    row = next(line for line in lines if line.startswith(LONG))
    head = next(line for line in lines if line.startswith("category"))
    assert row.split() == [LONG, "2", "0.500", "0.250"]
    assert len(row) == len(head)
    walk_row = next(line for line in lines if line.startswith("walk "))
    assert len(walk_row) == len(row) and walk_row.rstrip().endswith("0.250")


def test_short_names_keep_the_fourteen_character_column():
    lines = format_report(_result(["bow", "kick"])).splitlines()
    assert f"  {'bow':<14}bow 1.00" in lines
    assert any(line.startswith(f"{'bow':<14}{2:>6}") for line in lines)
    assert any(line.startswith(f"{'MAP':<20}") for line in lines)


def test_query_has_no_dead_json_flag(capsys):
    # `motionwords query` always prints JSON lines; the old no-op --json flag is gone.
    parser = build_parser()
    assert parser.parse_args(["query", "idx", "a.bvh"]).files == ["a.bvh"]
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["query", "idx", "a.bvh", "--json"])
    assert exc.value.code == 2 and "--json" in capsys.readouterr().err
