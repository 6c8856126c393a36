"""Without ``--scheduler`` the build's per-file work runs on the process pool whatever the number of
files (session 6: on one machine the pool beat a LocalCluster at 16 x bandai1, cold and cached);
an explicit choice is kept."""

from __future__ import annotations

import pytest

from motionwords.daemon import cluster


@pytest.mark.parametrize("n_tasks", [10, 1000, 100_000])
def test_auto_is_the_process_pool_at_any_size(n_tasks: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    with cluster.open_runner(None, n_jobs=2, n_tasks=n_tasks) as runner:
        assert (runner.kind, runner.n_workers) == ("pool", 2)
    with cluster.open_runner("auto", n_jobs=2, n_tasks=n_tasks, serial=True) as runner:
        assert runner.kind == "serial"


def test_an_explicit_scheduler_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(cluster.SCHEDULER_ENV, "serial")
    with cluster.open_runner(None, n_jobs=2, n_tasks=100_000) as runner:
        assert runner.kind == "serial"
    with cluster.open_runner("pool", n_jobs=2, n_tasks=5000) as runner:
        assert runner.kind == "pool"
