"""VMC input against a sender nobody on this project wrote: the Rust crate ``vmc`` (crates.io).

A generated BVH clip is turned into per-frame Unity HumanBodyBones local transforms
(left-handed, Y-up, as a Unity performer sends them), written to a text file, and replayed
by ``tests/interop/vmc_sender`` (a small program on the crate's ``performer!`` socket and
message types) to the daemon's VMC port. The daemon must rank the clip's label first. The
same transforms fed in-process to :class:`VmcReceiver` must give back the BVH's own
forward-kinematics positions, which checks the handedness flip and the hierarchy.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from motionwords.clients import synth
from motionwords.protocol import vmc, wire
from motionwords.protocol.bvh import Motion, read_bvh
from motionwords.protocol.kinematics import forward_kinematics
from motionwords.protocol.messages import Rank

SENDER_DIR = Path(__file__).resolve().parents[1] / "interop" / "vmc_sender"
#: Kept between runs (and ignored by git), so only the first run compiles the crate.
TARGET_DIR = SENDER_DIR / "target"
_M = np.diag([-1.0, 1.0, 1.0])  # Unity's left-handed axes <-> right-handed, X mirrored


# -- BVH -> VMC local transforms --------------------------------------------------------

def _axis_rotation(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    k = 3 - i - j
    R[..., k, k] = 1.0
    R[..., i, i] = R[..., j, j] = c
    R[..., i, j], R[..., j, i] = -s, s
    return R


def _world_rotations(motion: Motion) -> np.ndarray:
    """G (n_frames, n_joints, 3, 3): BVH local rotations in channel order, composed down the tree."""
    sk = motion.skeleton
    n = motion.values.shape[0]
    G = np.zeros((n, sk.n_joints, 3, 3))
    column = 0
    for j, channels in enumerate(sk.channels):
        L = np.tile(np.eye(3), (n, 1, 1))
        for c, name in enumerate(channels):
            if name.endswith("rotation"):
                L = L @ _axis_rotation(name[0], motion.values[:, column + c])
        column += len(channels)
        G[:, j] = L if sk.parents[j] < 0 else G[:, sk.parents[j]] @ L
    return G


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method: largest diagonal term first)."""
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = (*v, (R[k, j] - R[j, k]) / s)
    return tuple(float(x) for x in q)


def bvh_to_vmc(motion: Motion, bone_of: dict[str, str]) -> list[tuple[float, list[tuple[str, tuple, tuple]]]]:
    """Per frame: (t, [(bone, local position, local quaternion)]) in Unity's axes and units (m).

    ``bone_of`` maps BVH joint names to HumanBodyBones; a bone's local transform is taken
    relative to its nearest mapped ancestor, so BVH joints without a bone are absorbed.
    """
    sk = motion.skeleton
    p = forward_kinematics(motion).astype(np.float64) / 100.0  # synth writes centimetres
    G = _world_rotations(motion)
    mapped = [j for j, name in enumerate(sk.names) if name in bone_of]
    anchor = {}
    for j in mapped:
        a = sk.parents[j]
        while a >= 0 and sk.names[a] not in bone_of:
            a = sk.parents[a]
        anchor[j] = a
    frames = []
    for f in range(p.shape[0]):
        bones = []
        for j in mapped:
            a = anchor[j]
            Ga, pa = (np.eye(3), np.zeros(3)) if a < 0 else (G[f, a], p[f, a])
            t_local = Ga.T @ (p[f, j] - pa)
            R_local = Ga.T @ G[f, j]
            bones.append((bone_of[sk.names[j]], tuple(_M @ t_local), _quaternion(_M @ R_local @ _M)))
        frames.append((f * motion.frame_time_s, bones))
    return frames


def write_frames_file(path: Path, frames) -> Path:
    lines = ["# t, then the root and every bone's local transform: px py pz qx qy qz qw (Unity axes)"]
    for t, bones in frames:
        lines.append(f"frame {t:.6f}")
        lines.append("root 0 0 0 0 0 0 1")
        lines.extend(f"bone {name} " + " ".join(f"{v:.7g}" for v in (*pos, *q)) for name, pos, q in bones)
    path.write_text("\n".join(lines) + "\n")
    return path


def _message(address: str, *args):
    builder = OscMessageBuilder(address=address)
    for a in args:
        builder.add_arg(a, "s" if isinstance(a, str) else "f")
    return builder.build()


