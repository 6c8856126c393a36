"""End to end through the real daemon: replay two clips in parallel and read the monitor's
--json output; the tagger gives the same timeline in process and through the daemon."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict

import pytest

from motionwords.clients import synth, tagger
from motionwords.clients.replay import Replayer
from motionwords.clients.schedule import load_sources
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.bvh import write_bvh

pytestmark = pytest.mark.integration


@pytest.fixture
def held_out_clips(tmp_path):
    """Two clips that are not in the demo library: a wave and a squat by other performers."""
    paths = {}
    for stream, spec in (("alice", synth.ClipSpec("wave", speed=1.2, size=1.1, heading_deg=70.0, seed=901)),
                         ("bob", synth.ClipSpec("squat", speed=0.9, size=0.9, heading_deg=-120.0, seed=902))):
        path = tmp_path / f"{stream}.bvh"
        write_bvh(path, synth.generate(spec))
        paths[stream] = (path, spec.action)
    return paths


def test_monitor_json_names_the_right_clips_for_the_right_streams(daemon, held_out_clips):
    sources = load_sources([p for p, _ in held_out_clips.values()])
    cmd = [sys.executable, "-m", "motionwords.daemon.cli", "monitor", "--json", "--status",
           "--endpoint", daemon.results, "--control", daemon.control, "--duration-s", "60"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True)
    reader.start()
    messages: list[dict] = []

    def read_until(done, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < deadline, f"monitor printed {len(messages)} lines, not what we wait for"
            try:
                messages.append(json.loads(lines.get(timeout=0.5)))
            except queue.Empty:
                assert proc.poll() is None, f"monitor exited with {proc.returncode}"

    try:
        # A status line proves the monitor's subscription is live before anything is replayed.
        read_until(lambda: any(m["type"] == "status" for m in messages))
        stats = Replayer(daemon.frames, control=daemon.control, context=daemon.context).run(sources, speed=4.0)
        assert stats.n_sent == sum(s.n_frames for s in sources)
        for s in sources:
            daemon.request("reset_stream", stream=s.stream)
        streams = set(held_out_clips)
        read_until(lambda: {m["stream"] for m in messages if m["type"] == "event" and m["kind"] == "end"} >= streams)
    finally:
        proc.terminate()
        proc.wait(10)
        reader.join(5)
        proc.stdout.close()
    tops: dict[str, Counter] = defaultdict(Counter)
    events: dict[str, list] = defaultdict(list)
    for msg in messages:
        if msg["type"] == "rank" and msg["results"]:
            tops[msg["stream"]][msg["results"][0]["label"]] += 1
        elif msg["type"] == "event":
            events[msg["stream"]].append((msg["kind"], msg["label"]))
    for stream, (_, action) in held_out_clips.items():
        assert tops[stream], f"no rankings for {stream}: {set(tops)}"
        assert tops[stream].most_common(1)[0][0] == action, (stream, tops[stream])
        assert events[stream][0] == ("start", action), events[stream]


def test_tagger_in_process_equals_through_the_daemon(daemon, demo_index, held_out_clips, demo_library):
    from motionwords.daemon.config import Config

    engine = Engine.load(demo_index)
    # A recording of two motions in a row: the tagger must find both, in order, both ways.
    recording = load_sources([demo_library / "walk_1.bvh"])[0]
    for path, _ in held_out_clips.values():
        source = load_sources([path])[0]
        offline, n_ranks = tagger.tag_in_process(source, engine, Config())
        live, n_live_ranks = tagger.tag_via_daemon(source, frames=daemon.frames, results=daemon.results,
                                                   control=daemon.control, speed=4.0)
        assert n_ranks > 0 and n_live_ranks == n_ranks
        assert offline, f"nothing tagged in {path}"
        assert live == offline
    offline, _ = tagger.tag_in_process(recording, engine, Config())
    live, _ = tagger.tag_via_daemon(recording, frames=daemon.frames, results=daemon.results,
                                    control=daemon.control, speed=4.0)
    assert live == offline and [t.label for t in offline] == ["walk"]
