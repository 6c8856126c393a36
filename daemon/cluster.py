"""Task runners for the offline per-file work: this process, a local process pool, or Dask.

One code path for the work itself: ``parse_files.featurise_batch`` (parse + features of library
clips, for ``build``, ``eval`` and ``query``) and :func:`tag_batch` (tag recordings, for ``tag``)
are plain functions of their inputs; a :class:`Runner` only decides *where* they run. Three kinds:

- ``serial``: in this process (``build.n_jobs = 1``, tests);
- ``pool``: a ``concurrent.futures.ProcessPoolExecutor`` of this machine's cores;
- ``dask``: a ``distributed.Client``, either on a ``LocalCluster`` of this machine's cores or
  on a running scheduler (``--scheduler tcp://host:8786`` or ``$MOTIONWORDS_SCHEDULER``).

Data does not travel through the scheduler: a task names its files by path and each worker
reads them itself (so every worker must see the same paths: see ``docs/scaling.md``), keeps its
own parse cache and sends back features (float32 arrays) or tag rows. Dask reschedules the
tasks of a worker that dies (up to ``distributed.scheduler.allowed-failures`` times, then
``KilledWorker``); ``retries=`` re-runs a task that raised. Results are keyed by file, never by
completion order, so every runner gives the same index. Nothing here opens a motionwords
socket; Dask's own comms are its business.
"""

from __future__ import annotations

import importlib.util
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from motionwords.protocol.errors import ConfigError, MotionwordsError

__all__ = [
    "SCHEDULER_ENV", "TASK_RETRIES", "has_distributed", "Runner",
    "open_runner", "batches_of", "tag_batch", "tag_recordings", "add_scheduler_argument",
]

log = logging.getLogger(__name__)

