"""Builds, tags and evaluations on a Dask LocalCluster equal the in-process ones, byte for byte.

A real ``distributed.LocalCluster`` (2 worker processes, one thread each, 1 GiB each, no
dashboard) runs the very task functions the process pool and this process run
(``motionwords.daemon.cluster``); the index files and the tag CSV must be identical to the
in-process ones, and stay so when a worker process is killed while it runs a build task
(Dask reschedules the task on a fresh worker). Skipped when ``distributed`` is absent (the
``cluster`` extra); CI installs it through the ``test`` extra.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed (the 'cluster' extra)")

from motionwords.clients import synth  # noqa: E402
from motionwords.daemon import cluster  # noqa: E402
from motionwords.daemon.build import build_index  # noqa: E402
from motionwords.daemon.cli import main as cli_main  # noqa: E402
from motionwords.daemon.config import load_config  # noqa: E402

pytestmark = pytest.mark.integration

INDEX_FILES = ("arrays.npz", "manifest.json")
N_CLIPS = 8  # one of each demo action


@pytest.fixture(scope="module")
def local_cluster():
    """Two worker processes on this machine; the scheduler's address is what the code gets."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="1GiB",
                                  **cluster.LOCAL_CLUSTER_OPTIONS) as lc:
        yield lc


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cluster_library")
    synth.write_library(out, synth.library_specs(n_variations=1, seed=0))
    return out


def _config(cache: Path):
    # Small vocabularies: the test is about where the work runs, not about retrieval.
    return load_config(None, {"build.cache_dir": str(cache), "build.n_words": 24, "build.limb_words": 24,
                              "build.root_words": 8, "build.n_jobs": 1})


def _build(library: Path, out: Path, cache: Path, scheduler: str) -> dict[str, bytes]:
    # The same cache folder name for every build (it is part of the saved settings), emptied
    # first, so each build parses cold and writes the parse cache where it runs.
    shutil.rmtree(cache, ignore_errors=True)
    config = _config(cache)
    summary = build_index([library], out, config.build, labels_csv=library / "labels.csv", progress=None,
                          scheduler=scheduler)
    assert summary.n_clips == N_CLIPS and not summary.failures
    return {name: (out / name).read_bytes() for name in INDEX_FILES}


def test_build_on_cluster_equals_in_process(local_cluster, library, tmp_path):
    cache = tmp_path / "cache"
    here = _build(library, tmp_path / "serial.index", cache, "serial")
    there = _build(library, tmp_path / "dask.index", cache, local_cluster.scheduler_address)
    assert there == here
    # The workers wrote the parse cache (one entry per clip); a rebuild reads it and still agrees.
    assert len(list(cache.glob("*.npz"))) == N_CLIPS
    config = _config(cache)
    summary = build_index([library], tmp_path / "warm.index", config.build, labels_csv=library / "labels.csv",
                          progress=None, scheduler=local_cluster.scheduler_address)
    assert summary.n_cached == N_CLIPS
    assert {n: (tmp_path / "warm.index" / n).read_bytes() for n in INDEX_FILES} == here


def test_tag_csv_on_cluster_equals_in_process(local_cluster, library, tmp_path):
    demo_index = tmp_path / "lib.index"
    _build(library, demo_index, tmp_path / "cache", "serial")
    recordings = sorted(str(p) for p in library.glob("*_*.bvh"))
    outputs = {}
    for name, scheduler in (("serial", "serial"), ("dask", local_cluster.scheduler_address)):
        out = tmp_path / f"{name}.csv"
        assert cli_main(["tag", *recordings, "--index", str(demo_index), "-o", str(out), "--quiet",
                         "--scheduler", scheduler]) == 0
        outputs[name] = out.read_bytes()
    assert outputs["dask"] == outputs["serial"]
    assert outputs["serial"].count(b"\n") > len(recordings) // 2  # a header and real rows, not an empty file


def test_eval_holdout_on_cluster_equals_in_process(local_cluster, library, tmp_path):
    from motionwords.clients.evaluate import run_eval

    # Two labels of four clips each, held out by a made-up column: two folds of four queries.
    rows = (library / "labels.csv").read_text().splitlines()[1:]
    labels = tmp_path / "labels.csv"
    labels.write_text("file,label,half\n" + "".join(f"{r.split(',')[0]},{'ab'[i % 2]},{i // 4}\n"
                                                     for i, r in enumerate(rows)))
    config = _config(tmp_path / "cache").build
    results = {}
    for scheduler in ("serial", local_cluster.scheduler_address):
        r = run_eval(library, labels, baseline="dtw", config=config, min_per_category=2, holdout_column="half",
                     stream=None, progress=None, scheduler=scheduler)
        results[scheduler] = r
    here, there = results["serial"], results[local_cluster.scheduler_address]
    assert there["runner"].startswith("dask") and here["runner"].startswith("serial")
    assert sorted(here["vsm"]["folds"]) == ["0", "1"] and len(here["dtw"]["queries"]) == 8
    for method in ("vsm", "dtw"):
        assert there[method]["queries"] == here[method]["queries"]
        assert there[method]["map"] == here[method]["map"]


class _KillFirstTask(distributed.WorkerPlugin):
    """Kills its worker process (SIGKILL) when the first task of the cluster starts executing.

    A marker file, created exclusively, makes it happen once across all workers and their
    replacements; it holds the killed worker's pid.
    """

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def transition(self, key, start, finish, **kwargs) -> None:
        if finish != "executing":
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)


def test_worker_killed_mid_build_is_retried_and_result_identical(library, tmp_path):
    import cloudpickle

    # The plugin class lives in this test module, which the workers cannot import: send it by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    marker = tmp_path / "killed.pid"
    cache = tmp_path / "cache"
    here = _build(library, tmp_path / "serial.index", cache, "serial")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit="1GiB",
                                  **cluster.LOCAL_CLUSTER_OPTIONS) as lc, \
            distributed.Client(lc, set_as_default=False) as client:
        pids_before = set(client.run(os.getpid).values())
        client.register_plugin(_KillFirstTask(str(marker)), name="kill-first-task")
        try:
            there = _build(library, tmp_path / "dask.index", cache, lc.scheduler_address)
        finally:
            client.unregister_worker_plugin("kill-first-task")
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        assert marker.is_file(), "no worker was killed: the test proved nothing"
        killed = int(marker.read_text())
        assert killed in pids_before
        # The nanny replaced the killed worker process; the task it ran was run again.
        client.wait_for_workers(2, timeout=30)
        deadline = time.monotonic() + 30
        while killed in set(client.run(os.getpid).values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert killed not in set(client.run(os.getpid).values())
    assert there == here


def test_open_runner_choices(monkeypatch):
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    with cluster.open_runner(None, n_jobs=1, n_tasks=100) as r:
        assert r.kind == "serial"
    with cluster.open_runner(None, n_jobs=2, n_tasks=10) as r:
        assert (r.kind, r.n_workers) == ("pool", 2)
    with cluster.open_runner("serial", n_jobs=0, n_tasks=10_000) as r:
        assert r.kind == "serial"
    monkeypatch.setenv(cluster.SCHEDULER_ENV, "serial")
    with cluster.open_runner(None, n_jobs=0, n_tasks=10_000) as r:
        assert r.kind == "serial"


def test_unreachable_scheduler_is_a_config_error(monkeypatch):
    from motionwords.protocol.errors import ConfigError

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)

    with pytest.raises(ConfigError, match="no Dask scheduler answered"):
        cluster.open_runner("tcp://127.0.0.1:1", n_tasks=3)
