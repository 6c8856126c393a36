"""k-means time of a 16x library's three vocabularies, by k-means setting (a measurement script).

A build of 16 copies of bandai1 (507,840 frames, as ``bench_build_trees.py`` builds) fits its
three vocabularies (``build_fit.vocabulary_blocks``: 200 words over 41 columns, 200 over 38, 32
over 3) on a seeded sample of ``build.max_fit_frames`` = 100,000 of its frames. This script
stacks bandai1's features (root motion smoothed as a build does) 16 times, then for every
variant fits each vocabulary with ``Vocabulary.fit`` on one thread (BLAS and OpenMP), one
after the other, and prints each fit's CPU seconds (``time.process_time``), their sum and its
ratio to the first variant measured in the same run, and the fit's mean squared distance from
every one of the 507,840 frames to its word (scaled space, relative to the first variant: how
much worse the words fit the library). Retrieval quality of the same settings is
``cross_corpus.py``'s (its ``kmeans`` and ``kmeans-s16`` groups); docs/scaling.md has both.

``--table JSON...`` prints the quality table of docs/scaling.md from the per-query figures of
``cross_corpus.py --json`` runs (their seeds merged): per setting, MAP / P@10 of each protocol (mean over seeds,
then each seed) and the seed-mean difference to its reference (``default``, or ``s16-default``
for the ``s16-`` settings) against half the reference's seed range.

``--elkan`` checks instead whether scikit-learn's ``algorithm="elkan"`` gives the same
centroids as today's ``"lloyd"`` (today's settings, every block, on all frames of bandai1 and
of cmu-cc) and what each costs.

Usage::

    OMP_NUM_THREADS=1 python tests/bench/quality_kmeans.py [--variant name:key=value,key=value ...]
        [--copies 16] [--data /work/shared/data] [--elkan] [--table sweep.json]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cross_corpus import DATA, load, smoothed  # noqa: E402

from motionwords.daemon.build_fit import vocabulary_blocks  # noqa: E402
from motionwords.daemon.config import BuildConfig, load_config, parse_overrides  # noqa: E402
from motionwords.daemon.engine.root_smoothing import smooth_frames  # noqa: E402
from motionwords.daemon.engine.vocabulary import MIN_STD, Vocabulary  # noqa: E402

#: Variants measured without ``--variant``: today's settings first (the ratios' reference).
VARIANTS = (
    "today:",
    "n_init=2:kmeans_n_init=2",
    "n_init=1:kmeans_n_init=1",
    "n1+init20k:kmeans_n_init=1,kmeans_init_frames=20000",
    "n1+it20:kmeans_n_init=1,kmeans_max_iter=20",
    "n1+init20k+it20:kmeans_n_init=1,kmeans_init_frames=20000,kmeans_max_iter=20",
    "init20k+it20:kmeans_init_frames=20000,kmeans_max_iter=20",
)


def parse_variant(text: str) -> tuple[str, BuildConfig]:
    """``name:key=value,key=value`` (``[build]`` keys, without ``build.``) -> (name, BuildConfig)."""
    name, _, items = text.partition(":")
    overrides = parse_overrides([f"build.{kv}" for kv in items.split(",") if kv])
    return name, load_config(None, overrides).build


def library(data: Path, copies: int) -> np.ndarray:
    """bandai1's features, root motion smoothed per clip as a build does, stacked ``copies`` times."""
    config = BuildConfig()
    n_smooth = smooth_frames(config.root_smooth_s, config.rate_hz)
    frames = np.concatenate([smoothed(c, n_smooth).features for c in load("bandai1", data)])
    return np.tile(frames, (copies, 1))


def mean_distance(vocab: Vocabulary, x: np.ndarray) -> float:
    """Mean squared distance of every frame to its nearest word, in the vocabulary's scaled space."""
    z = (x - vocab.shift_.astype(np.float64)) / vocab.scale_.astype(np.float64)
    c = vocab.centroids_.astype(np.float64)
    total = 0.0
    for start in range(0, z.shape[0], 65536):
        part = z[start:start + 65536]
        d = (part * part).sum(1)[:, None] - 2.0 * part @ c.T + (c * c).sum(1)[None, :]
        total += float(np.maximum(d.min(axis=1), 0.0).sum())
    return total / z.shape[0]


