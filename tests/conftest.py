"""Shared fixtures: where the real data lives (a skip when it is absent), and one small generated index."""

from __future__ import annotations

from pathlib import Path

import pytest

from motionwords.clients import synth
from motionwords.daemon.build import build_index
from motionwords.daemon.config import load_config

#: ``../shared/data`` beside the project root (read-only, never copied in).
SHARED_DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ``../shared/data``; skips the test with a reason when it is absent."""
    if not (SHARED_DATA / "bandai1").is_dir():
        pytest.skip(f"real motion capture not found at {SHARED_DATA} (optional data set)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def synth_index(tmp_path_factory) -> Path:
    """A small index of generated BVH (walk, wave, squat; 3 s each; 32 words), built once per session.

    Shared by every module that asks for it: read it, or copy it before changing anything.
    """
    lib = tmp_path_factory.mktemp("synth-lib")
    specs = [synth.ClipSpec(a, duration_s=3.0, seed=i) for i, a in enumerate(("walk", "wave", "squat"))]
    synth.write_library(lib, specs)
    out = tmp_path_factory.mktemp("synth-idx") / "index"
    config = load_config(None, {"build.n_words": 32, "build.n_jobs": 1,
                                "build.cache_dir": str(tmp_path_factory.mktemp("synth-cache"))})
    build_index([lib], out, config.build, labels_csv=lib / "labels.csv", progress=None)
    return out
