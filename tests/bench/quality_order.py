"""Order-aware re-ranking of the cosine's top candidates: quality on both dev sets, and cost (a measurement script).

For each dev set (bandai1, cmu-cc) the default engine is fitted once per k-means seed with
every clip in the library (cross_corpus.py's ``Model``), and every query is ranked two ways:
leave-one-out, and cross-style (the query's own style removed from its ranking and relevant
set; bandai1 only). Each order-aware representation (full-resolution DTW, ``rerank.
DtwReranker``, as the reference; the reduced DTW of ``engine/order.py`` at several rates,
dimensions and bands) is fitted once per dataset (it has no k-means) and its normalised cost
between every query and every clip computed once; re-ranking the top K of any ranking by any
fusion then only looks costs up, so the whole grid (K, fusion, alpha) is cheap. Labels only
score the rankings.

Tuning protocols (as cross_corpus.py): a configuration is picked on one set and its gain over
the plain cosine reported on the other (bandai1 -> cmu-cc, cmu-cc -> bandai1) and by
leave-one-style-out inside bandai1, mean over seeds, objective cross-style P@10 / MAP on
bandai1 and P@10 / MAP on cmu-cc. ``--time`` measures the median query (index scoring + top-K
re-ranking, words known) for the named configurations on bandai1, the plain cosine in the
same run.

Usage::

    python tests/bench/quality_order.py [--seeds 0,1] [--reps a,b] [--time cfg,cfg] [--holdout cfg,cfg]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cross_corpus import K, Model, load, metrics, ranking  # noqa: E402

from motionwords.daemon.build import word_counts  # noqa: E402
from motionwords.daemon.config import BuildConfig, load_config  # noqa: E402
from motionwords.daemon.engine import dtw  # noqa: E402
from motionwords.daemon.engine.order import COLUMN_SETS, OrderReranker, RerankParams  # noqa: E402
from motionwords.daemon.engine.order_live import LiveOrder, rerank_top  # noqa: E402
from motionwords.daemon.engine.rerank import DtwReranker, fuse  # noqa: E402
from motionwords.daemon.engine.scoring_tables import TopK  # noqa: E402

MIN_CLIPS_PER_LABEL = 3
#: Representations: name -> ("dtw" or "order", RerankParams overrides).
REPS: dict[str, tuple[str, dict]] = {
    "dtw15-limbs": ("dtw", {"columns": "limbs"}),
    "dtw15-all": ("dtw", {"columns": "all"}),
    "o5-d8": ("order", {"dims": 8}),
    "o5-d4": ("order", {"dims": 4}),
    "o5-d16": ("order", {"dims": 16}),
    "o5-d0": ("order", {"dims": 0}),
    "o10-d8": ("order", {"rate_hz": 10.0}),
    "o3-d8": ("order", {"rate_hz": 3.0}),
    "o5-d8-b.2": ("order", {"band": 0.2}),
    "o5-d8-all": ("order", {"columns": "all"}),
    "o10-d16": ("order", {"rate_hz": 10.0, "dims": 16}),
    "o5-d24": ("order", {"dims": 24}),
    "o7.5-d0": ("order", {"rate_hz": 7.5, "dims": 0}),
    "o5-d0-b.2": ("order", {"dims": 0, "band": 0.2}),
    "o5-d0-all": ("order", {"dims": 0, "columns": "all"}),
}
CANDIDATES = (10, 15, 20, 30, 40)
FUSIONS = ("rank", "minmax")
ALPHAS = (0.3, 0.4, 0.5, 0.6, 0.7)
#: The shipped configuration (``RerankParams`` defaults): every pick is also compared with it.
SHIPPED = "o5-d0/k20/minmax0.5"


def config_name(rep: str, k: int, fusion: str, alpha: float) -> str:
    return f"{rep}/k{k}/{fusion}{alpha:g}"


def parse_config(name: str) -> tuple[str, int, str, float]:
    rep, k, rest = name.split("/")
    fusion = "minmax" if rest.startswith("minmax") else "rank"
    return rep, int(k[1:]), fusion, float(rest[len(fusion):])


def make_rep(rep: str, clips_features: list[np.ndarray], rate_hz: float, k: int = 20, fusion: str = "minmax",
             alpha: float = 0.5) -> OrderReranker | DtwReranker:
    kind, overrides = REPS[rep]
    params = RerankParams(method=kind, n_candidates=k, fusion=fusion, alpha=alpha, **overrides)
    if kind == "dtw":
        return DtwReranker(n_candidates=k, band=params.band, step=2, fusion=fusion, alpha=alpha,
                           columns=COLUMN_SETS[params.columns]).fit(clips_features)
    return OrderReranker(params, rate_hz).fit(clips_features)


def cost_matrix(reranker: OrderReranker | DtwReranker, clips_features: list[np.ndarray],
                queries: list[int]) -> np.ndarray:
    """Normalised cost of every query against every clip, float64 (n_queries, n_clips)."""
    n = len(clips_features)
    out = np.empty((len(queries), n))
    for row, q in enumerate(queries):
        out[row] = reranker.costs(reranker.prepare(clips_features[q]), list(range(n)))
    return out


def evaluate(dataset: str, clips, seeds: list[int], reps: list[str]) -> dict:
    """Per-query AP / P@10 of every configuration, (LOO, cross) x seed: {config: {seed: (4, n_q)}}."""
    labels = np.array([c.label for c in clips], dtype=object)
    styles = np.array([c.meta.get("style", "") for c in clips], dtype=object)
    eligible = {lab for lab in set(labels) if lab and (labels == lab).sum() >= MIN_CLIPS_PER_LABEL}
    queries = [i for i in range(len(clips)) if labels[i] in eligible]
    feats = [c.features for c in clips]
    rate = BuildConfig().rate_hz
    costs = {}
    for rep in reps:
        t0 = time.perf_counter()
        costs[rep] = cost_matrix(make_rep(rep, feats, rate), feats, queries)
        print(f"  {dataset}: costs {rep} {time.perf_counter() - t0:.0f} s", flush=True)
    results: dict = {}
    configs = [("vsm", None, 0, "", 0.0)] + [("dtw-alone:" + rep, rep, 0, "", 0.0) for rep in reps] + [
        (config_name(rep, k, f, a), rep, k, f, a) for rep, k, f, a in itertools.product(reps, CANDIDATES, FUSIONS,
                                                                                       ALPHAS)]
    for seed in seeds:
        t0 = time.perf_counter()
        model = Model(clips, load_config(None, {"build.seed": seed}).build, "linear")
        print(f"  {dataset}: fit seed {seed} {time.perf_counter() - t0:.0f} s", flush=True)
        arr = {name: np.full((4, len(queries)), np.nan) for name, *_ in configs}
        for row, q in enumerate(queries):
            scores = model.clip_scores(clips[q].features)
            for cross in (False, True):
                if cross and not styles.any():
                    continue
                allowed = np.ones(len(clips), dtype=bool)
                allowed[q] = False
                if cross:
                    allowed &= styles != styles[q]
                base = ranking(scores, allowed)
                for name, rep, k, fusion, alpha in configs:
                    if rep is None:
                        order = base
                    elif k == 0:
                        order = ranking(-costs[rep][row], allowed)
                    else:
                        top = base[:k]
                        order = np.concatenate([top[fuse(scores[top], costs[rep][row, top], fusion, alpha)], base[k:]])
                    ap, p10 = metrics(order, labels, labels[q])
                    arr[name][2 * cross, row], arr[name][2 * cross + 1, row] = ap, p10
        for name in arr:
            results.setdefault(name, {})[seed] = arr[name]
    results["_styles"] = styles[queries]
    return results


def objective(per_seed: dict, seeds: list[int], dataset: str, kind: str, mask=None) -> float:
    """Mean over seeds: bandai1 cross-style, cmu-cc leave-one-out; kind map or p10."""
    row = (2 if dataset == "bandai1" else 0) + (1 if kind == "p10" else 0)
    return float(np.mean([np.nanmean(per_seed[s][row] if mask is None else per_seed[s][row][mask]) for s in seeds]))


def protocols(res: dict, seeds: list[int], kind: str, family: list[str]) -> list[str]:
    b1, cmu = res["bandai1"], res["cmu-cc"]
    members = [n for n in b1 if "/" in n and n.split("/")[0] in family]
    if not members:
        return []
    pick_b1 = max(members, key=lambda n: objective(b1[n], seeds, "bandai1", kind))
    pick_cmu = max(members, key=lambda n: objective(cmu[n], seeds, "cmu-cc", kind))
    d_cmu = objective(cmu[pick_b1], seeds, "cmu-cc", kind) - objective(cmu["vsm"], seeds, "cmu-cc", kind)
    d_b1 = objective(b1[pick_cmu], seeds, "bandai1", kind) - objective(b1["vsm"], seeds, "bandai1", kind)
    styles = b1["_styles"]
    gains, choices = [], {}
    for style in sorted(set(styles)):
        inside, outside = styles != style, styles == style
        pick = max(members, key=lambda n: objective(b1[n], seeds, "bandai1", kind, inside))
        choices[pick] = choices.get(pick, 0) + 1
        gains.append(objective(b1[pick], seeds, "bandai1", kind, outside)
                     - objective(b1["vsm"], seeds, "bandai1", kind, outside))
    top = ", ".join(f"{k} x{v}" for k, v in sorted(choices.items(), key=lambda kv: -kv[1])[:3])
    lines = [f"  {kind:<4} b1->cmu {pick_b1:<28} {d_cmu:+.3f} | cmu->b1 {pick_cmu:<28} {d_b1:+.3f} | "
             f"LOSO {np.mean(gains):+.3f} ({top})"]
    if SHIPPED in b1:  # the shipped setting on the same targets: a pick only beats it by gaining there
        s_cmu = objective(cmu[SHIPPED], seeds, "cmu-cc", kind) - objective(cmu["vsm"], seeds, "cmu-cc", kind)
        s_b1 = objective(b1[SHIPPED], seeds, "bandai1", kind) - objective(b1["vsm"], seeds, "bandai1", kind)
        s_loso = np.mean([objective(b1[SHIPPED], seeds, "bandai1", kind, styles == st)
                          - objective(b1["vsm"], seeds, "bandai1", kind, styles == st) for st in sorted(set(styles))])
        lines.append(f"  {kind:<4} shipped {SHIPPED:<28} {s_cmu:+.3f} |         {SHIPPED:<28} {s_b1:+.3f} | "
                     f"LOSO {s_loso:+.3f}")
    return lines


def time_configs(names: list[str], clips, seed: int) -> None:
    """Median and p95 query microseconds on bandai1 (scores + hits + re-ranking, words known)."""
    model = Model(clips, load_config(None, {"build.seed": seed}).build, "linear")
    feats = [c.features for c in clips]
    counts = [word_counts(model.vocabulary, f, model.config) for f in feats]
    rate = BuildConfig().rate_hz
    rerankers = {"vsm": None}
    for name in names:
        rep, k, fusion, alpha = parse_config(name)
        rerankers[name] = make_rep(rep, feats, rate, k, fusion, alpha)
    for name in names:
        if isinstance(rerankers[name], OrderReranker):
            rerankers[name + " (numpy)"] = rerankers[name]
    times: dict[str, list[float]] = {n: [] for n in rerankers}
    fast = dtw._fast_module
    for _ in range(3):  # interleaved rounds: the machine's load hits every configuration alike
        for q in range(len(clips)):
            for name, r in rerankers.items():
                k = K if r is None else max(K, r.n_candidates)
                # "(numpy)": without dtaidistance (the dtw extra), the batched numpy kernel.
                dtw._fast_module = (lambda: None) if name.endswith("(numpy)") else fast  # type: ignore[assignment]
                t0 = time.perf_counter_ns()
                hits = model.index.hits_from_scores(model.index.score_counts(counts[q]), k, q)
                if r is not None:
                    r.rerank(feats[q], [h.clip for h in hits], [h.score for h in hits])
                times[name].append((time.perf_counter_ns() - t0) / 1e3)
    dtw._fast_module = fast  # type: ignore[assignment]
    for name, t in times.items():
        per_q = np.array(t).reshape(3, -1).min(axis=0)  # best of 3 per query
        print(f"  {name:<30} median {np.median(per_q) / 1e3:6.3f} ms  p95 {np.percentile(per_q, 95) / 1e3:6.3f} ms")


def live_cost(clips, params: RerankParams, window_frames: int = 75, hop_frames: int = 3, n_candidates: int = 10
              ) -> None:
    """Microseconds of the live re-rank per hop (rerank_top of 10 candidates around 2 s spans) and
    of pushing one 30 Hz row, each bandai1 clip streamed through a LiveOrder."""
    rate = BuildConfig().rate_hz
    reranker = OrderReranker(params, rate).fit([c.features for c in clips])
    rng = np.random.default_rng(0)
    n = len(clips)
    durations = np.array([c.n_frames / rate for c in clips])
    starts, ends = np.zeros(n), np.minimum(durations, 2.0)
    push_us, hop_us = [], []
    for q, c in enumerate(clips):
        live = LiveOrder(reranker, window_frames)
        cands = (q + 1 + rng.choice(n - 1, n_candidates, replace=False)) % n
        for i in range(c.n_frames):
            t0 = time.perf_counter_ns()
            live.push(c.features[i:i + 1])
            push_us.append((time.perf_counter_ns() - t0) / 1e3)
            if i % hop_frames == hop_frames - 1:
                # Each candidate's best document: a 2 s span somewhere in the clip (doc id = clip id here).
                at = rng.random(n_candidates) * np.maximum(durations[cands] - 2.0, 0.0)
                starts[cands], ends[cands] = at, at + np.minimum(durations[cands], 2.0)
                top = TopK(cands.astype(np.int64), np.sort(rng.random(n_candidates))[::-1], cands.astype(np.int64))
                t0 = time.perf_counter_ns()
                rerank_top(live, top, starts, ends, rate)
                hop_us.append((time.perf_counter_ns() - t0) / 1e3)
    h, p_ = np.array(hop_us), np.array(push_us)
    print(f"  live re-rank per hop ({n_candidates} candidates, window {window_frames} rows, {h.size} hops): "
          f"median {np.median(h):.0f} us, p99 {np.percentile(h, 99):.0f} us; push per row median "
          f"{np.median(p_):.1f} us, p99 {np.percentile(p_, 99):.1f} us")


def check_numpy(dataset: str, clips, seed: int = 0) -> None:
    """The numpy DTW (``order_dtw.banded_dtw``) against dtaidistance's C on every query's real
    candidates (the cosine's top ``n_candidates``, leave-one-out): largest relative cost
    difference, and queries whose re-ranked order differs, for the shipped settings."""
    params = RerankParams()
    model = Model(clips, load_config(None, {"build.seed": seed}).build, "linear")
    reranker = OrderReranker(params, BuildConfig().rate_hz).fit([c.features for c in clips])
    fast = dtw._fast_module
    if fast() is None:
        raise SystemExit("--check-numpy needs dtaidistance (the dtw extra) as the reference")
    worst, n_differ, t_c, t_np = 0.0, 0, [], []
    for q, clip in enumerate(clips):
        scores = model.clip_scores(clip.features)
        allowed = np.ones(len(clips), dtype=bool)
        allowed[q] = False
        top = ranking(scores, allowed)[: params.n_candidates]
        query = reranker.prepare(clip.features)
        t0 = time.perf_counter_ns()
        c_cost = reranker.costs(query, top)
        t1 = time.perf_counter_ns()
        dtw._fast_module = lambda: None  # type: ignore[assignment]
        try:
            np_cost = reranker.costs(query, top)
        finally:
            dtw._fast_module = fast  # type: ignore[assignment]
        t_c.append(t1 - t0)
        t_np.append(time.perf_counter_ns() - t1)
        worst = max(worst, float(np.max(np.abs(np_cost - c_cost) / np.maximum(c_cost, 1e-300))))
        n_differ += not np.array_equal(fuse(scores[top], c_cost, params.fusion, params.alpha),
                                       fuse(scores[top], np_cost, params.fusion, params.alpha))
    print(f"  {dataset}: {len(clips)} queries, top {params.n_candidates}: largest relative cost difference "
          f"numpy / C {worst:.1e}; re-ranked orders that differ: {n_differ}; costs median C "
          f"{np.median(t_c) / 1e3:.0f} us, numpy {np.median(t_np) / 1e3:.0f} us")


def holdout(names: list[str], clips, seed: int) -> dict[str, tuple[float, float]]:
    """Real cross-style hold-out of bandai1 (engine and re-rankers fitted without the style): MAP, P@10
    of each configuration ('vsm' for none), mean over styles; one engine fit per style."""
    rate = BuildConfig().rate_hz
    per: dict[str, tuple[list[float], list[float]]] = {n: ([], []) for n in names}
    all_labels = np.array([c.label for c in clips], dtype=object)
    for style in sorted({c.meta.get("style", "") for c in clips}):
        library = [c for c in clips if c.meta.get("style") != style]
        labels = np.array([c.label for c in library], dtype=object)
        held = [c for c in clips if c.meta.get("style") == style and c.label in set(labels)
                and (all_labels == c.label).sum() >= MIN_CLIPS_PER_LABEL]
        if not held:
            continue
        model = Model(library, load_config(None, {"build.seed": seed}).build, "linear")
        feats = [c.features for c in library]
        for name in names:
            r = None
            if name != "vsm":
                rep, k, fusion, alpha = parse_config(name)
                r = make_rep(rep, feats, rate, k, fusion, alpha)
            aps, pks = [], []
            for c in held:
                scores = model.clip_scores(c.features)
                order = ranking(scores, np.ones(len(library), dtype=bool))
                if r is not None:
                    top, _ = r.rerank(c.features, order[: r.n_candidates], scores[order[: r.n_candidates]])
                    order = np.concatenate([top, order[r.n_candidates:]])
                ap, pk = metrics(order, labels, c.label)
                aps.append(ap)
                pks.append(pk)
            per[name][0].append(float(np.nanmean(aps)))
            per[name][1].append(float(np.nanmean(pks)))
    return {n: (float(np.mean(m)), float(np.mean(p))) for n, (m, p) in per.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--reps", default=",".join(REPS), help=f"representations (default all: {', '.join(REPS)})")
    parser.add_argument("--time", default="",
                        help="configurations to time (rep/kK/fusionALPHA, e.g. o5-d8/k20/minmax0.5)")
    parser.add_argument("--holdout", default="", help="configurations for the real bandai1 style hold-out ('vsm' too)")
    parser.add_argument("--live-cost", default="", metavar="DIMS", help="live re-rank cost per hop for these "
                        "dims (comma-separated, e.g. 0,8), 5 Hz, bandai1")
    parser.add_argument("--check-numpy", action="store_true", help="the numpy DTW against dtaidistance's C on "
                        "every query's candidates of both dev sets (costs and re-ranked orders)")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    reps = [r for r in args.reps.split(",") if r]
    unknown = [r for r in reps if r not in REPS]
    if unknown:
        raise SystemExit(f"unknown representation(s) {', '.join(unknown)}; known: {', '.join(REPS)}")
    t_start = time.perf_counter()
    data = {ds: load(ds) for ds in ("bandai1", "cmu-cc")}
    res = {ds: evaluate(ds, clips, seeds, reps) for ds, clips in data.items()} if reps else {}
    if res:
        b1, cmu = res["bandai1"], res["cmu-cc"]

        def row(name: str) -> str:
            v = [np.mean([np.nanmean(r[name][s][i]) for s in seeds]) for r, i in
                 ((b1, 0), (b1, 1), (b1, 2), (b1, 3), (cmu, 0), (cmu, 1))]
            spread = np.ptp([np.nanmean(b1[name][s][3]) for s in seeds]) / 2
            return f"{name:<30} " + " ".join(f"{x:7.3f}" for x in v) + f" {spread:7.3f}"
        print(f"\nseeds {seeds}; b1 = bandai1 leave-one-out, x = cross-style; cmu = cmu-cc leave-one-out; "
              f"+-seed = half the seed range of b1 xP10")
        print(f"{'configuration':<30} {'b1 MAP':>7} {'b1 P10':>7} {'b1 xMAP':>7} {'b1 xP10':>7} {'cmuMAP':>7} "
              f"{'cmuP10':>7} {'+-seed':>7}")
        print(row("vsm"))
        for rep in reps:
            print(row("dtw-alone:" + rep))
        for rep in reps:
            names = [n for n in b1 if n.startswith(rep + "/")]
            for k in CANDIDATES:
                for n in names:
                    if n == config_name(rep, k, "minmax", 0.5) or n == config_name(rep, k, "rank", 0.5):
                        print(row(n))
        families = {"full DTW": [r for r in reps if REPS[r][0] == "dtw"],
                    "reduced (order)": [r for r in reps if REPS[r][0] == "order"]}
        for rep in reps:
            families[rep] = [rep]
        print("\ntuning protocols: configuration chosen where tuned, its gain over the cosine where not "
              "(mean over seeds)")
        for family, members in families.items():
            lines = protocols(res, seeds, "p10", members) + protocols(res, seeds, "map", members)
            if lines:
                print(f" {family}:")
                print("\n".join(lines))
        print("\nper seed, best-guess configurations minus vsm (b1 xMAP, b1 xP10, cmu MAP, cmu P10)")
        for name in [n for n in b1 if "/" in n and ("/k20/minmax0.5" in n or "/k20/rank0.5" in n)]:
            parts = []
            for s in seeds:
                d = [np.nanmean(r[name][s][i]) - np.nanmean(r["vsm"][s][i]) for r, i in
                     ((b1, 2), (b1, 3), (cmu, 0), (cmu, 1))]
                parts.append(" ".join(f"{x:+.3f}" for x in d))
            print(f"{name:<30} " + " | ".join(parts))
        print(f"({time.perf_counter() - t_start:.0f} s)", flush=True)
    for name in [n for n in args.time.split(",") if n]:
        parse_config(name)
    if args.time:
        print("\nquery time on bandai1, best of 3 per query (machine shared: compare within this run)")
        time_configs([n for n in args.time.split(",") if n], data["bandai1"], seeds[0])
    if args.check_numpy:
        print("\nnumpy DTW against C (shipped settings, seed 0):")
        for ds, clips in data.items():
            check_numpy(ds, clips)
    for dims in [int(d) for d in args.live_cost.split(",") if d]:
        print(f"live cost, dims {dims}:")
        live_cost(data["bandai1"], RerankParams(method="order", dims=dims))
    names = [n for n in args.holdout.split(",") if n]
    for seed in seeds if names else []:
        t0 = time.perf_counter()
        for name, (hmap, hp10) in holdout(names, data["bandai1"], seed).items():
            print(f"hold-out bandai1 {name:<30} seed {seed}: MAP {hmap:.3f} P@10 {hp10:.3f}", flush=True)
        print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)

if __name__ == "__main__":
    main()