def measure(frames: np.ndarray, config: BuildConfig) -> list[tuple[float, float, int]]:
    """Per vocabulary: (CPU seconds of its fit, mean squared distance over ``frames``, words)."""
    blocks, n_words, weights = vocabulary_blocks(config)
    out = []
    for block, k, w in zip(blocks, n_words, weights):
        x = frames[:, list(block.columns)]
        vocab = Vocabulary(n_words=k, scaling=config.scaling, seed=config.seed, max_fit_frames=config.max_fit_frames,
                           n_init=config.kmeans_n_init, weights=w, init_frames=config.kmeans_init_frames,
                           max_iter=config.kmeans_max_iter)
        t0 = time.process_time()
        vocab.fit(x)
        out.append((time.process_time() - t0, mean_distance(vocab, x), k))
    return out


def build_wall(frames: np.ndarray, config: BuildConfig) -> float:
    """Wall seconds of the build's own fit of the three vocabularies (side by side, one thread each)."""
    from motionwords.daemon.engine.vocabularies import fit_vocabulary_set
    from motionwords.daemon.vocabulary_threads import fit_vocabularies

    blocks, n_words, weights = vocabulary_blocks(config)
    t0 = time.perf_counter()
    fit_vocabulary_set(frames, blocks, n_words, column_weights=weights, scaling=config.scaling, seed=config.seed,
                       max_fit_frames=config.max_fit_frames, n_init=config.kmeans_n_init,
                       init_frames=config.kmeans_init_frames, max_iter=config.kmeans_max_iter,
                       fit_all=lambda v, a: fit_vocabularies(v, a, config.n_jobs))
    return time.perf_counter() - t0


def elkan_check(data: Path) -> None:
    """Today's k-means with ``algorithm="lloyd"`` and ``"elkan"`` on every block of both dev sets."""
    from sklearn.cluster import KMeans

    config = BuildConfig()
    n_smooth = smooth_frames(config.root_smooth_s, config.rate_hz)
    blocks, n_words, weights = vocabulary_blocks(config)
    print(f"{'set':<8} {'block':<6} {'frames':>7} {'lloyd s':>8} {'elkan s':>8} {'iters':>9}  centroids")
    for name in ("bandai1", "cmu-cc"):
        frames = np.concatenate([smoothed(c, n_smooth).features for c in load(name, data)])
        for block, k, w in zip(blocks, n_words, weights):
            # Vocabulary.fit's scaled frames (every frame: both sets are below max_fit_frames).
            x = frames[:, list(block.columns)].astype(np.float64)
            shift = x.mean(axis=0).astype(np.float32).astype(np.float64)
            scale = (np.maximum(x.std(axis=0), MIN_STD) / w).astype(np.float32).astype(np.float64)
            z = (x - shift) / scale
            fits = {}
            for algorithm in ("lloyd", "elkan"):
                t0 = time.process_time()
                km = KMeans(n_clusters=k, n_init=config.kmeans_n_init, random_state=config.seed,
                            algorithm=algorithm).fit(z)
                fits[algorithm] = (time.process_time() - t0, km)
            (tl, kl), (te, ke) = fits["lloyd"], fits["elkan"]
            same = np.array_equal(kl.cluster_centers_.astype(np.float32), ke.cluster_centers_.astype(np.float32))
            print(f"{name:<8} {block.name:<6} {z.shape[0]:>7} {tl:8.2f} {te:8.2f} {kl.n_iter_:>4}/{ke.n_iter_:<4}  "
                  f"{'identical (as stored, float32)' if same else 'differ'}", flush=True)

