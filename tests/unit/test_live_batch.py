"""The group's second pass batched across streams (live_batch.py, engine/live_top.py) gives the
outputs of one frame, and one stream, at a time: the top clips of many windows in one 2-D pass,
whole groups with many streams ranking at once, and bugs inside a batch costing one frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from motionwords.clients import synth
from motionwords.daemon import live_batch
from motionwords.daemon.config import load_config
from motionwords.daemon.engine.live_top import top_many, top_of
from motionwords.daemon.engine.scoring import IncrementalScorer
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import StreamPipeline
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame

FIXTURES = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# --------------------------------------------------------------------------- top_many

@st.composite
def tables_and_windows(draw):
    """Small scoring tables (clips with interleaved, missing documents) and windows of tied weights."""
    n_clips = draw(st.integers(1, 6))
    n_docs = draw(st.integers(0, 14))
    doc_clip = draw(st.lists(st.integers(0, n_clips - 1), min_size=n_docs, max_size=n_docs))
    n_words = draw(st.integers(1, 6))
    indptr, docs, weights = [0], [], []
    for _ in range(n_words):
        mine = sorted(draw(st.sets(st.integers(0, max(n_docs - 1, 0)), max_size=n_docs)) if n_docs else [])
        docs += mine
        # Few distinct weights: documents and clips tie often.
        weights += [draw(st.sampled_from([0.25, 0.5, 1.0])) for _ in mine]
        indptr.append(len(docs))
    stop = [False] * n_words
    tables = ScoringTables(idf=[draw(st.sampled_from([0.0, 1.0, 2.0])) for _ in range(n_words)], stop=stop,
                           indptr=indptr, docs=docs, weights=weights, doc_clip=doc_clip, n_clips=n_clips)
    windows = draw(st.lists(st.lists(st.tuples(st.integers(0, n_words - 1), st.sampled_from([0.5, 1.0, 2.0])),
                                     max_size=8), min_size=1, max_size=6))
    k = draw(st.integers(1, n_clips + 2))
    return tables, windows, k


@settings(max_examples=300, deadline=None)
@given(tables_and_windows())
def test_top_many_is_each_windows_own_top(case):
    tables, windows, k = case
    scorers = []
    for entries in windows:
        s = IncrementalScorer(tables)
        for word, weight in entries:
            s.update([word], [], entering_weights=[weight])
        scorers.append(s)
    dots = np.full((len(scorers), tables.n_docs), np.nan)
    sq_norms = [s.ranking_input(dots[i]) for i, s in enumerate(scorers)]
    got = top_many(tables, dots, sq_norms, k)
    for s, dot, sq, top in zip(scorers, dots, sq_norms, got):
        want = s.top(k)
        for a, b in zip(top, want):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        for a, b in zip(top_of(tables, dot, sq, k), want):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


# --------------------------------------------------------------------------- whole groups

@pytest.fixture(scope="module")
def engine(synth_index):
    return Engine.load(synth_index)


@pytest.fixture(scope="module")
def wave():
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=5))
    return forward_kinematics(motion), motion.skeleton.names, motion.frame_time_s


def _frames(clip, stream, t0=0.0, step=1):
    positions, names, ft = clip
    return [Frame(stream=stream, seq=i, t=t0 + i * ft, positions=p, joints=names)
            for i, p in enumerate(positions[::step])]


def _keys(ranks, events):
    return ([(r.stream, r.seq, r.t, r.window_s, [(e.clip, e.score, e.start_s, e.end_s) for e in r.results])
             for r in ranks],
            [(e.stream, e.kind, e.event_id, e.clip, e.score, e.t, e.duration_s) for e in events])


def _arrivals(wave, n_streams, offsets):
    """n_streams streams in step (their hops fall on the same frames), some shifted, one pausing."""
    arrivals = []
    for k in range(n_streams):
        frames = _frames(wave, f"s{k}", t0=offsets[k % len(offsets)])
        if k == 1:  # a 2 s pause: the window and the matcher reset in the middle of a group
            frames = frames[:40] + [replace(f, seq=40 + i, t=frames[39].t + 2.0 + i * (frames[1].t - frames[0].t))
                                    for i, f in enumerate(frames[40:])]
        if k == 2:  # a repeated seq: refused inside a group, the other streams served
            frames = frames[:30] + [frames[29]] + frames[30:]
        arrivals += [(f, f.t + 1e-4 * k) for f in frames]
    arrivals.sort(key=lambda item: item[1])
    return arrivals


def _one_at_a_time(engine, config, arrivals):
    table, ranks, events, errors = StreamTable(engine, config), [], [], []
    for frame, received in arrivals:
        out, errs = table.handle_many([(frame, received)])
        ranks += out.ranks
        events += out.events
        errors += [type(e).__name__ for e in errs]
    return _keys(ranks, events), errors, table


def _grouped(engine, config, arrivals, sizes):
    table, ranks, events, errors, i = StreamTable(engine, config), [], [], [], 0
    for size in sizes:
        out, errs = table.handle_many(arrivals[i:i + size])
        i += size
        ranks += out.ranks
        events += out.events
        errors += [type(e).__name__ for e in errs]
        if i >= len(arrivals):
            break
    if i < len(arrivals):
        out, errs = table.handle_many(arrivals[i:])
        ranks += out.ranks
        events += out.events
        errors += [type(e).__name__ for e in errs]
    return _keys(ranks, events), errors, table


@FIXTURES
@given(n_streams=st.integers(1, 6), offsets=st.lists(st.sampled_from([0.0, 0.0, 0.01, 0.05]), min_size=1,
                                                    max_size=3),
       sizes=st.lists(st.integers(1, 48), min_size=1, max_size=40))
def test_groups_rank_many_streams_as_one_frame_at_a_time(engine, wave, n_streams, offsets, sizes):
    config = load_config(None, {"streams.max_frame_rate_hz": 1e6})
    arrivals = _arrivals(wave, n_streams, offsets)
    want, want_errors, ref = _one_at_a_time(engine, config, arrivals)
    got, got_errors, table = _grouped(engine, config, arrivals, sizes)
    assert got == want and got_errors == want_errors
    assert table.counts == ref.counts and table.describe() == ref.describe()


def test_a_group_of_streams_in_step_ranks_in_one_pass(engine, wave, monkeypatch):
    # Eight streams in step: a group of one frame of each holds eight rankings, whose top
    # clips come from one top_many call, and match one frame at a time.
    calls, alone = [], []
    real, real_alone = live_batch.top_many, live_batch.top_of

    def counting(tables, dots, sq_norms, k):
        calls.append(len(sq_norms))
        return real(tables, dots, sq_norms, k)

    def counting_alone(tables, dot, sq_norm, k):
        alone.append(1)
        return real_alone(tables, dot, sq_norm, k)

    monkeypatch.setattr(live_batch, "top_many", counting)
    monkeypatch.setattr(live_batch, "top_of", counting_alone)
    config = load_config(None, {"streams.max_frame_rate_hz": 1e6})
    arrivals = _arrivals(wave, 8, [0.0])
    want, _, _ = _one_at_a_time(engine, config, arrivals)
    calls.clear()
    alone.clear()
    got, _, _ = _grouped(engine, config, arrivals, [8] * len(arrivals))
    assert got == want and len(want[0]) > 80
    # Groups with fewer than TOP_MANY_MIN rankings make each alone.
    assert max(calls) >= 7 and min(calls) >= live_batch.TOP_MANY_MIN
    assert sum(calls) + len(alone) == len(want[0]) and sum(calls) > len(want[0]) / 2


def test_a_failing_top_many_falls_back_to_each_window_alone(engine, wave, monkeypatch):
    config = load_config(None, {"streams.max_frame_rate_hz": 1e6})
    arrivals = _arrivals(wave, 8, [0.0, 0.01])
    want, _, _ = _one_at_a_time(engine, config, arrivals)
    calls = []

    def broken(*args):
        calls.append(1)
        raise RuntimeError("boom")

    monkeypatch.setattr(live_batch, "top_many", broken)
    got, errors, _ = _grouped(engine, config, arrivals, [16] * len(arrivals))
    assert got == want and errors == ["InvalidFrame"]  # the repeated seq only
    assert len(calls) > 5


def test_a_ranking_failing_inside_a_batch_costs_only_that_frame(engine, wave, monkeypatch):
    # Stream "s1"'s every ranking raises (a bug, after its window and before its matcher):
    # those frames' outputs go, one error each; the other streams in the same groups are untouched.
    config = load_config(None, {"streams.max_frame_rate_hz": 1e6})
    arrivals = [a for a in _arrivals(wave, 3, [0.0]) if a[0].stream != "s2"]
    want, _, _ = _one_at_a_time(engine, config, [a for a in arrivals if a[0].stream == "s0"])
    n_s1_ranks = len(_one_at_a_time(engine, config, [a for a in arrivals if a[0].stream == "s1"])[0][0])
    rank = StreamPipeline.rank

    def broken(self, step, cosine=None, n_filled=None):
        if self.stream == "s1":
            raise RuntimeError("boom")
        return rank(self, step, cosine, n_filled)

    monkeypatch.setattr(StreamPipeline, "rank", broken)
    got, errors, _ = _grouped(engine, config, arrivals, [16] * len(arrivals))
    assert got == want
    assert errors == ["RuntimeError"] * n_s1_ranks and n_s1_ranks > 10
