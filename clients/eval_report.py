"""The report of a retrieval evaluation: the readable table, the plots and the JSON file.

Takes the dict that ``evaluate.run_eval`` returns and turns it into text, PNG figures
(when matplotlib is installed) or an atomically written JSON file; no figure is computed
here (metrics live in ``retrieval_metrics.py``, protocols in ``evaluate.py``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["format_report", "write_plots", "write_json"]

def _vocabularies(b: dict[str, Any]) -> str:
    """The vocabularies a build setting fits, e.g. '200 words + limbs 200 x0.5 + root 32 x0.7'."""
    text = f"{b['n_words']} words"
    for name, shown in (("limb", "limbs"), ("root", "root")):
        if b.get(f"{name}_words"):
            text += f" + {shown} {b[f'{name}_words']} x{b.get(f'{name}_vocab_weight'):g}"
    return text


def _name_width(names: Any) -> int:
    """Width of a column of names: the longest plus a two-space gap, at least 14."""
    return max([14, *(len(str(name)) + 2 for name in names)])


def format_report(result: dict[str, Any], n_confusions: int = 3) -> str:
    """The readable table of a :func:`run_eval` result (ends with a newline)."""
    vsm, dtw = result["vsm"], result.get("dtw")
    methods = [("vsm", vsm)] + ([("dtw", dtw)] if dtw else [])
    b = vsm["settings"]
    lines = [
        f"motionwords eval: {result['dataset']}: {result['n_clips']} clips"
        f" ({len(result['failures'])} skipped), {result['protocol']}, {len(vsm['queries'])} queries in"
        f" {len(vsm['per_category_ap'])} categories with >= {result['min_per_category']} clips",
        f"vsm: {_vocabularies(b)}, scaling {b['scaling']}, root_weight {b.get('root_weight')},"
        f" soft_words {b.get('soft_words')},"
        f" stop_share {b['stop_share']},"
        f" documents = clips + {b['segment_window_s']} s segments every {b['segment_hop_s']} s",
    ]
    if dtw:
        s = dtw["settings"]
        lines.append(f"dtw: band {s['band']}, step {s['step']} ({result['rate_hz'] / s['step']:g} Hz),"
                     f" {s['scaling']}, ranked by {s['normalise']}, {s['implementation']}")
    # The name column is as wide as the longest category (at least 14) plus a gap, so a
    # long name never runs into the number beside it.
    cat_w = _name_width(vsm["per_category_ap"])
    label_w = cat_w + 6
    head = f"{'category':<{cat_w}}{'clips':>6}" + "".join(f"{'AP ' + m:>9}" for m, _ in methods) + "".join(
        f"{'P@10 ' + m:>10}" for m, _ in methods)
    lines += ["", head, "-" * len(head)]
    for cat in vsm["per_category_ap"]:
        lines.append(f"{cat:<{cat_w}}{result['categories'].get(cat, 0):>6}"
                     + "".join(f"{r['per_category_ap'].get(cat, math.nan):>9.3f}" for _, r in methods)
                     + "".join(f"{r['per_category_p_at_10'].get(cat, math.nan):>10.3f}" for _, r in methods))
    lines.append("-" * len(head))
    lines.append(f"{'MAP':<{label_w}}" + "".join(f"{r['map']:>9.3f}" for _, r in methods))
    lines.append(f"{'P@10':<{label_w}}" + "".join(f"{r['p_at_10']:>9.3f}" for _, r in methods))
    lines.append(f"{'chance (MAP)':<{label_w}}{vsm['chance']:>9.3f}")
    lines.append(f"{'query median (us)':<{label_w}}"
                 + "".join(f"{r['query_us']['median']:>9.0f}" for _, r in methods))
    lines.append(f"{'query p95 (us)':<{label_w}}" + "".join(f"{r['query_us']['p95']:>9.0f}" for _, r in methods))
    if dtw:
        lines.append(f"DTW / VSM median query time: {result['dtw_vsm_time_ratio']:.0f}x")
    for m, r in methods:
        if len(r["folds"]) > 1:
            lines.append(f"{m} MAP per fold: " + ", ".join(f"{k} {v['map']:.2f}" for k, v in r["folds"].items()))
    for m, r in methods:
        em = r["error_matrix"]
        lines += ["", f"{m}: top-{em['k']} results of each query category, by result category (top {n_confusions})"]
        row_w = _name_width(em["rows"])
        for row, share in zip(em["rows"], em["share"]):
            best = np.argsort(share, kind="stable")[::-1][:n_confusions]
            cells = (f"{em['cols'][j]} {share[j]:.2f}" for j in best if share[j] > 0)
            lines.append(f"  {row:<{row_w}}" + "  ".join(cells))
    if result.get("plots"):
        lines += ["", "plots: " + ", ".join(result["plots"])]
    elif result.get("plots_note"):
        lines += ["", result["plots_note"]]
    return "\n".join(lines) + "\n"


def write_plots(result: dict[str, Any], plots_dir: str | os.PathLike[str]) -> tuple[list[str], str]:
    """Write ``pr_curves.png`` and ``error_matrix.png`` into ``plots_dir``.

    Returns the files written and a note; without matplotlib (the ``plots`` extra) nothing
    is written and the note says so.
    """
    try:
        from matplotlib.figure import Figure  # lazy: optional extra; no pyplot global state
    except ImportError:
        return [], "plots skipped: matplotlib is not installed (pip install 'motionwords[plots]')"
    out_dir = Path(plots_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    methods = [(m, result[m]) for m in ("vsm", "dtw") if m in result]
    fig = Figure(figsize=(6 * len(methods), 5))
    for n, (m, r) in enumerate(methods):
        ax = fig.add_subplot(1, len(methods), n + 1)
        curves = r["pr_curve"]
        for cat in r["per_category_ap"]:
            ax.plot(curves["recall"], curves["per_category"][cat], lw=1, alpha=0.7, label=cat)
        ax.plot(curves["recall"], curves["all"], "k-", lw=2.5, label=f"all (MAP {r['map']:.2f})")
        ax.set(xlabel="recall", ylabel="interpolated precision", xlim=(0, 1), ylim=(0, 1.02),
               title=f"{m}: {result['protocol']}")
        ax.legend(fontsize=7, loc="upper right")
    pr_path = out_dir / "pr_curves.png"
    fig.savefig(pr_path, dpi=100, bbox_inches="tight")
    fig = Figure(figsize=(7 * len(methods), 6))
    for n, (m, r) in enumerate(methods):
        ax = fig.add_subplot(1, len(methods), n + 1)
        em = r["error_matrix"]
        image = ax.imshow(np.asarray(em["share"]), vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(em["cols"])), em["cols"], rotation=90, fontsize=7)
        ax.set_yticks(range(len(em["rows"])), em["rows"], fontsize=7)
        ax.set(xlabel="result category", ylabel="query category", title=f"{m}: share of top-{em['k']}")
        fig.colorbar(image, ax=ax, shrink=0.8)
    em_path = out_dir / "error_matrix.png"
    fig.savefig(em_path, dpi=100, bbox_inches="tight")
    return [str(pr_path), str(em_path)], ""


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path``, atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