def quality_table(paths: list[Path]) -> None:
    """The docs' quality table from ``cross_corpus.py --json`` files (see the module doc), their seeds merged."""
    import json

    results: dict = {}
    for path in paths:
        for name, per_set in json.loads(path.read_text()).items():
            for ds, per_seed in per_set.items():
                results.setdefault(name, {}).setdefault(ds, {}).update(per_seed)
    cells = (("bandai1", "ap", "p10", "b1 LOO"), ("bandai1", "xap", "xp10", "b1 x-style"),
             ("cmu-cc", "ap", "p10", "cmu-cc LOO"))

    def seed_means(name: str, ds: str, attr: str) -> list[float]:
        per = results[name][ds]
        return [float(np.nanmean(per[s][attr])) for s in sorted(per, key=int)]

    print("| setting | " + " | ".join(f"{c[3]} MAP / P@10 (MAP seed range)" for c in cells) + " | d MAP vs "
          "reference, b1 / x / cmu (half the reference's seed range; standard error of the paired d) |")
    print("|---|" + "---|" * (len(cells) + 1))
    for name in results:
        ref = "s16-default" if name.startswith("s16-") else "default"
        row = []
        for ds, a, p, _ in cells:
            maps, p10s = seed_means(name, ds, a), seed_means(name, ds, p)
            row.append(f"{np.mean(maps):.3f} / {np.mean(p10s):.3f} ({min(maps):.3f}-{max(maps):.3f})")
        deltas = []
        if ref in results and ref != name:
            for ds, a, _, _ in cells:
                mine, theirs = np.array(seed_means(name, ds, a)), np.array(seed_means(ref, ds, a))
                se = float(np.std(mine - theirs, ddof=1) / np.sqrt(len(mine))) if len(mine) > 1 else float("nan")
                deltas.append(f"{np.mean(mine - theirs):+.3f} ({np.ptp(theirs) / 2:.3f}; {se:.3f})")
        n_seeds = len(results[name]["bandai1"])
        print(f"| {name} ({n_seeds} seeds) | " + " | ".join(row) + " | " + (" / ".join(deltas) or "reference") + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", action="append", help="name:key=value,... ([build] keys); repeatable "
                        "(default: " + " ".join(VARIANTS) + ")")
    parser.add_argument("--copies", type=int, default=16, help="copies of bandai1 stacked (default 16)")
    parser.add_argument("--data", type=Path, default=DATA, help=f"folder of bandai1 and cmu-cc (default {DATA})")
    parser.add_argument("--wall", action="store_true", help="also time the build's side-by-side fit (wall s, "
                        "build.n_jobs threads) of each variant")
    parser.add_argument("--elkan", action="store_true", help="compare lloyd and elkan on the dev sets instead")
    parser.add_argument("--table", type=Path, nargs="+", metavar="JSON", help="print the quality table of "
                        "cross_corpus.py --json runs instead (their seeds merged)")
    args = parser.parse_args()
    if args.table:
        quality_table(args.table)
        return
    import sklearn
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # (a scikit-learn dependency)

    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, numpy "
          f"{np.__version__}, scikit-learn {sklearn.__version__}; one thread (BLAS and OpenMP)")
    with threadpool_limits(limits=1):
        if args.elkan:
            elkan_check(args.data)
            return
        frames = library(args.data, args.copies)
        print(f"{args.copies} x bandai1 = {frames.shape[0]:,} frames; CPU s of each vocabulary's fit "
              f"(words over columns), their sum, sum / first variant's; fit = mean squared distance of "
              f"every frame to its word / first variant's")
        print(f"{'variant':<18} {'all 200x41':>11} {'limbs 200x38':>13} {'root 32x3':>10} {'sum s':>7} "
              f"{'ratio':>6}  {'fit all / limbs / root':>24}")
        reference: list[tuple[float, float, int]] | None = None
        for text in args.variant or VARIANTS:
            name, config = parse_variant(text)
            result = measure(frames, config)
            reference = reference or result
            total = sum(r[0] for r in result)
            fits = " / ".join(f"{r[1] / q[1]:.4f}" for r, q in zip(result, reference))
            wall = ""
            if args.wall:
                # fit_vocabularies sets each thread's own limits (one thread each), as in a build.
                wall = f"  build's side-by-side fit {build_wall(frames, config):.2f} s wall"
            print(f"{name:<18} {result[0][0]:11.2f} {result[1][0]:13.2f} {result[2][0]:10.2f} {total:7.2f} "
                  f"{total / sum(r[0] for r in reference):6.3f}  {fits:>24}{wall}", flush=True)


if __name__ == "__main__":
    main()
