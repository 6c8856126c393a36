"""The live window's order re-ranking (engine/order.py through streams.py): on only with order.npz."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.build import build_index
from motionwords.daemon.config import load_config
from motionwords.daemon.engine.order import OrderReranker, RerankParams
from motionwords.daemon.engine.order_live import LiveOrder, rerank_top
from motionwords.daemon.engine.order_store import ORDER_FILE
from motionwords.daemon.engine.scoring_tables import TopK
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import StreamTable
from motionwords.protocol.errors import ConfigError
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame


@pytest.fixture(scope="module")
def indexes(tmp_path_factory):
    lib = tmp_path_factory.mktemp("lib")
    specs = [synth.ClipSpec(a, duration_s=3.0, seed=i) for i, a in enumerate(("walk", "wave", "squat", "wave"))]
    synth.write_library(lib, specs)
    plain = tmp_path_factory.mktemp("idx") / "plain"
    config = load_config(None, {"build.n_words": 32, "build.n_jobs": 1,
                                "build.cache_dir": str(tmp_path_factory.mktemp("cache"))})
    build_index([lib], plain, config.build, labels_csv=lib / "labels.csv", progress=None)
    ordered = plain.parent / "ordered"
    build_index([lib], ordered, config.build, labels_csv=lib / "labels.csv", progress=None,
                rerank=RerankParams(method="order", alpha=0.0, dims=0))
    assert (ordered / ORDER_FILE).is_file() and not (plain / ORDER_FILE).exists()
    # The index itself is the same; order.npz only sits beside it.
    assert (ordered / "arrays.npz").read_bytes() == (plain / "arrays.npz").read_bytes()
    return Engine.load(plain), Engine.load(ordered)


def _ranks(engine, live: bool = True):
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=7))
    table = StreamTable(engine, load_config(None, {"rerank.live": live}))
    ranks = []
    for i, p in enumerate(forward_kinematics(motion)):
        frame = Frame(stream="s", seq=i, t=i * motion.frame_time_s, positions=p, joints=motion.skeleton.names)
        ranks += table.handle(frame, received_s=frame.t).ranks
    return ranks


def test_order_file_and_rerank_live_turn_the_live_rerank_on_and_it_only_permutes_clips(indexes):
    plain, ordered = indexes
    assert plain.order is None and ordered.order is not None
    before, after = _ranks(plain), _ranks(ordered)
    assert len(before) == len(after) > 0
    # rerank.live off (the default): the order file serves offline queries only.
    assert [[r.clip for r in x.results] for x in _ranks(ordered, live=False)] == \
        [[r.clip for r in x.results] for x in before]
    moved = 0
    for a, b in zip(before, after):
        # Same candidates and the same scores in place (best first); only the clips' places change.
        assert [r.score for r in a.results] == [r.score for r in b.results]
        assert sorted(r.clip for r in a.results) == sorted(r.clip for r in b.results)
        moved += [r.clip for r in a.results] != [r.clip for r in b.results]
    assert moved > 0  # alpha 0: the DTW order alone, which differs from the cosine's somewhere


def test_rerank_top_moves_clips_and_documents_keeps_scores():
    rng = np.random.default_rng(2)
    library = [rng.normal(size=(90, 41)) for _ in range(3)]
    reranker = OrderReranker(RerankParams(method="order", alpha=0.0, dims=4), 30.0).fit(library)
    live = LiveOrder(reranker, 60)
    live.push(library[2][20:80])
    top = TopK(np.array([0, 1, 2]), np.array([0.9, 0.8, 0.7]), np.array([5, -1, 7]))
    starts, ends = np.array([0.0] * 8), np.array([3.0] * 8)
    out = rerank_top(live, top, starts, ends, 30.0)
    assert out.clips[0] == 2 and out.docs[0] == 7  # the clip the window was cut from comes first
    assert out.scores.tolist() == [0.9, 0.8, 0.7]
    assert sorted(zip(out.clips.tolist(), out.docs.tolist())) == [(0, 5), (1, -1), (2, 7)]


def _stream(engine, live: bool = True, events: str = "cosine"):
    """Ranks and events of one wave clip streamed through the stream table (its final reset included)."""
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=7))
    table = StreamTable(engine, load_config(None, {"rerank.live": live, "rerank.live_events": events}))
    ranks, events_out = [], []
    for i, p in enumerate(forward_kinematics(motion)):
        frame = Frame(stream="s", seq=i, t=i * motion.frame_time_s, positions=p, joints=motion.skeleton.names)
        out = table.handle(frame, received_s=frame.t)
        ranks += out.ranks
        events_out += out.events
    events_out += table.reset_stream("s") or []
    return [[r.clip for r in x.results] for x in ranks], [(e.kind, e.clip, e.t, e.score, e.event_id)
                                                          for e in events_out]


def test_live_events_cosine_keeps_the_events_of_the_plain_window_while_the_rankings_move(indexes):
    _, ordered = indexes
    assert load_config(None, {}).rerank.live_events == "cosine"  # the default
    plain_ranks, plain_events = _stream(ordered, live=False)
    moved_ranks, moved_events = _stream(ordered, events="reranked")
    seen_ranks, seen_events = _stream(ordered)  # the serve-time key: the same index, no rebuild
    assert plain_events and seen_ranks == moved_ranks != plain_ranks  # the stage sees the re-ordered ranking
    assert seen_events == plain_events  # and the events are the cosine window's, id for id
    assert moved_events != plain_events  # (the re-ordered candidates do change them: the test can fail)


def test_events_top_picks_the_order_the_setting_names():
    rng = np.random.default_rng(3)
    reranker = OrderReranker(RerankParams(method="order"), 30.0).fit([rng.normal(size=(60, 41)) for _ in range(2)])
    cosine = TopK(np.array([0, 1]), np.array([0.9, 0.8]), np.array([0, 1]))
    reranked = TopK(np.array([1, 0]), np.array([0.9, 0.8]), np.array([1, 0]))
    assert LiveOrder(reranker, 60, events="reranked").events_top(cosine, reranked) is reranked
    assert LiveOrder(reranker, 60, events="cosine").events_top(cosine, reranked) is cosine
    with pytest.raises(ValueError, match="events must be one of"):
        LiveOrder(reranker, 60, events="both")
    with pytest.raises(ValueError, match="rerank.live_events"):
        RerankParams(live_events="both")
    with pytest.raises(ConfigError, match="live_events"):
        load_config(None, {"rerank.live_events": "both"})
