"""Fault: index reloads under load, good and broken. Two performers stream in real time to a
daemon process while it is asked to reload its own index and a series of broken ones
(corrupt, truncated, oversized, incompatible, not regular files). Each broken reload is
refused in the control reply and on ``status`` (``reload``: ok false, the error), the old
index keeps serving, and no performer misses a single hop's ranking throughout.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zmq
from faults_support import Collector, DaemonProcess, Motion, PacedSender, hop_gaps, top_label

pytestmark = pytest.mark.integration

HOP_S = 0.1
RELOAD_TIMEOUT_MS = 10_000


def _copy(index: Path, dest: Path) -> Path:
    shutil.copytree(index, dest)
    return dest


def _manifest(path: Path) -> dict:
    return json.loads((path / "manifest.json").read_text())


def _write_manifest(path: Path, manifest: dict) -> None:
    (path / "manifest.json").write_text(json.dumps(manifest))


def _replace_array(path: Path, name: str, npy: bytes, declared_shape: list[int]) -> None:
    """Swap one array of arrays.npz for ``npy`` bytes, keeping the manifest's hash and shape consistent."""
    arrays = path / "arrays.npz"
    buf = io.BytesIO()
    with zipfile.ZipFile(arrays) as src, zipfile.ZipFile(buf, "w") as dst:
        for item in src.infolist():
            dst.writestr(item.filename, npy if item.filename == f"{name}.npy" else src.read(item.filename))
    arrays.write_bytes(buf.getvalue())
    manifest = _manifest(path)
    manifest["arrays_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    manifest["arrays"][name]["shape"] = declared_shape
    _write_manifest(path, manifest)


def broken_indexes(index: Path, work: Path) -> list[tuple[str, Path]]:
    """(what, path) of indexes a reload must refuse, made from a good one."""
    out = []
    p = _copy(index, work / "truncated-manifest")
    text = (p / "manifest.json").read_bytes()
    (p / "manifest.json").write_bytes(text[: len(text) // 2])
    out.append(("truncated manifest", p))

    p = _copy(index, work / "no-arrays")
    (p / "arrays.npz").unlink()
    out.append(("missing arrays.npz", p))

    p = _copy(index, work / "truncated-arrays")
    data = (p / "arrays.npz").read_bytes()
    (p / "arrays.npz").write_bytes(data[: len(data) // 3])
    out.append(("truncated arrays.npz", p))

    p = _copy(index, work / "corrupt-arrays")
    data = bytearray((p / "arrays.npz").read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = os.urandom(64)
    (p / "arrays.npz").write_bytes(bytes(data))
    out.append(("corrupt arrays.npz", p))

    p = _copy(index, work / "oversized-array")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<i4", "fortran_order": False, "shape": (10**12,)})
    _replace_array(p, "index_docs", header.getvalue() + b"\0" * 1024, [10**12])
    out.append(("array declaring 10^12 elements", p))

    p = _copy(index, work / "nan-array")
    buf = io.BytesIO()
    idf = np.full(_manifest(p)["arrays"]["index_idf"]["shape"], np.nan)
    np.lib.format.write_array(buf, idf.astype(_manifest(p)["arrays"]["index_idf"]["dtype"]))
    _replace_array(p, "index_idf", buf.getvalue(), list(idf.shape))
    out.append(("NaN idf", p))

    p = _copy(index, work / "future-format")
    manifest = _manifest(p)
    manifest["format_version"] = 99
    _write_manifest(p, manifest)
    out.append(("format version 99", p))

    p = _copy(index, work / "other-features")
    manifest = _manifest(p)
    manifest["feature_names"] = manifest["feature_names"][:-5]
    _write_manifest(p, manifest)
    out.append(("another feature set", p))

    p = _copy(index, work / "traversal")
    manifest = _manifest(p)
    manifest["arrays_file"] = "../../../../etc/passwd"
    _write_manifest(p, manifest)
    out.append(("arrays_file escaping the folder", p))

    out.append(("no such directory", work / "does-not-exist"))

    p = _copy(index, work / "fifo-arrays")  # last: a reader that blocks on it would hold up later reloads
    (p / "arrays.npz").unlink()
    os.mkfifo(p / "arrays.npz")
    out.append(("arrays.npz a FIFO", p))
    return out


def _loop_frames(motion: Motion, stream: str):
    return (motion.frame(stream, i) for i in itertools.count())


def test_reloads_under_load_keep_every_hop_and_refuse_broken_indexes(demo_index, demo_library, tmp_path, capsys):
    daemon = DaemonProcess(demo_index, tmp_path / "daemon").start()
    broken = broken_indexes(demo_index, tmp_path / "broken")
    ctx = zmq.Context()
    collector = Collector(ctx, daemon.endpoint("results"))
    collector.start()
    performers = {"walker": "walk_0", "waver": "wave_1"}
    senders = [PacedSender(ctx, daemon.endpoint("frames"), _loop_frames(Motion.from_bvh(demo_library / f"{clip}.bvh"),
                                                                        stream), rate=30.0, name=stream)
               for stream, clip in performers.items()]
    outcomes = []
    try:
        for s in senders:
            s.start()
        collector.wait_for(lambda: all(len(collector.ranks(s)) >= 5 for s in performers), 10.0, "rankings")
        before = daemon.ctl("status").result
        plan = [("the same index", demo_index)] + broken[:5] + [("the same index again", demo_index)] + broken[5:]
        for what, path in plan:
            reply = daemon.ctl("reload", timeout_ms=RELOAD_TIMEOUT_MS, path=str(path))
            status = daemon.ctl("status").result
            outcomes.append((what, path, reply, status))
        n_before_end = {s: len(collector.ranks(s)) for s in performers}
        collector.wait_for(lambda: all(len(collector.ranks(s)) >= n_before_end[s] + 10 for s in performers), 10.0,
                           "rankings after the last reload")
    finally:
        for s in senders:
            s.stop()
        collector.stop()
        alive = daemon.alive()
        daemon.stop()
        ctx.destroy(linger=0)

    assert alive
    lines = []
    for what, path, reply, status in outcomes:
        if path == demo_index:
            assert reply.ok, (what, reply.error)
            assert status["reload"]["ok"] is True
        else:
            assert not reply.ok, what
            assert str(path) in reply.error, (what, reply.error)
            assert status["reload"]["ok"] is False and status["reload"]["error"] == reply.error, what
            lines.append(f"  {what}: {reply.error.rpartition('keeps serving: ')[2][:150]}")
        assert status["index_path"] == before["index_path"] and status["n_clips"] == before["n_clips"], what
    for stream, clip in performers.items():
        ranks = collector.ranks(stream)
        assert not hop_gaps(ranks, HOP_S, 1 / 30), (stream, hop_gaps(ranks, HOP_S, 1 / 30)[:5])
        labels = [top_label(r) for r in ranks]
        label = clip.split("_")[0]
        assert labels.count(label) > len(labels) / 2, (stream, labels)
    with capsys.disabled():
        print(f"\n[faults/reload] {len(outcomes)} reloads under load, no hop missed; refusals:")
        print("\n".join(lines))
