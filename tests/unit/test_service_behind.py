"""The service loop's grouping (service._drain_frames): a ranking frame closes its group, so it
waits for no later frame, until the loop is behind its senders; a turn that took all of
``service.max_batch`` left frames waiting, so the next turn groups fully from its first frame."""

from __future__ import annotations

import zmq

from motionwords.clients import synth
from motionwords.daemon.config import load_config
from motionwords.daemon.service import FRAMES_PER_GROUP, Service
from motionwords.protocol import wire
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Frame


class _Queue:
    """Stands in for the frames socket: hands out queued messages, then zmq.Again."""

    def __init__(self) -> None:
        self.parts: list[list[bytes]] = []

    def recv_multipart(self, flags: int = 0) -> list[bytes]:
        if not self.parts:
            raise zmq.Again()
        return self.parts.pop(0)


def _frames(n_streams: int, n_frames: int) -> list[list[bytes]]:
    motion = synth.generate(synth.ClipSpec("wave", duration_s=3.0, seed=5))
    positions, names, ft = forward_kinematics(motion), motion.skeleton.names, motion.frame_time_s
    return [wire.encode(Frame(stream=f"s{k}", seq=i, t=i * ft, positions=positions[i], joints=names))
            for i in range(n_frames) for k in range(n_streams)]


def _service(synth_index, max_batch: int) -> tuple[Service, _Queue, list[tuple[int, int]]]:
    config = load_config(None, {"service.max_batch": max_batch, "streams.max_frame_rate_hz": 1e6,
                                "service.skeleton_topic": False})
    service = Service(config, synth_index, context=zmq.Context.instance())
    queue, groups = _Queue(), []
    service.frames = queue  # type: ignore[assignment]
    service.results = None  # type: ignore[assignment]

    def handle(group):
        out, errors = service.table.handle_many(group)
        assert not errors
        groups.append((len(group), len(out.ranks)))

    service._handle_frames = handle  # type: ignore[method-assign]
    return service, queue, groups


def _warm(service: Service, messages: list[list[bytes]]) -> list[list[bytes]]:
    """Fill the streams' windows (until then nothing ranks); the rest of the messages."""
    warm = [(wire.decode_frame(parts, service.limits), 0.0) for parts in messages[:8 * 40]]
    service.table.handle_many(warm)
    return messages[8 * 40:]


def test_a_full_turn_makes_the_next_turn_group_ranking_frames(synth_index):
    service, queue, groups = _service(synth_index, max_batch=64)
    messages = _warm(service, _frames(8, 90))
    # Turn 1: the socket holds 64 of them (max_batch): ranking frames close their groups.
    queue.parts = messages[:64]
    service._drain_frames()
    first = list(groups)
    # Turn 2: the last turn took max_batch, so frames are waiting: full groups from the start.
    groups.clear()
    queue.parts = messages[64:192]
    service._drain_frames()
    second = list(groups)
    # Turn 3: turn 2 also took max_batch (64 of 128): still behind.
    groups.clear()
    service._drain_frames()
    third = list(groups)
    # Turn 4: the socket empties before max_batch (the rest of the frames): not behind after it.
    groups.clear()
    queue.parts += messages[192:]
    service._drain_frames()
    groups.clear()
    queue.parts = []
    assert sum(n for n, _ in first) == sum(n for n, _ in second) == 64
    assert sum(n for n, _ in third) == 64
    assert [n for n, _ in second] == [FRAMES_PER_GROUP] * 4 == [n for n, _ in third]
    assert sum(r for _, r in second + third) > 0  # ranking frames were among them
    assert any(n < FRAMES_PER_GROUP and r for n, r in first)  # turn 1 closed groups at rankings


def test_a_turn_that_empties_the_socket_leaves_the_next_one_prompt(synth_index):
    service, queue, groups = _service(synth_index, max_batch=1024)
    messages = _warm(service, _frames(8, 90))
    queue.parts = messages[:200]
    service._drain_frames()  # 200 < max_batch: the socket emptied
    groups.clear()
    queue.parts = messages[200:]
    service._drain_frames()
    assert any(n < FRAMES_PER_GROUP and r for n, r in groups)
