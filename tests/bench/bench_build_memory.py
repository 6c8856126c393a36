"""Benchmark (not a test): memory a build's fit needs per million frames, k-means vs MiniBatchKMeans.

Synthetic clips (random 41-D features, 30 s each at 30 Hz) go through ``build.fit_library`` with
the default settings, once on the in-memory path (k-means on a 100,000-frame sample of the
stacked frames) and once on the archive path (``build.minibatch_above_frames`` below the
library, MiniBatchKMeans fed clip by clip). The peak of Python-tracked allocations
(``tracemalloc``: numpy reports its buffers to it) above the clips themselves is printed per
million frames, with the clips' own features (164 MB per million frames) apart.

    python tests/bench/bench_build_memory.py [--frames 300000]
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np

from motionwords.daemon.build import fit_library
from motionwords.daemon.config import load_config
from motionwords.daemon.engine.features import N_FEATURES


@dataclass
class _Clip:
    features: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300_000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    per_clip = 900
    clips = [_Clip(rng.normal(size=(per_clip, N_FEATURES)).astype(np.float32))
             for _ in range(args.frames // per_clip)]
    n = sum(c.n_frames for c in clips)
    clip_mb = sum(c.features.nbytes for c in clips) / 1e6
    print(f"{len(clips)} clips, {n} frames, features {clip_mb:.0f} MB ({clip_mb / n * 1e6:.0f} MB per million frames)")
    for name, threshold in (("k-means on a sample (default)", 10**12), ("MiniBatchKMeans, clip by clip", 100)):
        config = load_config(None, {"build.minibatch_above_frames": threshold}).build
        tracemalloc.start()
        t0 = time.perf_counter()
        fit_library(clips, config)
        seconds = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"{name}: fit {seconds:.1f} s, peak {peak / 1e6:.0f} MB above the clips = "
              f"{peak / n:.0f} bytes per frame = {peak / n:.0f} MB per million frames "
              f"(+ {clip_mb / n * 1e6:.0f} for the clips)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
