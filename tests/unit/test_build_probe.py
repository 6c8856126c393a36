"""A build with the automatic runner reads the files whose features are cached in its own process
(``build.featurise_files`` with ``parse_files.featurise_cached``), with the runner's results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from motionwords.clients import synth
from motionwords.daemon import build, build_parse, cluster, parse_files
from motionwords.daemon.config import BuildConfig, load_config


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    out = tmp_path_factory.mktemp("lib")
    synth.write_library(out, [synth.ClipSpec(a, duration_s=1.5, seed=i)
                              for i, a in enumerate(("walk", "wave", "kick", "squat"))])
    return sorted(str(p) for p in out.glob("*.bvh"))


def _config(cache: Path) -> BuildConfig:
    return load_config(None, {"build.n_jobs": 1, "build.cache_dir": str(cache)}).build


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert (a["file"], a["sha256"], a["cached"], a["features_cached"]) == (b["file"], b["sha256"], True, True)
    assert a["features"].tobytes() == b["features"].tobytes() and a["features"].dtype == b["features"].dtype
    assert (a["poses"] is None) == (b["poses"] is None)
    if a["poses"] is not None:
        assert a["poses"].tobytes() == b["poses"].tobytes()
    assert {k: str(v) for k, v in a["arrays"].items()} == {k: str(v) for k, v in b["arrays"].items()}


def test_cached_files_are_read_here_with_the_runners_results(lib: list[str], tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    config = _config(tmp_path / "cache")
    build.featurise_files(lib, config, str(tmp_path / "cache"), progress=None)  # fills the cache
    by_runner = {r["file"]: r for r in parse_files.featurise_batch(lib, config, str(tmp_path / "cache"))}

    def no_runner(*args: Any, **kw: Any) -> Any:
        raise AssertionError("a runner was started for cached files")

    with monkeypatch.context() as m:
        m.setattr(cluster, "open_runner", no_runner)
        here = build.featurise_files(lib, config, str(tmp_path / "cache"), progress=None)
    assert list(here) == lib
    for path in lib:
        _same(here[path], by_runner[path])
    # An explicit scheduler keeps its runner.
    started = []
    real = cluster.open_runner
    monkeypatch.setattr(cluster, "open_runner", lambda *a, **kw: started.append(a) or real(*a, **kw))
    build.featurise_files(lib, config, str(tmp_path / "cache"), progress=None, scheduler="serial")
    assert started


def test_a_changed_file_goes_to_the_runner_alone(lib: list[str], tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    copies = []
    for path in lib:
        dst = tmp_path / Path(path).name
        dst.write_bytes(Path(path).read_bytes())
        copies.append(str(dst))
    config = _config(tmp_path / "cache")
    build.featurise_files(copies, config, str(tmp_path / "cache"), progress=None)
    Path(copies[2]).write_bytes(Path(copies[2]).read_bytes() + b"\n")  # another sha256: a miss
    sent: list[list[str]] = []
    real = cluster.open_runner

    class Spy:
        def __init__(self, runner: Any) -> None:
            self.runner = runner
            self.n_workers = runner.n_workers

        def map(self, fn: Any, items: list[list[str]], *args: Any) -> Any:
            sent.extend(items)
            return self.runner.map(fn, items, *args)

        def __enter__(self) -> Spy:
            self.runner.__enter__()
            return self

        def __exit__(self, *exc: object) -> None:
            self.runner.__exit__(*exc)

    monkeypatch.setattr(cluster, "open_runner", lambda *a, **kw: Spy(real(*a, **kw)))
    results = build.featurise_files(copies, config, str(tmp_path / "cache"), progress=None)
    assert sent == [[copies[2]]]
    assert list(results) != [] and set(results) == set(copies)
    assert not results[copies[2]]["cached"] and all(results[p]["features_cached"] for p in copies if p != copies[2])
    alone = parse_files.featurise_batch([copies[2]], config, str(tmp_path / "cache"))[0]
    assert results[copies[2]]["features"].tobytes() == alone["features"].tobytes()


def test_a_cold_build_stops_reading_here_after_the_first_misses(lib: list[str], tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    monkeypatch.setattr(build_parse, "PROBE_MISSES", 2)
    probed: list[str] = []
    real = parse_files.featurise_cached
    monkeypatch.setattr(build_parse, "featurise_cached", lambda path, *a: probed.append(path) or real(path, *a))
    results = build.featurise_files(lib, _config(tmp_path / "cache"), str(tmp_path / "cache"), progress=None)
    assert probed == lib[:2] and set(results) == set(lib)
    assert not any(r["cached"] for r in results.values())
