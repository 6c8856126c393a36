"""tests/vectors/stream_vectors.json replayed through the daemon's stream table (its public API only).

The daemon-level drop reasons of SPEC 7.2 have no bytes to decode: their vectors are frame
sequences with the counters they must move. This test plays each through a fresh
``StreamTable`` the way the service does (``handle`` per frame, ``declare_skeleton`` through
``names.validate_skeleton`` and ``table.skeletons``), counting refusals by reason and
``seq_gap`` from ``counts["frames_lost"]``, as ``status`` reports them.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from motionwords.daemon.config import load_config
from motionwords.daemon.loaded_index import Engine
from motionwords.daemon.stream_table import StreamTable
from motionwords.protocol import errors, names
from motionwords.protocol.messages import PROTOCOL_VERSION, Frame

VECTORS = json.loads((Path(__file__).resolve().parent.parent / "vectors" / "stream_vectors.json")
                     .read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def engine(synth_index):
    return Engine.load(synth_index)


def frame_of(j: dict) -> Frame:
    return Frame(stream=j["stream"], seq=j["seq"], t=j["t"], positions=j["pos"],
                 joints=tuple(j["joints"]) if j.get("joints") is not None else None,
                 skeleton=j.get("skeleton"), units=j["units"], up=j["up"])


def test_file_describes_this_protocol():
    assert VECTORS["protocol_version"] == PROTOCOL_VERSION
    assert VECTORS["cases"]


def test_every_daemon_frame_reason_has_a_vector():
    reasons = {s["expect"] for c in VECTORS["cases"] for s in c["steps"] if s.get("expect")}
    assert reasons == {"duplicate_seq", "out_of_order", "time_not_increasing", "time_out_of_range",
                       "unknown_skeleton", "rig_unmapped", "degenerate_pose", "rate_limited", "too_many_streams"}
    assert reasons <= set(errors.DROP_REASONS)


@pytest.mark.parametrize("case", VECTORS["cases"], ids=lambda c: c["name"])
def test_stream_vector(case, engine):
    overrides = dict(case.get("config", {}))
    overrides.update({f"limits.{k}": v for k, v in case.get("limits", {}).items()})
    config = load_config(None, overrides)
    table = StreamTable(engine, config)
    drops: Counter[str] = Counter()
    for i, step in enumerate(case["steps"]):
        if "declare" in step:
            d = step["declare"]
            table.skeletons[d["skeleton"]] = names.validate_skeleton(d["skeleton"], d["joints"], config.limits)
            continue
        try:
            table.handle(frame_of(step["frame"]), received_s=step["received_s"])
            got = None
        except errors.ProtocolError as exc:
            got = exc.reason
            drops[got] += 1
        assert got == step["expect"], f"step {i}: {case['comment']}"
    drops["seq_gap"] = table.counts["frames_lost"]
    for reason, n in case["drops"].items():
        assert drops[reason] == n, reason
    for key, n in case["counts"].items():
        assert table.counts[key] == n, key
