"""The stage view's bridge: JSON shapes of the WebSocket feed, stale-pose dropping, many clients, stalls.

Pure code (no sockets): :class:`ViewBridge` and :class:`Outbox` are fed messages and their
outboxes read as a server would. The socket-level twin (real WebSocket clients, one of them
never reading) is ``tests/integration/test_view_server.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from motionwords.clients.view_bridge import STALE_STATUS_S, Outbox, ViewBridge, feed_json
from motionwords.protocol import messages, wire
from motionwords.protocol.messages import Event, Rank, RankEntry, Status

Skeleton = getattr(messages, "Skeleton", None)
needs_skeleton = pytest.mark.skipif(Skeleton is None, reason="protocol has no Skeleton message yet")


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _rank(stream: str = "s1", seq: int = 7, score: float = 0.8) -> Rank:
    entry = RankEntry(clip=3, name="walk_1", label="walk", score=score, start_s=0.5, end_s=2.5, clip_duration_s=4.0)
    return Rank(stream=stream, seq=seq, t=1.25, latency_ms=0.7, results=(entry,), window_s=2.5)


def _event(stream: str = "s1", kind: str = "start", event_id: int = 0) -> Event:
    return Event(stream=stream, kind=kind, event_id=event_id, clip=3, name="walk_1", label="walk", score=0.7,
                 t=3.5, duration_s=None if kind == "start" else 1.2)


def _status(n_streams: int = 2) -> Status:
    return Status(uptime_s=12.0, n_streams=n_streams, frames_in=1000, frames_out=90, drops={"bad_schema": 1},
                  index_version="abc123", index_path="/x/index", n_clips=32)


def _skeleton(stream: str = "s1", seq: int = 0):
    pos = np.arange(45, dtype=np.float32).reshape(15, 3) / 7.0
    return Skeleton(stream=stream, seq=seq, t=seq / 30.0, positions=pos)


def _read(box: Outbox) -> list[dict]:
    out = []
    while True:
        texts = box.take(1000)
        if not texts:
            return out
        out.extend(json.loads(t) for t in texts)


# ------------------------------------------------------------------ JSON shapes (SPEC section 13)

def test_rank_event_status_json_carry_the_msgpack_fields():
    for msg in (_rank(), _event(), _event(kind="end"), _status()):
        obj = feed_json(msg)
        payload = wire.to_map(msg)  # the msgpack map: the same keys and values
        assert obj == payload, type(msg).__name__
        assert obj["v"] == messages.PROTOCOL_VERSION
        json.dumps(obj, allow_nan=False)  # strict JSON


def test_rank_json_shape_as_the_spec_lists_it():
    obj = feed_json(_rank())
    assert list(obj) == ["v", "type", "stream", "seq", "t", "latency_ms", "window_s", "results"]
    assert obj["results"] == [{"clip": 3, "name": "walk_1", "label": "walk", "score": 0.8, "start_s": 0.5,
                               "end_s": 2.5, "clip_duration_s": 4.0}]


@needs_skeleton
def test_skeleton_json_has_15_rows_of_rounded_numbers():
    obj = feed_json(_skeleton(seq=3))
    assert obj["type"] == "skeleton" and obj["stream"] == "s1" and obj["seq"] == 3
    assert len(obj["pos"]) == 15 and all(len(row) == 3 for row in obj["pos"])
    assert obj["pos"][1] == [round(3 / 7, 4), round(4 / 7, 4), round(5 / 7, 4)]


def test_link_state_says_why_the_daemon_is_unreachable():
    clock = Clock()
    bridge = ViewBridge("tcp://127.0.0.1:5771", "tcp://127.0.0.1:5772", clock=clock)
    link = bridge.link_json()
    assert link["type"] == "link" and link["daemon"] == "down"
    assert "no status message has arrived from tcp://127.0.0.1:5771" in link["reason"]
    bridge.publish(_status())
    bridge.ping_result(True)
    assert bridge.link_json()["daemon"] == "up"
    clock.now += STALE_STATUS_S + 0.5
    down = bridge.link_json()
    assert down["daemon"] == "down" and "for 4 s" in down["reason"]
    bridge.publish(_status())
    bridge.ping_result(False)  # one failed ping is not enough (a busy daemon)
    assert bridge.link_json()["daemon"] == "up"
    bridge.ping_result(False)
    down = bridge.link_json()
    assert down["daemon"] == "down" and "ping on tcp://127.0.0.1:5772 got no answer" in down["reason"]


# ------------------------------------------------------------------ stale skeleton frames

@needs_skeleton
def test_a_slow_client_gets_only_the_latest_skeleton_per_stream_but_every_rank_and_event():
    bridge = ViewBridge()
    box = bridge.add_client()
    _read(box)  # the snapshot
    for seq in range(100):
        for stream in ("a", "b"):
            bridge.publish(_skeleton(stream, seq))
        if seq % 10 == 0:
            bridge.publish(_rank("a", seq))
    bridge.publish(_event("a"))
    got = _read(box)
    skeletons = [m for m in got if m["type"] == "skeleton"]
    assert sorted((m["stream"], m["seq"]) for m in skeletons) == [("a", 99), ("b", 99)]
    assert [m["seq"] for m in got if m["type"] == "rank"] == list(range(0, 100, 10))
    assert [m["kind"] for m in got if m["type"] == "event"] == ["start"]
    assert box.n_replaced == 2 * 99


@needs_skeleton
def test_a_client_that_keeps_up_gets_every_skeleton():
    bridge = ViewBridge()
    box = bridge.add_client()
    _read(box)
    seqs = []
    for seq in range(20):
        bridge.publish(_skeleton("a", seq))
        seqs += [m["seq"] for m in _read(box)]
    assert seqs == list(range(20))


def test_latest_only_texts_replace_by_key_and_keep_arrival_order():
    box = Outbox(10)
    box.put_latest(("skeleton", "a"), "a1")
    box.put_latest(("skeleton", "b"), "b1")
    box.put("rank1")
    box.put_latest(("skeleton", "a"), "a2")
    assert box.take() == ["rank1", "b1", "a2"]
    assert box.take() == [] and len(box) == 0


# ------------------------------------------------------------------ many clients, stalls

def test_every_client_gets_every_reliable_message_in_order():
    bridge = ViewBridge()
    boxes = [bridge.add_client() for _ in range(50)]
    for box in boxes:
        _read(box)
    for seq in range(30):
        bridge.publish(_rank("a", seq))
    for box in boxes:
        assert [m["seq"] for m in _read(box)] == list(range(30))


def test_a_stalled_client_is_cut_off_and_the_others_go_on():
    bridge = ViewBridge(max_pending=100)
    stalled, live = bridge.add_client(), bridge.add_client()
    _read(live)
    received = []
    for seq in range(1000):
        bridge.publish(_rank("a", seq))
        received += [m["seq"] for m in _read(live)]
    assert received == list(range(1000))
    assert stalled.overflowed and len(stalled) == 0  # its memory is given back
    assert stalled not in bridge.clients and live in bridge.clients
    assert bridge.counts["overflowed"] == 1
    n_before = stalled.n_queued
    bridge.publish(_rank("a", 1000))  # a cut-off client is no longer offered anything
    assert stalled.n_queued == n_before


def test_notify_is_called_for_every_queued_message():
    calls = []
    bridge = ViewBridge()
    box = bridge.add_client(lambda: calls.append(1))
    n_snapshot = len(calls)
    bridge.publish(_rank())
    bridge.tick()
    assert len(calls) == n_snapshot + 2
    assert box.n_queued == len(calls)


# ------------------------------------------------------------------ snapshot for a new client

def test_a_new_client_gets_hello_status_link_and_each_streams_last_rank_and_events():
    bridge = ViewBridge("tcp://r", "tcp://c")
    bridge.set_library({"path": "/i", "version": "abc", "n_clips": 32, "has_poses": True, "pose_rate_hz": 15.0})
    bridge.publish(_status())
    for seq in range(5):
        bridge.publish(_rank("a", seq))
    bridge.publish(_rank("b", 9))
    bridge.publish(_event("a", "start", 4))
    bridge.publish(_event("a", "end", 4))
    got = _read(bridge.add_client())
    kinds = [m["type"] for m in got]
    assert kinds[0] == "hello" and got[0]["library"]["version"] == "abc" and got[0]["results"] == "tcp://r"
    assert kinds.count("status") == 1 and kinds.count("link") == 1
    assert sorted((m["stream"], m["seq"]) for m in got if m["type"] == "rank") == [("a", 4), ("b", 9)]
    assert [(m["kind"], m["event_id"]) for m in got if m["type"] == "event"] == [("start", 4), ("end", 4)]
    bridge.forget_stream("a")
    got = _read(bridge.add_client())
    assert [m["stream"] for m in got if m["type"] == "rank"] == ["b"]
