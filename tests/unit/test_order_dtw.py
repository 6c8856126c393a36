"""The order re-ranker's numpy DTW (engine/order_dtw.py) against the reference, pair by pair."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.engine import dtw
from motionwords.daemon.engine.dtw import band_frames, dtw_distance
from motionwords.daemon.engine.order import OrderReranker, RerankParams
from motionwords.daemon.engine.order_dtw import band_windows, banded_dtw


def _library(rng: np.random.Generator, lengths: list[int], d: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sequences of these lengths, stored one after the other behind 3 frames of padding."""
    seqs = [rng.normal(size=(m, d)) for m in lengths]
    return np.concatenate([rng.normal(size=(3, d))] + seqs), seqs


@pytest.mark.parametrize("band", [None, 0.1, 0.25, 1.0, 1, 2, 7])
def test_banded_dtw_equals_the_reference_for_every_candidate_in_any_order(band):
    rng = np.random.default_rng(21)
    for _ in range(25):
        d = int(rng.integers(1, 5))
        lengths = [int(m) for m in rng.integers(1, 45, size=int(rng.integers(1, 9)))]
        frames, seqs = _library(rng, lengths, d)
        starts = 3 + np.concatenate(([0], np.cumsum(lengths)[:-1]))
        q = rng.normal(size=(int(rng.integers(1, 40)), d))  # shorter and longer than the candidates
        pick = rng.permutation(len(lengths))
        expected = [dtw_distance(q, seqs[p], band) ** 2 for p in pick]
        got = banded_dtw(q, frames, starts[pick], np.array(lengths)[pick], band)
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_banded_dtw_edge_shapes_and_a_candidate_met_twice():
    rng = np.random.default_rng(22)
    frames, seqs = _library(rng, [1, 1, 60, 2], 3)
    starts, lengths = np.array([3, 4, 5, 65]), np.array([1, 1, 60, 2])
    for n in (1, 2, 61):
        q = rng.normal(size=(n, 3))
        ids = np.array([2, 0, 2, 3, 1])  # one long candidate among single frames, twice
        expected = [dtw_distance(q, seqs[i], 0.1) ** 2 for i in ids]
        np.testing.assert_allclose(banded_dtw(q, frames, starts[ids], lengths[ids], 0.1), expected, rtol=1e-9,
                                   atol=1e-9)
    q = seqs[2].copy()
    assert banded_dtw(q, frames, starts[[2]], lengths[[2]], 0.1)[0] == pytest.approx(0.0, abs=1e-9)


def test_band_windows_are_band_frames():
    lengths = np.arange(1, 400)
    for band in (0.1, 0.05, 0.25, 0.5, 1.0, 3, 1):
        for n in (1, 7, 25, 150):
            assert band_windows(band, n, lengths).tolist() == [band_frames(band, n, int(m)) for m in lengths]
    assert band_windows(None, 5, lengths) is None
    for bad in (0.0, 1.5, 0, True, "0.1"):
        with pytest.raises(ValueError):
            band_windows(bad, 5, lengths)


def test_order_costs_numpy_and_c_agree_on_long_and_short_clips(monkeypatch):
    pytest.importorskip("dtaidistance")
    rng = np.random.default_rng(23)
    library = [rng.normal(size=(int(n), 41)) for n in (20, 30, 31, 45, 600, 70, 12, 300)]
    reranker = OrderReranker(RerankParams(), 30.0).fit(library)
    assert dtw.has_fast_dtw()
    for n in (6, 90, 700):
        q = reranker.prepare(rng.normal(size=(n, 41)))
        ids = rng.permutation(len(library))
        c_costs = reranker.costs(q, ids)
        with monkeypatch.context() as m:
            m.setattr(dtw, "_fast_module", lambda: None)
            np_costs = reranker.costs(q, ids)
        np.testing.assert_allclose(np_costs, c_costs, rtol=1e-9)
