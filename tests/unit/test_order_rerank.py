"""Cheap order-aware re-ranking (engine/order.py): the batched DTW kernel, the re-ranker, the live window."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon.config import load_config
from motionwords.daemon.engine import dtw
from motionwords.daemon.engine.dtw import dtw_distance
from motionwords.daemon.engine.order import OrderReranker, RerankParams, make_reranker
from motionwords.daemon.engine.order_dtw import batch_dtw
from motionwords.daemon.engine.order_live import LiveOrder
from motionwords.protocol.errors import ConfigError


def _padded(seqs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    lengths = np.array([s.shape[0] for s in seqs])
    out = np.zeros((len(seqs), int(lengths.max()), seqs[0].shape[1]))
    for i, s in enumerate(seqs):
        out[i, : s.shape[0]] = s
    return out, lengths


@pytest.mark.parametrize("band", [None, 0.1, 0.5, 1, 3])
def test_batch_dtw_equals_the_reference_for_every_candidate(band):
    rng = np.random.default_rng(11)
    for _ in range(15):
        q = rng.normal(size=(int(rng.integers(1, 25)), 3))
        cands = [rng.normal(size=(int(rng.integers(1, 30)), 3)) for _ in range(5)]
        expected = [dtw_distance(q, c, band) ** 2 for c in cands]
        np.testing.assert_allclose(batch_dtw(q, *_padded(cands), band), expected, rtol=1e-9, atol=1e-9)


def test_subsequence_dtw_is_the_best_stretch_of_each_candidate():
    rng = np.random.default_rng(12)
    for _ in range(15):
        q = rng.normal(size=(int(rng.integers(1, 6)), 2))
        cands = [rng.normal(size=(int(rng.integers(1, 8)), 2)) for _ in range(4)]
        expected = [min(dtw_distance(q, c[a:b]) ** 2 for a in range(len(c)) for b in range(a + 1, len(c) + 1))
                    for c in cands]
        np.testing.assert_allclose(batch_dtw(q, *_padded(cands), None, subsequence=True), expected,
                                   rtol=1e-9, atol=1e-12)


def _phases(order: list[int], rng: np.random.Generator, frames_per_phase: int = 30) -> np.ndarray:
    """A 41-column motion through fixed poses in the given order (small noise, one per seed)."""
    centres = np.random.default_rng(0).normal(scale=2.0, size=(4, 41))
    rows = np.concatenate([np.repeat(centres[p][None], frames_per_phase, axis=0) for p in order])
    return rows + rng.normal(scale=0.05, size=rows.shape)


def _engine_and_library():
    from motionwords.daemon.build import fit_library
    from motionwords.daemon.config import BuildConfig

    class Clip:
        def __init__(self, features: np.ndarray) -> None:
            self.features = features.astype(np.float32)
            self.n_frames = features.shape[0]

    rng = np.random.default_rng(5)
    forward = _phases([0, 1, 2, 3], rng)
    # The same rows played backwards: the very same bag of words.
    library = [Clip(forward[::-1]), Clip(forward)] + [Clip(_phases([k, k], rng)) for k in range(4)]
    small = dict(n_words=8, limb_words=0, root_words=0, soft_words=1, stop_share=1.0, segment_window_s=60.0)
    config = BuildConfig(**small)
    vocabulary, index, _ = fit_library(library, config)
    return config, vocabulary, index, library


def test_reversed_motion_ties_in_the_cosine_and_the_reranker_tells_it_apart():
    from motionwords.daemon.build import word_counts

    config, vocabulary, index, library = _engine_and_library()
    query = _phases([0, 1, 2, 3], np.random.default_rng(99), frames_per_phase=27).astype(np.float32)
    hits = index.hits_from_scores(index.score_counts(word_counts(vocabulary, query, config)), 6)
    scores = {h.clip: h.score for h in hits}
    assert scores[0] == pytest.approx(scores[1], abs=1e-9)  # bag of words: reversed = forward
    reranker = make_reranker(RerankParams(method="order", n_candidates=6, alpha=0.0, dims=4), [c.features for c in
                                                                                                 library], 30.0)
    assert isinstance(reranker, OrderReranker)
    # Put the reversed clip first, as the tie-break by clip id does: the re-ranker must swap them.
    clips, new_scores = reranker.rerank(query, [0, 1] + [h.clip for h in hits if h.clip > 1],
                                        [scores[0], scores[1]] + [h.score for h in hits if h.clip > 1])
    assert clips[0] == 1 and clips.tolist().index(0) > 0
    assert new_scores[0] == pytest.approx(scores[1])  # the cosines travel with their clips
    # alpha 1 keeps the cosine order.
    keep = make_reranker(RerankParams(method="order", n_candidates=6, alpha=1.0, dims=4),
                         [c.features for c in library], 30.0)
    assert keep.rerank(query, [0, 1, 2], [0.9, 0.9, 0.1])[0].tolist() == [0, 1, 2]


def test_live_window_picks_the_clip_played_in_its_order():
    _, _, _, library = _engine_and_library()
    reranker = OrderReranker(RerankParams(method="order", alpha=0.0, dims=4), 30.0).fit([c.features for c in library])
    live = LiveOrder(reranker, window_frames=75)  # 2.5 s at 30 Hz
    rng = np.random.default_rng(3)
    stream = _phases([0, 1, 2, 3], rng)[20:98]  # 13 reduced frames of the forward motion, 0 -> 1 -> 2 -> 3
    for lo in range(0, stream.shape[0], 7):  # rows arrive in uneven groups
        live.push(stream[lo:lo + 7])
    assert live.query().shape == (live.n_keep, 4)
    np.testing.assert_allclose(live.query(), reranker.prepare(stream)[-live.n_keep:], atol=1e-12)
    assert live.order([0, 1, 4], [0.8, 0.8, 0.5]).tolist()[0] == 1
    # With document spans (seconds) it looks only around them, with the same answer here.
    assert live.order([0, 1, 4], [0.8, 0.8, 0.5], spans_s=[[0, 4], [0, 4], [0, 2]], rate_hz=30.0)[0] == 1
    live.reset()
    assert live.order([0, 1], [0.8, 0.7]).tolist() == [0, 1]  # nothing held: the cosine order


def test_c_and_numpy_costs_agree_and_fits_repeat(monkeypatch):
    rng = np.random.default_rng(4)
    library = [rng.normal(size=(int(n), 41)) for n in rng.integers(5, 300, size=12)]
    params = RerankParams(method="order", dims=6, rate_hz=7.5)
    a = OrderReranker(params, 30.0).fit(library)
    b = OrderReranker(params, 30.0).fit([x.copy() for x in library])
    assert np.array_equal(a.axes_, b.axes_) and np.array_equal(a.seqs_, b.seqs_)
    q = a.prepare(rng.normal(size=(90, 41)))
    assert q.shape == (23, 6)  # step round(30 / 7.5) = 4
    first = a.costs(q, range(12))
    monkeypatch.setattr(dtw, "_fast_module", lambda: None)
    np.testing.assert_allclose(a.costs(q, list(range(12))), first, rtol=1e-9)
    expected = [dtw_distance(q, a.seqs_[i, : a.lengths_[i]], 0.1) ** 2 / (23 + a.lengths_[i]) for i in range(12)]
    np.testing.assert_allclose(first, expected, rtol=1e-9)


def test_params_are_checked_and_default_offline_only():
    # Default: re-rank offline queries, leave the live window to the cosine.
    assert load_config(None).rerank.method == "order" and load_config(None).rerank.live is False
    assert make_reranker(RerankParams(method="none"), [np.zeros((3, 41))], 30.0) is None
    for bad in ({"method": "fast"}, {"fusion": "mean"}, {"columns": "arms"}, {"n_candidates": 1},
                {"dims": 42}, {"alpha": 1.5}, {"rate_hz": 0.0}, {"band": 0.0}, {"n_candidates": True}):
        with pytest.raises(ValueError, match="rerank"):
            RerankParams(**bad)
    with pytest.raises(ConfigError, match="rerank.method"):
        load_config(None, {"rerank.method": "fast"})


def test_saved_reranker_loads_to_the_same_costs_and_bad_files_are_refused(tmp_path, monkeypatch):
    import json

    from motionwords.daemon.engine.order_store import ORDER_FILE, load_order, save_order
    from motionwords.protocol.errors import IndexFormatError

    rng = np.random.default_rng(8)
    library = [rng.normal(size=(int(n), 41)) for n in rng.integers(5, 120, size=5)]
    fitted = OrderReranker(RerankParams(method="order", dims=3), 30.0).fit(library)
    assert load_order(tmp_path, 5, 30.0) is None
    with pytest.raises(ValueError, match="manifest"):
        save_order(tmp_path, fitted)  # the index comes first
    (tmp_path / "manifest.json").write_text(json.dumps({"arrays_sha256": "a" * 64}))
    save_order(tmp_path, fitted)
    loaded = load_order(tmp_path, 5, 30.0)
    q = fitted.prepare(library[2])
    np.testing.assert_array_equal(loaded.costs(q, range(5)), fitted.costs(q, range(5)))
    assert loaded.params == fitted.params
    with pytest.raises(IndexFormatError, match="5 clips|6 clips"):
        load_order(tmp_path, 6, 30.0)
    with pytest.raises(IndexFormatError, match="rate"):
        load_order(tmp_path, 5, 60.0)
    (tmp_path / "manifest.json").write_text(json.dumps({"arrays_sha256": "b" * 64}))  # a rebuilt index
    with pytest.raises(IndexFormatError, match="another index"):
        load_order(tmp_path, 5, 30.0)
    (tmp_path / "manifest.json").write_text(json.dumps({"arrays_sha256": "a" * 64}))
    good = (tmp_path / ORDER_FILE).read_bytes()
    with np.load(tmp_path / ORDER_FILE, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    np.savez(tmp_path / ORDER_FILE, **{**arrays, "step": np.zeros(0, dtype=np.int64)})
    with pytest.raises(IndexFormatError, match="step must hold one value"):
        load_order(tmp_path, 5, 30.0)
    import zipfile

    # A zip bomb: 300 MB of zeros deflate to about 300 kB; refused before anything inflates.
    with zipfile.ZipFile(tmp_path / ORDER_FILE, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("frames.npy", "w", force_zip64=True) as member:
            for _ in range(300):
                member.write(bytes(1 << 20))
    monkeypatch.setattr("motionwords.daemon.engine.order_store._MAX_ORDER_BYTES", 100 << 20)
    with pytest.raises(IndexFormatError, match="inflate to"):
        load_order(tmp_path, 5, 30.0)
    (tmp_path / ORDER_FILE).write_bytes(good)
    assert load_order(tmp_path, 5, 30.0) is not None
    (tmp_path / ORDER_FILE).write_bytes(b"not an npz")
    with pytest.raises(IndexFormatError, match="unreadable"):
        load_order(tmp_path, 5, 30.0)
