"""StreamFeaturizer.advance_lazy makes the very grid steps of advance, calling for a frame's pose
only when the grid reads it, at most once (most 120 Hz frames onto a 30 Hz grid: never)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.daemon.engine.stream_features import StreamFeaturizer


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(1 / 240, 1 / 20), st.sampled_from([0.0, -0.01, 1.5])), min_size=1,
                max_size=80),
       st.integers(0, 2**32 - 1), st.lists(st.integers(0, 79), max_size=3))
def test_lazy_advance_is_advance(steps, seed, pushes_at):
    rng = np.random.default_rng(seed)
    times = np.cumsum(steps).tolist()
    raw = [rng.normal(size=(15, 3)).astype(np.float32) for _ in times]
    eager, lazy = StreamFeaturizer(), StreamFeaturizer()
    calls: list[int] = []

    def pose(i):
        calls.append(i)
        return raw[i].astype(np.float64)

    for i, t in enumerate(times):
        if i in pushes_at:  # a multi-frame push between: the pending pose is read first
            extra = rng.normal(size=(2, 15, 3))
            t2 = [t - 1e-3, t - 5e-4]  # after the frame before (mostly): continues its segment
            want_rows, got_rows = eager.push(extra, t2), lazy.push(extra, t2)
            assert want_rows.tobytes() == got_rows.tobytes()
        want = eager.advance(raw[i].astype(np.float64), t)
        got = lazy.advance_lazy(i, t, pose)
        assert (want is None) == (got is None)
        if want is not None:
            assert got.positions.tobytes() == want.positions.tobytes()
            assert (got.first, got.t_s) == (want.first, want.t_s)
            assert eager.finish(want).tobytes() == lazy.finish(got).tobytes()
        assert (lazy.n_dropped_out_of_order, lazy.n_gap_restarts) == (eager.n_dropped_out_of_order,
                                                                    eager.n_gap_restarts)
    assert len(calls) == len(set(calls))  # at most once per frame


def test_frames_between_grid_points_make_no_pose():
    f, calls = StreamFeaturizer(30.0), []
    for i in range(121):  # 1 s at 120 Hz: 31 grid points
        f.advance_lazy(i, i / 120.0, lambda j: calls.append(j) or np.full((15, 3), float(j)))
    # Each grid point reads the frame that reaches it and the one before: 2 poses per 4 frames.
    assert 55 <= len(calls) <= 62 and len(set(calls)) == len(calls)


def test_a_push_after_a_lazy_frame_reads_its_pose_first():
    # Frame 11 waits unmade; a push of two frames before the grid point at 0.1 s follows it;
    # frame 12 then passes the grid point and interpolates from the pushed frames, not from 11.
    rng = np.random.default_rng(7)
    raw = [rng.normal(size=(15, 3)) for _ in range(13)]
    pushed = rng.normal(size=(2, 15, 3))
    eager, lazy = StreamFeaturizer(30.0), StreamFeaturizer(30.0)
    for i in range(12):
        eager.advance(raw[i], i / 120.0)
        lazy.advance_lazy(i, i / 120.0, lambda j: raw[j])
    assert eager.push(pushed, [0.0925, 0.093]).shape[0] == lazy.push(pushed, [0.0925, 0.093]).shape[0] == 0
    want, got = eager.advance(raw[12], 0.101), lazy.advance_lazy(12, 0.101, lambda j: raw[j])
    assert want is not None and got is not None and got.positions.tobytes() == want.positions.tobytes()