#: Environment variable naming the scheduler when ``--scheduler`` is not given.
SCHEDULER_ENV = "MOTIONWORDS_SCHEDULER"
# Without a scheduler the process pool runs the per-file work, never a LocalCluster: on one
# machine the pool does the same work on the same cores without the cluster's start-up and
# shutdown (1.5-2 s, more under load). Measured at 16 x bandai1 (2,784 files, 2 cores, load 1-5,
# pool / LocalCluster, alternated): cold 24.3 / 24.9 s and 29.4 / 36.2 s, parse cache warm
# 1.8-2.9 / 3.3-4.3 s. ``--scheduler local`` still starts one (tests/bench/bench_cluster.py).
#: ``retries=`` of every Dask task: a task that raised (a network file system hiccup) is run
#: again this many times before its error is reported.
TASK_RETRIES = 2
#: No dashboard, and the scheduler's own HTTP server (health, metrics) on a free loopback port:
#: left to itself it takes 8787, and warns (an error under ``-W error``) when another cluster
#: on the machine already has it.
LOCAL_CLUSTER_OPTIONS: dict[str, Any] = {"dashboard_address": None, "host": "127.0.0.1",
                                         "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}
#: Seconds to wait for a scheduler named by address to answer.
CONNECT_TIMEOUT_S = 10.0
#: Words ``--scheduler`` takes besides an address.
SCHEDULER_KEYWORDS = ("auto", "local", "pool", "serial")


def has_distributed() -> bool:
    """Whether ``dask.distributed`` is importable (the ``cluster`` extra)."""
    return importlib.util.find_spec("distributed") is not None


# --------------------------------------------------------------------------- runners

@dataclass
class Runner:
    """Where tasks run; use :func:`open_runner` and close it (it is a context manager).

    Attributes
    ----------
    kind : {"serial", "pool", "dask"}
    n_workers : int
        Tasks that run at once (batches are sized from it).
    address : str
        The Dask scheduler's address ("" otherwise).
    """

    kind: str
    n_workers: int
    address: str = ""
    _pool: ProcessPoolExecutor | None = None
    _client: Any = None
    _cluster: Any = None

    def map(self, fn: Callable[..., Any], items: Sequence[Any], *args: Any) -> Iterator[Any]:
        """Run ``fn(item, *args)`` for every item; yields the results as they complete.

        The order is the completion order: callers key results by their content (a file),
        never by position. A task's exception is raised here (after Dask's retries); a
        worker lost mid-task is replaced and the task re-run by Dask.
        """
        if not items:
            return
        task = partial(_call, fn, args)
        if self.kind == "serial":
            for item in items:
                yield task(item)
        elif self.kind == "pool":
            assert self._pool is not None
            futures = [self._pool.submit(task, item) for item in items]
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except BrokenProcessPool as exc:
                    raise MotionwordsError(f"a worker process of the pool died ({exc}); out of memory? "
                                           "try fewer build.n_jobs, or a Dask cluster (--scheduler), "
                                           "which re-runs the tasks of a lost worker") from exc
                yield result
        else:
            from distributed import as_completed as dask_completed

            # The constant arguments go as a keyword, where Dask resolves the futures that
            # share() returned (a future inside a partial would reach the task unresolved).
            futures = self._client.map(_call_kw, list(items), fn=fn, args=args, pure=False,
                                       retries=TASK_RETRIES)
            try:
                for fut in dask_completed(futures, loop=self._client.loop):
                    yield _dask_result(fut, self.address)
            finally:
                self._client.cancel(futures)

    def share(self, obj: Any) -> Any:
        """``obj`` as a task argument sent once: on Dask, scattered to every worker (the
        returned future is resolved in the tasks); otherwise ``obj`` itself."""
        if self.kind != "dask":
            return obj
        return self._client.scatter([obj], broadcast=True, hash=False)[0]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        if self.kind == "dask":
            where = "LocalCluster" if self._cluster is not None else self.address
            return f"dask on {where} ({self.n_workers} workers)"
        return f"{self.kind} ({self.n_workers} process{'es' if self.n_workers > 1 else ''})"


def _call(fn: Callable[..., Any], args: tuple[Any, ...], item: Any) -> Any:
    return fn(item, *args)


def _call_kw(item: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(item, *args)


def _dask_result(fut: Any, address: str) -> Any:
    from distributed import KilledWorker

    try:
        return fut.result()
    except KilledWorker as exc:
        raise MotionwordsError(
            f"Dask task {fut.key} lost its worker too often on {address} (KilledWorker: {exc}); "
            "the workers die while running it: check their memory limit and logs") from exc


def open_runner(scheduler: str | None = None, *, n_jobs: int = 0, n_tasks: int = 0,
                serial: bool = False) -> Runner:
    """Choose and start a runner.

    Parameters
    ----------
    scheduler : str or None
        A Dask scheduler address (``tcp://host:8786``), or ``local`` (a LocalCluster here),
        ``pool`` (process pool), ``serial`` (this process), ``auto``. ``None`` reads
        ``$MOTIONWORDS_SCHEDULER``, else ``auto``.
    n_jobs : int
        Local processes (0: one per core); 1 makes ``auto`` and ``pool`` run in this process.
    n_tasks : int
        Files the job has (the pool starts no more workers than that). ``auto`` is the
        process pool, whatever the number: on one machine it beats a LocalCluster.
    serial : bool
        ``auto`` and ``pool`` run in this process (e.g. a build without a parse cache).

    Raises
    ------
    ConfigError
        ``local`` or an address without ``distributed`` installed, or a scheduler that does
        not answer (key ``--scheduler``).
    """
    if scheduler is None:
        scheduler = os.environ.get(SCHEDULER_ENV, "")
    scheduler = scheduler.strip() or "auto"
    cores = n_jobs or os.cpu_count() or 1
    if scheduler == "auto":
        scheduler = "serial" if n_jobs == 1 or serial else "pool"
    if scheduler == "serial" or (scheduler == "pool" and (cores == 1 or serial or n_tasks == 1)):
        return Runner("serial", 1)
    if scheduler == "pool":
        n = max(1, min(cores, n_tasks)) if n_tasks else cores
        # forkserver, not fork: a fork of a process with other threads (a test's daemon, a
        # logging handler, libzmq) can inherit a held lock and hang its child for ever.
        context = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods()
                                              else "spawn")
        return Runner("pool", n, _pool=ProcessPoolExecutor(max_workers=n, mp_context=context))
    return _dask_runner(scheduler, cores)


def _dask_runner(scheduler: str, cores: int) -> Runner:
    """A Dask runner: a LocalCluster of ``cores`` workers (``local``) or the scheduler at an address."""
    if scheduler not in SCHEDULER_KEYWORDS and ":" not in scheduler:
        raise ConfigError(f"must be a Dask scheduler address (tcp://host:8786) or one of "
                          f"{', '.join(SCHEDULER_KEYWORDS)}; got {scheduler!r}", key="--scheduler")
    if not has_distributed():
        raise ConfigError(f"{scheduler!r} needs Dask: pip install 'motionwords[cluster]'", key="--scheduler")
    from distributed import Client, LocalCluster

    # Dask logs every worker start and stop at INFO; keep them out of the command's output
    # unless the user asked for DEBUG (``motionwords -v``).
    dask_log = logging.getLogger("distributed")
    if dask_log.level == logging.NOTSET and not log.isEnabledFor(logging.DEBUG):
        dask_log.setLevel(logging.WARNING)
    if scheduler == "local":
        cluster = LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, **LOCAL_CLUSTER_OPTIONS)
        client = Client(cluster, set_as_default=False, direct_to_workers=True)
        return Runner("dask", cores, cluster.scheduler_address, _client=client, _cluster=cluster)
    try:
        # direct_to_workers: results (feature arrays) come straight from the workers, and
        # scattered data goes straight to them; the scheduler only sees task descriptions.
        client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False,
                        direct_to_workers=True)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"no Dask scheduler answered at {scheduler!r}: {exc}", key="--scheduler") from exc
    n = sum(client.nthreads().values())
    if n < 1:
        client.close()
        raise ConfigError(f"the Dask scheduler at {scheduler!r} has no workers", key="--scheduler")
    return Runner("dask", n, scheduler, _client=client)


