"""The issue-14 benchmark scripts keep running while the code under them moves (tests/bench).

They are scripts that print figures, not tests; what is checked here is what breaks them
silently when a public name moves: each imports and parses ``--help``, the names they look up
in two places resolve in this tree, and the profile scripts' stack tables count what they say.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
SUITE = ["bench_ingest.py", "bench_query_scaling.py", "bench_daemon.py", "bench_capacity.py",
         "profile_live.py", "profile_query.py", "bench_osc.py", "machine.py"]


@pytest.fixture(scope="module", autouse=True)
def _bench_on_path():
    sys.path.insert(0, str(BENCH))
    yield
    sys.path.remove(str(BENCH))


@pytest.mark.parametrize("script", [s for s in SUITE if s != "machine.py"])
def test_each_script_imports_and_has_a_quick_mode(script):
    out = subprocess.run([sys.executable, str(BENCH / script), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "--quick" in out.stdout


def test_machine_block_names_cores_python_numpy_blas_and_load():
    import machine

    text = machine.describe()
    for word in ("cores", "python", "numpy", "BLAS", "load average"):
        assert word in text
    assert machine.rss_mb() > 0


def test_names_looked_up_in_two_places_resolve_here():
    import bench_ingest
    import bench_query_scaling

    from motionwords.protocol import wire

    assert bench_ingest.engine_class().__name__ == "Engine"
    assert bench_ingest.frame_decoder() in (getattr(wire, "decode_frame", None), wire.decode)
    assert bench_ingest.frames_rcvhwm() > 0
    assert callable(bench_query_scaling.fit_library)


def test_jittered_copies_are_near_not_equal_and_keep_ids_unique():
    import bench_query_scaling as bqs

    rng = np.random.default_rng(0)
    clips = [bqs.Clip(f"c{i}", "x", rng.normal(size=(20 + i, 4)).astype(np.float32)) for i in range(3)]
    out = bqs.scaled(clips, 4, 0.05, seed=1)
    assert len(out) == 12 and len({c.id for c in out}) == 12
    assert out[0] is clips[0]
    copy = out[3]
    assert copy.features.shape == clips[0].features.shape and copy.features.dtype == np.float32
    diff = np.abs(copy.features - clips[0].features)
    assert 0 < diff.mean() < 0.2  # 0.05 x a column std of ~1


def test_sample_tables_leave_out_idle_and_samples_outside_the_loop(tmp_path, capsys):
    import profile_live

    raw = tmp_path / "spy.txt"
    raw.write_text(
        "main (cli.py:1);Service._loop (service.py:9);Poller.poll (zmq/sugar/poll.py:80) 60\n"
        "main (cli.py:1);Service._loop (service.py:9);decode (wire.py:3) 30\n"
        "main (cli.py:1);Service._loop (service.py:9);handle (table.py:5);assign (assign.py:7) 10\n"
        "main (cli.py:1);Engine.load (loaded.py:2) 40\n")
    stacks = profile_live.read_spy(raw)
    assert stacks[1] == (["main (cli.py)", "Service._loop (service.py)", "decode (wire.py)"], 30)
    profile_live.print_samples(stacks, frames=1000, rate=100, top=5)
    text = capsys.readouterr().out
    assert "140 samples" in text and "busy in Service._loop (not waiting in poll) 40 = 28.6%" in text
    own = text.split("by own time")[1].split("by cumulative")[0]
    assert "75.0%" in own and "decode (wire.py)" in own  # 30 of the 40 busy samples
    assert "Poller.poll" not in text and "Engine.load" not in text
    # 30 samples at 100 Hz over 1,000 frames = 300 us per frame
    assert "  300.0  decode (wire.py)" in own


def test_every_script_the_performance_section_names_exists_and_every_suite_script_is_named():
    import re

    readme = (BENCH.parents[1] / "README.md").read_text()
    section = readme.split("\n## Performance\n", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"(?:tests/bench/)?\b((?:bench|profile)_\w+\.py)", section))
    assert named, "no benchmark script named in the README's Performance section"
    for script in named:
        assert (BENCH / script).is_file(), script
    for script in SUITE:
        if script != "machine.py":
            assert script in named, f"{script} is not in the README's Performance section"
