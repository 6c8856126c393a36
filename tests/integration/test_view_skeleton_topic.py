"""The daemon's ``skeleton/<stream>`` topic (``service.skeleton_topic``): what the stage view draws live."""

from __future__ import annotations

import time

import numpy as np
import pytest

from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.protocol import rigs, wire
from motionwords.protocol.messages import Rank, Skeleton

pytestmark = pytest.mark.integration


def _replay_and_collect(daemon, source) -> tuple[list[Skeleton], list[Rank]]:
    sub = daemon.subscriber(wire.SKELETON_TOPIC_PREFIX, wire.RANK_TOPIC_PREFIX)
    try:
        Replayer(daemon.frames, context=daemon.context).run(source, speed=4.0)
        skeletons: list[Skeleton] = []
        ranks: list[Rank] = []
        last_seq = source[0].n_frames - 1
        deadline = time.monotonic() + 10
        # Until the skeleton of the last frame (or, topic off, the rank of the last hop) is in.
        while time.monotonic() < deadline:
            if not sub.poll(200):
                if ranks and not skeletons and ranks[-1].seq >= last_seq - 3:
                    break
                continue
            msg = wire.decode(sub.recv_multipart())
            if isinstance(msg, Skeleton):
                skeletons.append(msg)
                if msg.seq == last_seq:
                    break
            elif isinstance(msg, Rank):
                ranks.append(msg)
        return skeletons, ranks
    finally:
        sub.close(linger=0)


def test_skeleton_topic_carries_each_analysis_pose_in_body_units(daemon_factory, demo_library):
    daemon = daemon_factory(**{"service.skeleton_topic": True})
    source = load_sources([demo_library / "walk_0.bvh"], stream="walker")
    skeletons, ranks = _replay_and_collect(daemon, source)
    assert ranks and skeletons and skeletons[-1].seq == source[0].n_frames - 1
    assert all(s.stream == "walker" for s in skeletons)
    t = np.array([s.t for s in skeletons])
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t * 30.0, np.round(t * 30.0), atol=1e-6)  # points of the 30 Hz grid
    # At most one pose per frame, each at or before the time of the frame that completed it.
    seqs = [s.seq for s in skeletons]
    assert len(set(seqs)) == len(seqs)
    assert all(s.t <= source[0].start_s + s.seq * source[0].frame_time_s + 1e-6 for s in skeletons)
    # Canonical joints, Y-up, body units: the sender's pose divided by its humerus length.
    mapping = rigs.map_joints(source[0].joints)
    for s in skeletons[::7]:
        canonical = rigs.to_y_up(source[0].positions[s.seq][mapping.indices][None], "y")[0]
        upper = canonical[[9, 12]] - canonical[[10, 13]]
        size = float(np.linalg.norm(upper, axis=1).mean())
        assert s.body_size == pytest.approx(size, rel=1e-5)
        np.testing.assert_allclose(s.positions, canonical / size, atol=1e-4)  # 30 Hz source: grid = frames


def test_skeleton_topic_off_publishes_none(daemon_factory, demo_library):
    daemon = daemon_factory(**{"service.skeleton_topic": False})
    skeletons, ranks = _replay_and_collect(daemon, load_sources([demo_library / "walk_0.bvh"], stream="walker"))
    assert ranks and skeletons == []