def add_scheduler_argument(parser: Any) -> None:
    """The ``--scheduler ADDRESS`` flag of ``build``, ``tag`` and ``eval``."""
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="run the per-file work as Dask tasks on this scheduler (tcp://host:8786), "
                        f"or local / pool / serial; default ${SCHEDULER_ENV}, else the process pool")


def batches_of(items: Sequence[Any], n_workers: int) -> list[list[Any]]:
    """Items dealt round-robin into ``4 x n_workers`` batches: each task amortises its hop."""
    n_batches = min(len(items), max(1, n_workers) * 4)
    return [list(items[i::n_batches]) for i in range(n_batches)] if items else []


# --------------------------------------------------------------------------- task functions

#: Per worker process: loaded engines by (index path, manifest mtime), so a worker that tags
#: many recordings loads the index once.
_ENGINES: dict[tuple[str, int], Any] = {}


def _engine(index_path: str) -> Any:
    from motionwords.daemon.loaded_index import Engine

    key = (str(index_path), Path(index_path, "manifest.json").stat().st_mtime_ns)
    if key not in _ENGINES:
        _ENGINES.clear()
        _ENGINES[key] = Engine.load(index_path)
    return _ENGINES[key]


def tag_batch(items: list[tuple[str, str]], index_path: str, config: Any) -> list[dict[str, Any]]:
    """Tag recordings in process (``motionwords tag``'s per-file task).

    Parameters
    ----------
    items : list of (path, stream id)
        The recordings, with the stream ids the client chose for them.
    index_path : str
        The index directory, read by the worker.
    config : Config
        Window, match and stream settings.

    Returns
    -------
    list of dict
        Per recording: ``path``, ``tags`` (list of :class:`~motionwords.clients.tagger.Tag`),
        ``n_ranks``, ``duration_s``; and ``error`` (one line naming the file) for a recording
        that could not be tagged (its ``tags`` empty): one bad file never stops the others.
    """
    from motionwords.clients.schedule import load_sources
    from motionwords.clients.tagger import tag_in_process
    from motionwords.protocol.errors import MotionwordsError

    engine = _engine(index_path)
    out = []
    for path, stream in items:
        try:
            (source,) = load_sources([path], stream=stream)
            tags, n_ranks = tag_in_process(source, engine, config)
        except (MotionwordsError, OSError, ValueError) as exc:
            message = " ".join(str(exc).split())
            out.append({"path": path, "tags": [], "n_ranks": 0, "duration_s": 0.0,
                        "error": message if message.startswith(path) else f"{path}: {message}"})
            continue
        out.append({"path": path, "tags": tags, "n_ranks": n_ranks, "duration_s": source.duration_s})
    return out


def tag_recordings(recordings: Sequence[str], index_path: str, config: Any, *, scheduler: str | None = None,
                   progress: Any = None, failures: list[str] | None = None) -> tuple[list[Any], float, int]:
    """Tag BVH files or folders in process, on the runner ``scheduler`` chooses.

    Every recording is one :func:`tag_batch` item (its own stream table, the index shared),
    so where it runs changes nothing: the tags come back in file order.

    ``failures``: when given, each recording that cannot be tagged (and each named path
    that yields none: missing, an empty folder, a FIFO) is appended to it as one line
    naming the file, and the others are tagged; when None, the first one raises
    ``MotionwordsError``.

    Returns
    -------
    tags, total_s, n_recordings
        Every recording's tags, recordings in file order; seconds of motion tagged; files.
    """
    from motionwords.clients.schedule import stream_ids
    from motionwords.daemon.progress import Progress
    from motionwords.protocol.bvh import scan_bvh_paths
    from motionwords.protocol.errors import MotionwordsError

    found, problems = scan_bvh_paths(recordings)
    if problems and failures is None:
        raise problems[0]
    if failures is not None:
        failures.extend(str(p) for p in problems)
    files = [str(f) for f in found]
    items = list(zip(files, stream_ids(files, None)))
    done: dict[str, dict[str, Any]] = {}
    with Progress(len(files), "recordings", progress) as bar, \
            open_runner(scheduler, n_jobs=config.build.n_jobs, n_tasks=len(files)) as runner:
        for results in runner.map(tag_batch, batches_of(items, runner.n_workers), str(index_path), config):
            for r in results:
                done[r["path"]] = r
            bar.advance(len(results), note=Path(results[-1]["path"]).name if results else "")
    errors = [done[f]["error"] for f in files if "error" in done[f]]
    if errors and failures is None:
        raise MotionwordsError(errors[0])
    if failures is not None:
        failures.extend(errors)
    tags = [t for f in files for t in done[f]["tags"]]
    return tags, float(sum(done[f]["duration_s"] for f in files)), len(files)
