"""Fitting several vocabularies at once, one per core: the build's k-means in parallel.

A build fits three independent k-means vocabularies (``build.vocabulary_blocks``). Fitted one
after the other, each uses scikit-learn's OpenMP threads for its Lloyd iterations, but its
k-means++ seeding (about a quarter of the time) runs mostly on one core, and on a busy
machine OpenMP's spinning threads cost far more than they give. :func:`fit_vocabularies`
instead fits them side by side in threads, each k-means on one OpenMP thread and BLAS on one
thread, longest first, so the cores stay busy through seeding and iterations alike.

The vocabularies are the same: k-means' result does not depend on its thread count here
(scikit-learn's Lloyd step sums each thread's chunks of frames, so the sums may round
differently in the last float64 bit, and the centroids are stored as float32), which
``tests/bench/behaviour_hash.py`` checks on bandai1 (the index hash is that of one fit after
the other with scikit-learn's own threads) and ``tests/unit/test_vocabulary_threads.py`` on
generated frames. It sits in the daemon layer because the engine starts no threads; the engine's
``fit_vocabulary_set`` takes it as its ``fit_all``. scikit-learn and threadpoolctl are imported
lazily, as in ``vocabulary.py``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import NDArray

from motionwords.daemon.engine.vocabulary import Vocabulary

__all__ = ["fit_vocabularies", "default_fit_workers"]


def default_fit_workers() -> int:
    """The cores this process may use (its CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def fit_vocabularies(vocabularies: Sequence[Vocabulary], arrays: Sequence[NDArray[np.float64]],
                     n_workers: int = 0) -> list[Vocabulary]:
    """``vocabularies[i].fit(arrays[i])`` for every i, on up to ``n_workers`` threads; the fitted ones, in order.

    ``n_workers`` 0 means one per core (:func:`default_fit_workers`); 1, or a single
    vocabulary, fits one after the other in this thread exactly as ``Vocabulary.fit`` alone
    does. The longest fits (frames x words x columns) start first. A fit that raises is
    re-raised here, the first in the given order, as fitting one after the other would.
    """
    if len(vocabularies) != len(arrays):
        raise ValueError(f"{len(arrays)} arrays for {len(vocabularies)} vocabularies")
    workers = min(n_workers or default_fit_workers(), len(vocabularies))
    if workers <= 1:
        return [v.fit(x) for v, x in zip(vocabularies, arrays)]
    import sklearn.cluster  # noqa: F401  (imported once here, not by racing threads)
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # (a scikit-learn dependency)

    def fit_one(i: int) -> Vocabulary:
        with threadpool_limits(limits=1, user_api="openmp"):  # this thread's OpenMP only
            return vocabularies[i].fit(arrays[i])

    cost = [min(x.shape[0], v.max_fit_frames) * v.n_words * x.shape[1] * v.n_init
            for v, x in zip(vocabularies, arrays)]
    longest_first = sorted(range(len(vocabularies)), key=lambda i: -cost[i])
    # BLAS (OpenBLAS) has one thread setting for the whole process: one thread per fit.
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(workers) as pool:
        futures = {i: pool.submit(fit_one, i) for i in longest_first}
        return [futures[i].result() for i in range(len(vocabularies))]
