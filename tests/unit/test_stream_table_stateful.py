"""A stateful property test of the stream table (issue 9): random sequences of frames, with
times that step, stall, go back, jump by years or to 1e300, seqs including 0 and 2^64 - 1,
rig changes, unmappable rigs, all-zero poses and several ids, checked against the table's
invariants after every frame:

- it raises nothing but the project's ``ProtocolError`` (never a hang: the work per frame
  is bounded, counted here as the analysis rows one frame resamples);
- every counter is a non-negative int that fits in uint64, and one frame adds at most
  ``MAX_SEQ_GAP`` to the lost frames;
- at most ``max_streams`` streams are established and at most twice as many candidates;
- a frame changes no other established stream.
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from motionwords.clients import synth
from motionwords.daemon.build import build_index
from motionwords.daemon.config import load_config
from motionwords.daemon.live_rules import MAX_SEQ_GAP
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import MAX_TIME_S, StreamTable
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame

MAX_STREAMS = 3
#: Rows one frame may resample: a step up to max_gap_s (1 s) at 30 Hz, or a new segment's 1.
MAX_ROWS_PER_FRAME = 32
IDS = ("a", "b", "c", "d", "e")


@functools.lru_cache(maxsize=1)
def _engine_and_clip() -> tuple[Engine, np.ndarray, tuple[str, ...]]:
    # Built once per test session, in a temporary folder (hypothesis state machines take no fixtures).
    root = Path(tempfile.mkdtemp(prefix="mw-stateful-"))
    specs = [synth.ClipSpec(a, duration_s=2.0, seed=i) for i, a in enumerate(("walk", "wave"))]
    synth.write_library(root / "lib", specs)
    config = load_config(None, {"build.n_words": 16, "build.n_jobs": 1, "build.cache_dir": str(root / "cache"),
                                "build.limb_words": 8, "build.root_words": 4})
    build_index([root / "lib"], root / "index", config.build, labels_csv=root / "lib" / "labels.csv", progress=None)
    motion = synth.generate(synth.ClipSpec("wave", duration_s=2.0, seed=9))
    return Engine.load(root / "index"), forward_kinematics(motion), tuple(motion.skeleton.names)


# What the next frame's time does relative to its stream's last one.
TIME_STEPS = st.one_of(
    st.sampled_from([1 / 120, 1 / 30, 1 / 60, 0.0, -0.01, -0.3, -2.0, 0.9, 1.5, 30.0, 4.0e9]),
    st.floats(min_value=-5.0, max_value=5.0, allow_nan=False),
)
ABSOLUTE_TIMES = st.sampled_from([1e20, 1e21, 1e300, -1e300, 2.0**32, 2.0**32 + 1.0, 0.0, -1.0e9])
SEQ_STEPS = st.one_of(st.sampled_from([1, 1, 1, 0, -1, 2, 5, 2**20, 2**20 + 1]),
                      st.integers(min_value=-50, max_value=50))
ABSOLUTE_SEQS = st.sampled_from([0, 1, 2**64 - 1, 2**63, 2**32])


class StreamTableMachine(RuleBasedStateMachine):
    @initialize()
    def setup(self) -> None:
        self.engine, self.positions, self.names = _engine_and_clip()
        config = load_config(None, {"limits.max_streams": MAX_STREAMS, "streams.idle_timeout_s": 5.0})
        self.table = StreamTable(self.engine, config)
        self.clock = 0.0  # arrival time, seconds (monotonic, as the service's)
        self.sent: dict[str, tuple[int, float]] = {}  # last (seq, t) sent per id
        self.k = 0  # row of the clip for the next pose

    def _frame(self, stream: str, seq: int, t: float, rig: str, pose: str) -> Frame:
        p = self.positions[self.k % len(self.positions)]
        self.k += 1
        if pose == "zero":
            p = np.zeros_like(p)
        names = self.names
        if rig == "renamed":
            names = tuple("mixamorig:" + n for n in names)
        elif rig == "unmappable":
            names = tuple(f"j{i}" for i in range(len(names)))
        return Frame(stream=stream, seq=seq, t=t, positions=p, joints=names)

    def _snapshot(self, other_than: str) -> dict:
        return {s: (slot.last_seq, slot.last_t, slot.n_frames, slot.pipeline.scorer.window.n_filled)
                for s, slot in self.table.streams.items() if s != other_than and slot.established}

    @rule(stream=st.sampled_from(IDS), dt=TIME_STEPS, absolute_t=st.one_of(st.none(), ABSOLUTE_TIMES),
          dseq=SEQ_STEPS, absolute_seq=st.one_of(st.none(), ABSOLUTE_SEQS),
          rig=st.sampled_from(["plain"] * 8 + ["renamed", "unmappable"]),
          pose=st.sampled_from(["real"] * 15 + ["zero"]),
          arrival=st.sampled_from([0.0, 0.001, 1 / 120, 0.05, 0.6, 6.0]))
    def send(self, stream, dt, absolute_t, dseq, absolute_seq, rig, pose, arrival) -> None:
        last_seq, last_t = self.sent.get(stream, (-1, 0.0))
        seq = absolute_seq if absolute_seq is not None else min(max(last_seq + dseq, 0), 2**64 - 1)
        t = absolute_t if absolute_t is not None else last_t + dt
        if not math.isfinite(t):
            t = 0.0
        self.sent[stream] = (seq, t)
        self.clock += arrival
        frame = self._frame(stream, seq, t, rig, pose)
        before = self._snapshot(other_than=stream)
        slot = self.table.streams.get(stream)
        k_before = slot.pipeline.featurizer._next_k if slot is not None else 0
        featurizer = slot.pipeline.featurizer if slot is not None else None
        lost_before = self.table.counts["frames_lost"]
        try:
            self.table.handle(frame, self.clock)
        except ProtocolError:
            pass  # refused: the project's own error, with a reason (anything else fails the test)
        slot = self.table.streams.get(stream)
        if slot is not None:
            k_after = slot.pipeline.featurizer._next_k
            grown = k_after - k_before if slot.pipeline.featurizer is featurizer else k_after
            # Bounded work: a new segment restarts k at 0, so k_after alone bounds it then.
            assert min(grown, k_after) <= MAX_ROWS_PER_FRAME, (k_before, k_after, t)
            if slot.last_t is not None:
                assert abs(slot.last_t) <= MAX_TIME_S
        assert 0 <= self.table.counts["frames_lost"] - lost_before <= MAX_SEQ_GAP
        after = self._snapshot(other_than=stream)
        for other, state in before.items():
            assert after.get(other) == state, f"a frame of {stream!r} changed stream {other!r}"

    @rule(silence=st.sampled_from([0.5, 6.0]))
    def evict(self, silence: float) -> None:
        self.clock += silence
        events = self.table.evict_idle(self.clock)
        assert all(e.kind == "end" for e in events)

    @rule()
    def reload_same_index(self) -> None:
        events = self.table.swap_engine(self.engine)
        assert events == []  # the same index: windows and matches go on

    @invariant()
    def counters_are_bounded(self) -> None:
        if not hasattr(self, "table"):
            return
        for name, value in self.table.counts.items():
            assert isinstance(value, int) and 0 <= value < 2**64, (name, value)

    @invariant()
    def stream_limits_hold(self) -> None:
        if not hasattr(self, "table"):
            return
        established = sum(slot.established for slot in self.table.streams.values())
        assert established <= MAX_STREAMS
        assert len(self.table.streams) - established <= 2 * MAX_STREAMS


StreamTableMachine.TestCase.settings = settings(
    max_examples=60, stateful_step_count=40, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
test_stream_table_state_machine = StreamTableMachine.TestCase
