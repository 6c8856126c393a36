"""Regression tests of the live path's reliability (issue 9 items 1-3, 6, 11-13; issue 10 items 2, 8):
the stream table under hostile times, seqs and stream floods, reload swaps, and the control
parameter checks. Pure code: the table is fed decoded frames with explicit arrival times."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from motionwords.clients import synth
from motionwords.daemon.config import load_config
from motionwords.daemon.engine.resample import grid_count
from motionwords.daemon.live_rules import MAX_ORDER_REFUSALS, MAX_SEQ_GAP, MAX_TIME_REFUSALS
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.service_control import display_path, params_from, peek_id
from motionwords.daemon.stream_table import StreamTable
from motionwords.daemon.streams import LiveParams
from motionwords.protocol import wire
from motionwords.protocol.errors import ControlError, InvalidFrame, LimitExceeded, ProtocolError
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import ControlRequest, Frame


@pytest.fixture(scope="module")
def index_dir(synth_index):
    return synth_index


@pytest.fixture(scope="module")
def engine(index_dir):
    return Engine.load(index_dir)


@pytest.fixture(scope="module")
def wave():
    motion = synth.generate(synth.ClipSpec("wave", duration_s=6.0, seed=5))
    return forward_kinematics(motion), motion.skeleton.names, motion.frame_time_s


def frames_of(clip, stream="s", seq0=0, t0=0.0, n=None):
    positions, names, ft = clip
    positions = positions if n is None else positions[:n]
    return [Frame(stream=stream, seq=seq0 + i, t=t0 + i * ft, positions=p, joints=names)
            for i, p in enumerate(positions)]


def feed(table, frames, received=None):
    out_ranks, out_events = [], []
    for f in frames:
        out = table.handle(f, received_s=f.t if received is None else received)
        out_ranks += out.ranks
        out_events += out.events
    return out_ranks, out_events


# -- 1. huge frame times ---------------------------------------------------------------

def test_grid_count_refuses_times_float64_cannot_resolve_instead_of_walking():
    # At 1e20 a 30 Hz step is lost in the rounding (1e20 + 1/30 == 1e20): the old loop
    # walked ~245,000 steps there (7 s of the daemon) and forever at 1e300.
    for t in (1e20, 1e21):
        with pytest.raises(ValueError, match="too large"):
            grid_count(t, t, 30.0)
    # Ordinary times keep their exact counts (the last grid point <= t_last).
    assert grid_count(0.0, 1.0, 30.0) == 31
    assert grid_count(1.7e9, 1.7e9 + 2.0, 30.0) == 61
    assert grid_count(0.0, 0.1, 30.0) == 4  # 0.1 * 30 rounds to 3.0000000000000004


@pytest.mark.parametrize("t", [1e20, 1e21, 1e300, -1e300, 2.0**32 + 1.0])
def test_a_huge_frame_time_is_refused_and_other_streams_keep_ranking(engine, wave, t):
    table = StreamTable(engine, load_config())
    real = frames_of(wave, "real")
    ranks, _ = feed(table, real[:60])
    with pytest.raises(InvalidFrame) as info:  # a new stream opening at a huge time
        table.handle(replace(real[0], stream="junk", t=t), received_s=2.0)
    assert info.value.reason == "time_out_of_range" and "junk" not in table.streams
    with pytest.raises(InvalidFrame) as info:  # and a running one jumping there
        table.handle(replace(real[60], t=t), received_s=2.0)
    assert info.value.reason == "time_out_of_range"
    later, _ = feed(table, real[61:120])
    assert later, "the stream stopped ranking after a refused frame"
    assert table.counts["time_jumps"] == 0


def test_a_time_jump_beyond_the_idle_timeout_restarts_only_that_stream(engine, wave):
    table = StreamTable(engine, load_config())
    a, b = frames_of(wave, "a"), frames_of(wave, "b")
    for fa, fb in zip(a[:90], b[:90]):
        table.handle(fa, fa.t)
        table.handle(fb, fb.t)
    jump = 4.0e9  # within range, 126 years later: another performance
    out = table.handle(replace(a[90], t=jump), received_s=a[90].t)
    assert table.counts["time_jumps"] == 1 and table.counts["stream_restarts"] == 0
    # The restarted stream resampled one grid point, not 1.2e11 of them.
    assert table.streams["a"].pipeline.featurizer._next_k == 1 and out.ranks == []
    assert table.streams["a"].pipeline.scorer.window.n_filled <= 1
    ranks = []
    for f in a[91:180]:  # arrival times go on as before (the sender's clock jumped, not ours)
        ranks += table.handle(replace(f, t=jump + f.t - a[90].t), received_s=f.t).ranks
    assert ranks
    assert table.streams["b"].pipeline.scorer.window.n_filled > 60  # b untouched


# -- 2 and 11. seq counters --------------------------------------------------------------

def test_a_seq_jump_to_the_top_of_uint64_is_not_counted_as_lost_frames(engine, wave):
    table = StreamTable(engine, load_config())
    f = frames_of(wave, "s", n=4)
    table.handle(replace(f[0], seq=1), 0.0)
    table.handle(replace(f[1], seq=2**64 - 1), 0.1)
    assert table.counts["frames_lost"] == 0 and table.counts["seq_jumps"] == 1
    with pytest.raises(InvalidFrame) as info:
        table.handle(replace(f[2], seq=2**64 - 2), 0.2)
    assert info.value.reason == "out_of_order"
    table.handle(replace(f[3], seq=0), 0.3)  # a restart
    # Every counter stays representable (the status message carries them as msgpack ints).
    assert all(0 <= v < 2**64 for v in table.counts.values())
    table.handle(replace(f[0], seq=MAX_SEQ_GAP + 1, t=f[3].t + 0.05), 0.4)
    assert table.counts["frames_lost"] == MAX_SEQ_GAP  # the largest gap still counted as lost


def test_seq_gap_counts_only_frames_that_never_arrived(engine, wave):
    # Accepted 0..9; seq 10..14 arrive with a stalled clock (refused, time_not_increasing);
    # 15 is fine again: nothing was lost. The old count added each refused frame's distance
    # again (1 + 2 + 3 + 4 + 5 = 15). Then 16, 17 never arrive: 2 lost.
    table = StreamTable(engine, load_config())
    f = frames_of(wave, "s", n=30)
    feed(table, f[:10])
    for seq in range(10, 15):
        with pytest.raises(InvalidFrame) as info:
            table.handle(replace(f[10], seq=seq, t=f[9].t), f[9].t)
        assert info.value.reason == "time_not_increasing"
    table.handle(replace(f[10], seq=15), f[10].t)
    assert table.counts["frames_lost"] == 0
    table.handle(replace(f[11], seq=18), f[11].t)
    assert table.counts["frames_lost"] == 2
    # Rate-limited frames arrived too: no gap for them either.
    assert table.counts["stream_restarts"] == table.counts["clock_steps"] == 0


def test_a_clock_stepping_back_while_seq_rises_restarts_the_stream(engine, wave):
    table = StreamTable(engine, load_config())
    f = frames_of(wave, "s", n=150)
    feed(table, f[:100])  # t up to 3.3 s
    # Back by 3 s, seq going on: a restart at once, no frame dropped. (Arrival times go on.)
    back = [replace(g, seq=100 + i, t=g.t - 3.0) for i, g in enumerate(f[100:120])]
    for g, arrival in zip(back, f[100:120]):
        table.handle(g, arrival.t)
    assert table.counts["clock_steps"] == 1
    # Back by 0.2 s (less than the 0.5 s step): refused until MAX_TIME_REFUSALS in a row,
    # then a restart; never a frozen stream until the clock catches up.
    last = back[-1]
    small = [replace(last, seq=last.seq + 1 + i, t=last.t - 0.2 + i * 0.001) for i in range(MAX_TIME_REFUSALS)]
    reasons = []
    for g in small:
        try:
            table.handle(g, f[119].t + 0.01 * g.seq)
            reasons.append("accepted")
        except InvalidFrame as exc:
            reasons.append(exc.reason)
    assert reasons == ["time_not_increasing"] * (MAX_TIME_REFUSALS - 1) + ["accepted"]
    assert table.counts["clock_steps"] == 2 and table.counts["frames_lost"] == 0


def test_a_sender_renumbered_from_above_zero_restarts_instead_of_freezing(engine, wave):
    # A sender restarts counting from 5 (its first frames lost) while its clock goes on:
    # the old table refused every frame as out_of_order until seq passed 100 again.
    table = StreamTable(engine, load_config())
    f = frames_of(wave, "s", n=100)
    feed(table, f)
    renumbered = [replace(g, seq=5 + i, t=f[-1].t + 1.0 + i / 30) for i, g in enumerate(f[:20])]
    reasons = []
    for g in renumbered:
        try:
            table.handle(g, g.t)
            reasons.append("accepted")
        except InvalidFrame as exc:
            reasons.append(exc.reason)
    assert reasons == ["out_of_order"] * (MAX_ORDER_REFUSALS - 1) + ["accepted"] * (20 - MAX_ORDER_REFUSALS + 1)
    assert table.counts["stream_restarts"] == 1
    # Out-of-order frames that do not form a rising sequence of their own never restart it.
    table2 = StreamTable(engine, load_config())
    feed(table2, f)
    stale = [replace(g, seq=50 - i, t=f[-1].t + 0.01 * (i + 1)) for i, g in enumerate(f[:20])]
    for g in stale:
        with pytest.raises(InvalidFrame):
            table2.handle(g, g.t)
    assert table2.counts["stream_restarts"] == 0


# -- 12. degenerate pose -------------------------------------------------------------------

def test_an_all_zero_pose_is_refused_as_degenerate_input_not_a_bug(engine, wave):
    table = StreamTable(engine, load_config())
    f = frames_of(wave, "s", n=3)
    zero = replace(f[0], positions=np.zeros_like(f[0].positions))
    with pytest.raises(InvalidFrame) as info:
        table.handle(zero, 0.0)
    assert info.value.reason == "degenerate_pose" and "up axis" in str(info.value)
    feed(table, f[1:])  # a real pose afterwards opens the stream as usual
    assert table.streams["s"].n_frames == 2


# -- 3. admission under a flood of one-frame ids -------------------------------------------

def test_a_flood_of_one_frame_ids_does_not_lock_out_a_real_performer(engine, wave):
    # 2,000 new ids a second for 3 s (each sends one frame, all 64 slots are long full),
    # and a performer starting 0.1 s in: it must get rankings. The old table refused it as
    # too_many_streams until the junk idled out (10 s).
    table = StreamTable(engine, load_config())
    real = frames_of(wave, "performer", n=90)
    junk_frame = real[0]
    events = [(0.1 + f.t, f) for f in real] + [(i * 0.0005, replace(junk_frame, stream=f"junk-{i}"))
                                                for i in range(6000)]
    events.sort(key=lambda e: e[0])
    ranks, refused = [], {"performer": 0, "junk": 0}
    for received, frame in events:
        try:
            ranks += [r for r in table.handle(frame, received).ranks if r.stream == "performer"]
        except LimitExceeded as exc:
            assert exc.reason == "too_many_streams"
            refused["performer" if frame.stream == "performer" else "junk"] += 1
    assert ranks, refused
    assert table.streams["performer"].established
    assert refused["performer"] < 5  # a few first frames at most, while the junk was fresh
    assert len(table.streams) <= 3 * 64 and table.counts["candidates_evicted"] > 1000


def test_established_streams_are_never_evicted_for_new_ids(engine, wave):
    config = load_config(None, {"limits.max_streams": 2})
    table = StreamTable(engine, config)
    for fa, fb in zip(frames_of(wave, "a", n=3), frames_of(wave, "b", n=3)):
        table.handle(fa, fa.t)
        table.handle(fb, fb.t)
    for i in range(50):
        with pytest.raises(LimitExceeded):
            table.handle(replace(frames_of(wave, "x", n=1)[0], stream=f"x{i}"), 1.0)
    assert set(table.streams) == {"a", "b"} and all(s.established for s in table.streams.values())


# -- 6. reload: swap the index under running streams ------------------------------------

def test_swapping_in_the_same_index_keeps_windows_matches_and_event_ids(engine, index_dir, wave):
    config = load_config()
    ref, swapped = StreamTable(engine, config), StreamTable(engine, config)
    frames = frames_of(wave, "s")
    half = len(frames) // 2
    ref_ranks, ref_events = feed(ref, frames)
    ranks_a, events_a = feed(swapped, frames[:half])
    assert swapped.swap_engine(Engine.load(index_dir)) == []  # nothing ends
    ranks_b, events_b = feed(swapped, frames[half:])
    got = ranks_a + ranks_b
    assert [r.seq for r in got] == [r.seq for r in ref_ranks]  # no hole in the rankings
    for r, g in zip(ref_ranks, got):
        # The swap rescored the window exactly (a resync); the reference holds the running
        # sums, which may leave a clip at 1e-17 rather than 0: compare the clips that score.
        ref_hits = [(e.clip, e.score) for e in r.results if e.score > 1e-9]
        got_hits = [(e.clip, e.score) for e in g.results if e.score > 1e-9]
        assert [c for c, _ in ref_hits] == [c for c, _ in got_hits]
        assert np.allclose([s for _, s in ref_hits], [s for _, s in got_hits], atol=1e-9)
    assert [(e.kind, e.event_id) for e in events_a + events_b] == [(e.kind, e.event_id) for e in ref_events]


def test_event_ids_increase_across_streams_and_parameter_changes(engine, wave):
    table = StreamTable(engine, load_config())
    ids = []
    for stream in ("a", "b"):
        ids += [e.event_id for e in feed(table, frames_of(wave, stream))[1] if e.kind == "start"]
    ended = table.set_params(replace(table.params, window=replace(table.params.window, window_s=2.0)))
    ids += [e.event_id for e in feed(table, frames_of(wave, "a", seq0=1000, t0=100.0))[1] if e.kind == "start"]
    assert len(ids) >= 3 and ids == sorted(ids) and len(set(ids)) == len(ids)
    assert all(e.kind == "end" for e in ended)  # set_params ends the matches it restarts


def test_a_rank_reports_the_seconds_actually_in_its_window(engine, wave):
    table = StreamTable(engine, load_config())
    ranks, _ = feed(table, frames_of(wave, "s"))
    first, last = ranks[0], ranks[-1]
    assert first.window_s < 0.5 * table.params.window_s  # a third full, not the configured 2.5 s
    min_fill_frames = table.streams["s"].pipeline.params.frames(engine.rate_hz)[2]
    assert first.window_s == pytest.approx(min_fill_frames / engine.rate_hz,
                                           abs=0.1 / engine.rate_hz + 0.1)
    assert last.window_s == pytest.approx(table.params.window_s, abs=1.0 / engine.rate_hz)


# -- 13. control parameters ----------------------------------------------------------------

@pytest.mark.parametrize("args", [{"top_k": float("inf")}, {"top_k": float("nan")}, {"window_s": float("nan")},
                                  {"hop_s": float("nan")}, {"min_fill": float("nan")}, {"enter": float("inf")},
                                  {"top_k": 2.5}, {"top_k": "3"}, {"threshold": 0.5}, {"top_k": 2**70}])
def test_set_params_refuses_non_finite_and_malformed_values_with_a_sentence(args):
    params = LiveParams.from_config(load_config())
    with pytest.raises((ControlError, ProtocolError, Exception)) as info:
        params_from(params, args)
    # A ControlError (bad_args) or a range check's ConfigError / ParameterError; never a bare Python error.
    assert type(info.value).__name__ in ("ControlError", "ConfigError", "ParameterError"), repr(info.value)
    assert "NaN to integer" not in str(info.value) and "ValueError" not in str(info.value)


def test_status_paths_and_refused_request_ids_are_safe_to_encode():
    weird = b"/tmp/idx-\xff\xfe".decode("utf-8", "surrogateescape")  # what argv gives for non-UTF-8
    shown = display_path(weird)
    assert shown == "/tmp/idx-\ufffd\ufffd" and shown.encode("utf-8")
    assert display_path("/plain/path") == "/plain/path"
    good = wire.encode(ControlRequest(cmd="ping", id=42))[-1]
    import msgpack
    bad = msgpack.packb({"v": "1.0", "type": "request", "cmd": 5, "id": 42})
    assert peek_id([bad], Limits()) == 42 and peek_id([good], Limits()) == 42
    assert peek_id([b"\xc1garbage"], Limits()) is None
    assert peek_id([msgpack.packb({"id": True})], Limits()) is None
