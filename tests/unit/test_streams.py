"""The stream table without sockets (stream_table.py, streams.py): stream lifetime, sequence
rules, limits, rig changes, and refusing an index built with other features."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.config import load_config
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import StreamPipeline
from motionwords.protocol.errors import IndexFormatError, InvalidFrame, LimitExceeded
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame


@pytest.fixture(scope="module")
def small_index(synth_index):
    return synth_index


@pytest.fixture(scope="module")
def engine(small_index):
    return Engine.load(small_index)


@pytest.fixture(scope="module")
def wave():
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=5))
    return forward_kinematics(motion), motion.skeleton.names, motion.frame_time_s


def frames_of(clip, stream="s", seq0=0, t0=0.0):
    positions, names, ft = clip
    return [Frame(stream=stream, seq=seq0 + i, t=t0 + i * ft, positions=p, joints=names)
            for i, p in enumerate(positions)]


def feed(table, frames):
    ranks, events = [], []
    for f in frames:
        out = table.handle(f, received_s=f.t)
        ranks += out.ranks
        events += out.events
    return ranks, events


def test_a_stream_opens_on_its_first_frame_and_ranks_the_right_clip(engine, wave):
    table = StreamTable(engine, load_config())
    ranks, events = feed(table, frames_of(wave))
    assert list(table.streams) == ["s"]
    assert ranks and ranks[-1].results[0].label == "wave"
    assert [e.kind for e in events] == ["start"]
    assert [e.kind for e in table.reset_stream("s")] == ["end"]
    assert table.reset_stream("s") is None


def test_sequence_rules_count_gaps_and_refuse_repeats_and_late_frames(engine, wave):
    table = StreamTable(engine, load_config())
    frames = frames_of(wave)
    feed(table, frames[:10])
    with pytest.raises(InvalidFrame) as dup:
        table.handle(frames[9], received_s=frames[9].t)
    assert dup.value.reason == "duplicate_seq"
    feed(table, frames[13:20])            # seq 10..12 never arrive
    assert table.counts["frames_lost"] == 3
    with pytest.raises(InvalidFrame) as late:
        table.handle(frames[15], received_s=frames[15].t)
    assert late.value.reason == "out_of_order"
    restarted = frames_of(wave, t0=0.0)[0]   # seq 0 and time back at 0: the sender restarted
    table.handle(restarted, received_s=100.0)
    assert table.counts["stream_restarts"] == 1


def test_stream_limit_refuses_the_extra_stream_only(engine, wave):
    config = load_config(None, {"limits.max_streams": 2})
    table = StreamTable(engine, config)
    feed(table, frames_of(wave, "a")[:3])  # 3 accepted frames (streams.establish_frames) establish a stream
    feed(table, frames_of(wave, "b")[:3])
    with pytest.raises(LimitExceeded) as info:
        table.handle(frames_of(wave, "c")[0], received_s=0.0)
    assert info.value.reason == "too_many_streams" and set(table.streams) == {"a", "b"}
    feed(table, frames_of(wave, "a")[3:5])  # the existing streams go on


def test_rate_limit_drops_a_flood_but_not_a_normal_stream(engine, wave):
    config = load_config(None, {"streams.max_frame_rate_hz": 100.0})
    table = StreamTable(engine, config)
    frames = frames_of(wave)
    n_refused = 0
    for f in frames:  # all frames arrive at the same instant: a flood
        try:
            table.handle(f, received_s=0.0)
        except LimitExceeded as exc:
            assert exc.reason == "rate_limited"
            n_refused += 1
    burst = 50  # max(10, 0.5 s of the allowed rate)
    assert n_refused == len(frames) - burst
    positions, names, ft = wave
    later = Frame(stream="s", seq=len(frames), t=len(frames) * ft, positions=positions[0], joints=names)
    table.handle(later, received_s=10.0)
    assert table.counts["frames_lost"] == 0  # refused by us, counted as rate_limited, not lost
    normal = StreamTable(engine, config)
    feed(normal, frames)  # 30 Hz paced by its own clock: nothing refused


def test_rig_change_resets_only_that_stream(engine, wave):
    table = StreamTable(engine, load_config())
    feed(table, frames_of(wave, "a"))
    feed(table, frames_of(wave, "b")[:5])
    positions, names, ft = wave
    renamed = tuple("mixamorig:" + n for n in names)  # same rig under another naming scheme
    other = Frame(stream="a", seq=len(positions), t=len(positions) * ft, positions=positions[0], joints=renamed)
    out = table.handle(other, received_s=other.t)
    assert table.counts["rig_changes"] == 1
    assert [e.kind for e in out.events] == ["end"]  # the match in progress on "a" ended
    assert table.streams["b"].n_frames == 5


def test_unmappable_rig_and_unknown_skeleton_are_refused(engine):
    table = StreamTable(engine, load_config())
    with pytest.raises(InvalidFrame) as rig:
        table.handle(Frame(stream="x", seq=0, t=0.0, positions=np.zeros((2, 3), np.float32), joints=("a", "b")), 0.0)
    assert rig.value.reason == "rig_unmapped" and "x" not in table.streams
    with pytest.raises(InvalidFrame) as sk:
        table.handle(Frame(stream="y", seq=0, t=0.0, positions=np.zeros((2, 3), np.float32), skeleton="nope"), 0.0)
    assert sk.value.reason == "unknown_skeleton"


def test_idle_streams_are_evicted_with_their_end_event(engine, wave):
    table = StreamTable(engine, load_config(None, {"streams.idle_timeout_s": 5.0}))
    _, events = feed(table, frames_of(wave))
    assert [e.kind for e in events] == ["start"]
    assert table.evict_idle(now_s=3.0 + 1.0) == []  # 1 s after the last frame: kept
    evicted = table.evict_idle(now_s=3.0 + 6.0)
    assert [e.kind for e in evicted] == ["end"] and not table.streams


def test_engine_refuses_an_index_built_with_other_features(small_index, tmp_path):
    import shutil

    copy = tmp_path / "old"
    shutil.copytree(small_index, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    names = manifest["feature_names"]
    manifest["feature_names"] = ["old_" + names[0]] + names[1:]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(IndexFormatError, match="rebuild the index"):
        Engine.load(copy)


def test_set_params_rebuilds_windows_and_keeps_streams(engine, wave):
    table = StreamTable(engine, load_config())
    feed(table, frames_of(wave)[:30])
    table.set_params(replace(table.params, window=replace(table.params.window, window_s=1.0, top_k=2)))
    assert "s" in table.streams
    ranks, _ = feed(table, frames_of(wave)[30:])
    assert ranks and all(len(r.results) <= 2 for r in ranks)


def _result_keys(out):
    """What a table published, latency aside (it is wall-clock time)."""
    ranks = [(r.stream, r.seq, r.t, r.window_s, [(e.clip, e.score, e.start_s, e.end_s) for e in r.results])
             for r in out.ranks]
    return ranks, [(e.stream, e.kind, e.event_id, e.clip, e.score, e.t, e.duration_s) for e in out.events]


def test_handle_many_equals_handle_frame_by_frame_through_every_rule(engine, wave):
    # Five streams interleaved by arrival time, between them hitting every rule: "b" repeats
    # a seq, sends one late, skips three, then restarts at seq 0; "c" changes rig, then, in
    # the middle of a match, sends an unmappable rig (the match ends unannounced), then goes on;
    # "d" pauses 2 s (a new resampling segment), then
    # doubles its rate (a rate change, and the 40 frames/s limit refuses some of it); "e"
    # is one stream too many. Batches of any size must give what frame-by-frame handling gives.
    positions, names, ft = wave
    renamed = tuple("mixamorig:" + n for n in names)
    config = load_config(None, {"limits.max_streams": 4, "streams.max_frame_rate_hz": 40.0})
    arrivals = [(f, f.t) for f in frames_of(wave, "a")]
    b = frames_of(wave, "b")
    b_order = b[:20] + [b[19], b[15]] + b[24:] + frames_of(wave, "b", t0=b[-1].t - 1.0)[:30]
    arrivals += [(f, f.t + 0.001) for f in b_order]
    c = frames_of(wave, "c") + frames_of(wave, "c", seq0=len(positions), t0=len(positions) * ft)
    c_odd = Frame(stream="c", seq=150, t=c[150].t, positions=np.zeros((2, 3), np.float32), joints=("x", "y"))
    c_renamed = ([replace(f, joints=renamed) for f in c[60:150]] + [c_odd]
                 + [replace(f, joints=renamed) for f in c[151:]])
    arrivals += [(f, f.t + 0.002) for f in c[:60] + c_renamed]
    d = frames_of(wave, "d")[:60]
    d += [replace(f, seq=60 + i, t=d[-1].t + 2.0 + i * ft / 2) for i, f in enumerate(frames_of(wave, "d")[:50])]
    arrivals += [(f, f.t + 0.003) for f in d]
    arrivals += [(f, f.t + 0.004) for f in frames_of(wave, "e")[:3]]
    arrivals.sort(key=lambda item: item[1])

    ref, ref_out, ref_errors = StreamTable(engine, config), [], []
    for frame, received in arrivals:
        try:
            ref_out.append(_result_keys(ref.handle(frame, received)))
        except (InvalidFrame, LimitExceeded) as exc:
            ref_errors.append((exc.reason, str(exc)))
    assert {reason for reason, _ in ref_errors} == {"duplicate_seq", "out_of_order", "rig_unmapped",
                                                    "too_many_streams", "rate_limited"}
    assert all(ref.counts[k] for k in ("frames_lost", "stream_restarts", "rig_changes", "rate_changes"))
    ranks = [r for out in ref_out for r in out[0]]
    events = [e for out in ref_out for e in out[1]]
    assert len(ranks) > 40 and {e[1] for e in events} == {"start", "end"}

    rng = np.random.default_rng(3)
    for sizes in ([len(arrivals)], rng.integers(1, 40, size=len(arrivals)).tolist()):
        got, got_ranks, got_events, got_errors, i = StreamTable(engine, config), [], [], [], 0
        for size in sizes:
            out, errors = got.handle_many(arrivals[i : i + size])
            i += size
            got_ranks += _result_keys(out)[0]
            got_events += _result_keys(out)[1]
            got_errors += [(exc.reason, str(exc)) for exc in errors]
            if i >= len(arrivals):
                break
        assert got_ranks == ranks and got_events == events
        assert got_errors == ref_errors
        assert got.counts == ref.counts and got.describe() == ref.describe()


def test_ranks_due_tells_which_frames_will_rank(engine, wave):
    table = StreamTable(engine, load_config())
    hints, ranked = [], []
    for f in frames_of(wave, "a") + frames_of(wave, "b", t0=0.01):
        hints.append(table.ranks_due(f))
        ranked.append(bool(table.handle(f, received_s=f.t).ranks))
    assert hints == ranked and 10 < sum(ranked) < len(ranked) / 2


def test_a_frame_failing_inside_a_batch_costs_only_that_frame(engine, wave, monkeypatch):
    # Stream "b" hits a bug in the second pass (once its words are in its window) of every
    # frame that completes a feature row: that output goes with the frame, and "a",
    # interleaved with it in the same batches, is untouched (test_live_batch.py breaks the
    # ranking itself).
    alone = StreamTable(engine, load_config())
    want = _result_keys(alone.handle_many([(f, f.t) for f in frames_of(wave, "a")])[0])
    push = StreamPipeline.push

    def broken(self, rows, words=None):
        due = push(self, rows, words)
        if self.stream == "b":
            raise RuntimeError("boom")
        return due

    monkeypatch.setattr(StreamPipeline, "push", broken)
    table = StreamTable(engine, load_config())
    both = [item for pair in zip(frames_of(wave, "a"), frames_of(wave, "b")) for item in pair]
    ranks, events, errors = [], [], []
    for i in range(0, len(both), 16):
        out, errs = table.handle_many([(f, f.t) for f in both[i : i + 16]])
        ranks += _result_keys(out)[0]
        events += _result_keys(out)[1]
        errors += errs
    assert (ranks, events) == want
    # At 30 Hz nearly every frame completes a 30 Hz row (float rounding moves a few).
    assert 80 < len(errors) <= table.streams["b"].n_frames == 90
    assert all(isinstance(e, RuntimeError) for e in errors)
