"""A refused rig change must not move a stream's match clock past the stream's own clock.

Found by the stream-table state machine (test_stream_table_stateful.py): frames on the plain
rig, one frame at t = 4 s on an unmappable rig (refused: the stream keeps its old rig), then a
plain frame at t = 1 s, after the last accepted frame and so accepted. The refused frame used
to end the match at its own 4 s, and the next ranking then raised "match time went backwards"
out of the table.
"""

from __future__ import annotations

import pytest

from motionwords.clients import synth
from motionwords.daemon.config import load_config
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import StreamTable
from motionwords.protocol.errors import InvalidFrame
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame


@pytest.fixture(scope="module")
def engine(synth_index):
    return Engine.load(synth_index)


def test_a_refused_rig_change_then_an_earlier_frame_keeps_serving(engine) -> None:
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=5))
    positions, names = forward_kinematics(motion), tuple(motion.skeleton.names)
    table = StreamTable(engine, load_config(None, {}))
    dt = motion.frame_time_s
    n = 60
    for i in range(n):
        table.handle(Frame(stream="a", seq=i, t=i * dt, positions=positions[i], joints=names), i * dt)
    last_t = (n - 1) * dt
    unmappable = tuple(f"j{i}" for i in range(len(names)))
    with pytest.raises(InvalidFrame) as refused:
        table.handle(Frame(stream="a", seq=n, t=last_t + 4.0, positions=positions[n % len(positions)],
                           joints=unmappable), last_t + dt)
    assert refused.value.reason == "rig_unmapped"
    # The stream goes on, on its old rig, at times between its last frame and the refused one.
    ranked = 0
    for k in range(1, 40):
        pose = positions[(n + k) % len(positions)]
        out = table.handle(Frame(stream="a", seq=n + k, t=last_t + 1.0 + k * dt, positions=pose, joints=names),
                           last_t + (k + 1) * dt)
        ranked += len(out.ranks) if out is not None else 0
    assert ranked > 0
    assert table.streams["a"].last_t == pytest.approx(last_t + 1.0 + 39 * dt)