def vmc_datagrams(frames, bundled: bool) -> list[bytes]:
    """What a performer sends: per frame one bundle, or single messages ending with /VMC/Ext/T."""
    out = []
    for t, bones in frames:
        messages = [_message(vmc.ADDR_ROOT, "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)]
        messages += [_message(vmc.ADDR_BONE, name, *pos, *q) for name, pos, q in bones]
        messages.append(_message(vmc.ADDR_TIME, t))
        if bundled:
            builder = OscBundleBuilder(IMMEDIATELY)
            for m in messages:
                builder.add_content(m)
            out.append(builder.build().dgram)
        else:
            out.extend(m.dgram for m in messages)
    return out


HELD_OUT = synth.ClipSpec("kick", speed=0.95, size=1.05, style=1.1, heading_deg=60.0, seed=91)


@pytest.fixture(scope="module")
def held_out_motion(tmp_path_factory) -> Motion:
    """A generated clip not in the demo library, written as BVH and read back."""
    out = tmp_path_factory.mktemp("vmc_bvh")
    synth.write_library(out, [HELD_OUT])
    (path,) = sorted(out.glob("*.bvh"))
    return read_bvh(path)


BONE_OF = {name: name for name in synth.JOINT_NAMES}  # the demo rig already uses HumanBodyBones names


@pytest.mark.parametrize("bundled", [True, False], ids=["bundle", "plain"])
def test_vmc_transforms_come_back_as_the_bvh_positions(held_out_motion, bundled):
    frames = bvh_to_vmc(held_out_motion, BONE_OF)[:20]
    receiver = vmc.VmcReceiver()
    out = []
    for d in vmc_datagrams(frames, bundled):
        out += receiver.feed(d, ("127.0.0.1", 9), 0.0)
    assert len(out) == len(frames)
    expected = forward_kinematics(held_out_motion)[:20] / 100.0
    order = [synth.JOINT_NAMES.index(name) for name in out[0].joints]
    assert sorted(order) == list(range(len(synth.JOINT_NAMES)))
    got = np.stack([f.positions for f in out])
    assert np.abs(got - expected[:, order]).max() < 1e-4
    assert [f.t for f in out] == pytest.approx([t for t, _ in frames], abs=1e-5)
    assert [f.seq for f in out] == list(range(len(frames)))


# -- the third-party sender --------------------------------------------------------------

@pytest.fixture(scope="session")
def vmc_sender() -> Path:
    """tests/interop/vmc_sender built with cargo (skipped with a reason when cargo is absent)."""
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.skip("cargo not found on PATH: the VMC interop test builds the Rust `vmc` crate sender")
    started = time.monotonic()
    result = subprocess.run([cargo, "build", "--quiet", "--locked", "--target-dir", str(TARGET_DIR)],
                            cwd=SENDER_DIR, capture_output=True, text=True, timeout=900,
                            env={**os.environ, "CARGO_TERM_COLOR": "never"})
    assert result.returncode == 0, f"cargo build of {SENDER_DIR} failed:\n{result.stderr[-3000:]}"
    print(f"vmc_sender built in {time.monotonic() - started:.1f} s")
    return TARGET_DIR / "debug" / "vmc_sender"


@pytest.mark.integration
@pytest.mark.parametrize("plain", [False, True], ids=["bundle", "plain"])
def test_rust_vmc_performer_is_recognised(daemon_factory, vmc_sender, held_out_motion, tmp_path, plain):
    daemon = daemon_factory(**{"vmc.enabled": True, "vmc.listen": "127.0.0.1:0", "vmc.stream_id": "performer"})
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    frames = bvh_to_vmc(held_out_motion, BONE_OF)
    frames_file = write_frames_file(tmp_path / "frames.txt", frames)
    try:
        cmd = [str(vmc_sender), str(frames_file), daemon.service.endpoints["vmc"], "--interval-ms", "2"]
        result = subprocess.run(cmd + (["--plain"] if plain else []), capture_output=True, text=True, timeout=60)
        assert result.returncode == 0, result.stderr
        assert f"sent {len(frames)} frames" in result.stdout
        ranks: list[Rank] = []
        deadline = time.monotonic() + 10.0
        # Rankings of the stream up to (near) its last frame; UDP may lose a few on the way.
        while time.monotonic() < deadline and not any(r.t >= frames[-1][0] - 0.5 for r in ranks):
            if sub.poll(200):
                msg = wire.decode(sub.recv_multipart())
                if isinstance(msg, Rank) and msg.stream == "performer":
                    ranks.append(msg)
        assert ranks, "no rankings for the VMC stream"
        labels = Counter(r.results[0].label for r in ranks if r.results)
        assert labels.most_common(1)[0][0] == HELD_OUT.action, labels
        status = daemon.request("status").result
        assert status["frames_in"] >= len(frames) // 2
        assert all(status["drops"][reason] == 0 for reason in vmc.REASONS), status["drops"]
        streams = daemon.request("list_streams").result
        assert any(s["stream"] == "performer" for s in streams)
    finally:
        sub.close(linger=0)


@pytest.mark.integration
def test_vmc_is_off_by_default_and_python_vmc_datagrams_make_a_stream(daemon_factory, held_out_motion):
    assert "vmc" not in daemon_factory().service.endpoints
    daemon = daemon_factory(**{"vmc.enabled": True, "vmc.listen": "127.0.0.1:0"})
    host, port = daemon.service.endpoints["vmc"].rsplit(":", 1)
    sub = daemon.subscriber(wire.RANK_TOPIC_PREFIX)
    frames = bvh_to_vmc(held_out_motion, BONE_OF)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        sender.bind(("127.0.0.1", 0))
        stream = "vmc-{}:{}".format(*sender.getsockname())
        try:
            for datagram in vmc_datagrams(frames, bundled=True):
                sender.sendto(datagram, (host, int(port)))
                time.sleep(0.001)  # pacing under the UDP receive buffer, not synchronisation
            sender.sendto(b"#bundle\x00not a bundle", (host, int(port)))
            ranks = []
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not any(r.t >= frames[-1][0] - 0.5 for r in ranks):
                if sub.poll(200):
                    msg = wire.decode(sub.recv_multipart())
                    if isinstance(msg, Rank) and msg.stream == stream:
                        ranks.append(msg)
            labels = Counter(r.results[0].label for r in ranks if r.results)
            assert labels and labels.most_common(1)[0][0] == HELD_OUT.action, labels
            deadline = time.monotonic() + 5.0
            while daemon.request("status").result["drops"]["osc_parse"] != 1:
                assert time.monotonic() < deadline, "the broken VMC datagram was not counted"
        finally:
            sub.close(linger=0)
