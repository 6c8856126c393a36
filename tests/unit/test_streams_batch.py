"""The live path's batch shortcuts give the bits of the plain code they replace."""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.daemon import streams
from motionwords.daemon.engine.poses import body_size
from motionwords.daemon.live_skeletons import body_size_of, body_sizes


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1.7, 250.0, 1e6])
def test_element_wise_body_size_is_poses_body_size_bit_for_bit(scale: float) -> None:
    # The skeleton topic's sizes, element-wise over a group's poses, must equal the numpy
    # reduction the clips' poses use, pose by pose, for any unit and any pose (the same float).
    rng = np.random.default_rng(int(scale * 1000) % 2**32)
    poses = rng.normal(size=(500, 15, 3)) * scale
    poses[:50] = np.round(poses[:50], 2)  # short decimals, as BVH files hold them
    want = np.concatenate([body_size(p[None]) for p in poses])
    assert body_sizes(poses).tobytes() == want.tobytes()
    assert body_sizes(poses[:1]).tobytes() == want[:1].tobytes()
    assert np.array([body_size_of(p) for p in poses]).tobytes() == want.tobytes()


def test_step_words_assign_each_step_as_alone(monkeypatch) -> None:
    # One call per assigner for the whole group, each step's share equal to its own call;
    # steps of two engines (a reload between streams) keep their own assigner.
    class Assigner:
        def __init__(self, offset: int) -> None:
            self.offset, self.calls = offset, 0

        def assign(self, rows):
            return (rows[:, :2].astype(np.int32) + self.offset, rows[:, 2:4].astype(np.float32))

        def assign_many(self, parts):
            self.calls += 1
            return [self.assign(p) for p in parts]

    class Engine:
        def __init__(self, assigner) -> None:
            self.assigner = assigner

    class Pipeline:
        def __init__(self, engine) -> None:
            self.engine = engine

    class Step:
        def __init__(self, pipeline) -> None:
            self.pipeline = pipeline

    a, b = Assigner(0), Assigner(100)
    pa, pb = Pipeline(Engine(a)), Pipeline(Engine(b))
    steps = [Step(p) for p in (pa, pb, pa, pa, pb)]
    rows = [np.full((k + 1, 41), float(k), dtype=np.float32) for k in range(len(steps))]
    got = streams.step_words(steps, rows)  # type: ignore[arg-type]
    assert (a.calls, b.calls) == (1, 1)
    for step, r, (words, weights) in zip(steps, rows, got):
        want_words, want_weights = step.pipeline.engine.assigner.assign(r)
        assert np.array_equal(words, want_words) and np.array_equal(weights, want_weights)
