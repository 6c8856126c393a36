"""Embedded demo library: procedural motion clips on motionwords' own humanoid rig.

A ~170 cm humanoid with Unity humanoid joint names (Y-up, centimetres, forward +Z,
left +X, T-pose rest) performs eight actions that use the limbs differently: walk,
run, jump, wave, squat, kick, punch and bow. Every channel is a continuous function
of time (no per-frame randomness), so a clip at 120 Hz is the 30 Hz clip sampled
more densely, and the same :class:`ClipSpec` always gives the same values. Poses are
set as anatomical angles per frame (hip flexion, knee flexion, arm elevation...; each
action's curves live in :mod:`motionwords.clients.synth_actions`, the rig's joint table and
rotations in :mod:`motionwords.clients.synth_rig`) and written straight
as ZXY Euler channels; the body is lifted so its lowest foot point touches the floor,
optionally mirrored (left-handed performer), turned to the heading and written as BVH
through :mod:`motionwords.protocol.bvh`. This module makes data for ``motionwords demo``
and for tests; it knows nothing of features, vocabularies or the daemon, and reading BVH
back lives in the protocol.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import math
import numbers
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from motionwords.clients import command
from motionwords.clients.synth_actions import POSE_FUNCTIONS
from motionwords.clients.synth_rig import (
    HEEL,
    JOINT_INDEX,
    JOINT_NAMES,
    MIRROR,
    MIRROR_R,
    MIRROR_ZXY,
    TOE_TIP,
    euler_zxy,
    fk,
    rot,
    scaled_skeleton,
    zxy_matrices,
)
from motionwords.protocol.bvh import Motion, Skeleton, format_bvh, write_bvh
from motionwords.protocol.errors import ConfigError, MotionwordsError

__all__ = ["ACTIONS", "ClipSpec", "skeleton", "generate", "library_specs", "query_specs",
           "write_library", "add_arguments", "run", "main"]

log = logging.getLogger(__name__)

ACTIONS: tuple[str, ...] = ("walk", "run", "jump", "wave", "squat", "kick", "punch", "bow")

#: Cycles per second of each action at ``speed=1`` (walk: one cycle = two steps).
BASE_HZ: dict[str, float] = {"walk": 0.9, "run": 1.35, "jump": 0.6, "wave": 1.6,
                             "squat": 0.4, "kick": 0.5, "punch": 0.8, "bow": 0.33}

LABEL_COLUMNS = ("file", "label", "speed", "size", "style", "heading_deg", "frames", "fps")

@dataclass(frozen=True, slots=True)
class ClipSpec:
    """What to generate: one action performed by one synthetic person.

    Parameters
    ----------
    action : str
        One of :data:`ACTIONS`; the clip's label.
    speed : float
        Cycle frequency factor (> 0); locomotion also travels proportionally faster.
    size : float
        Body scale (> 0): multiplies every offset and the root translation.
    style : float
        Amplitude factor (> 0): how far limbs swing, bend and reach.
    heading_deg : float
        Root yaw about +Y; 0 faces (and walks) along +Z, 90 along +X.
    duration_s, rate_hz : float
        Clip length and sampling rate; ``round(duration_s * rate_hz)`` frames.
    seed : int
        Chooses the cycle's start phase and the small smooth noise (>= 0).
    start_x_cm, start_z_cm : float
        Floor position of the root at rest.
    left_handed : bool
        Mirror the performance: wave, punch first and kick with the other side.
    """

    action: str
    speed: float = 1.0
    size: float = 1.0
    style: float = 1.0
    heading_deg: float = 0.0
    duration_s: float = 4.0
    rate_hz: float = 30.0
    seed: int = 0
    start_x_cm: float = 0.0
    start_z_cm: float = 0.0
    left_handed: bool = False

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ConfigError(f"unknown action {self.action!r}; expected one of {ACTIONS}", key="action")
        for name in ("speed", "size", "style", "duration_s", "rate_hz"):
            if not (_is_finite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"must be a finite number > 0, got {getattr(self, name)!r}", key=name)
        for name in ("heading_deg", "start_x_cm", "start_z_cm"):
            if not _is_finite(getattr(self, name)):
                raise ConfigError(f"must be a finite number, got {getattr(self, name)!r}", key=name)
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise ConfigError(f"must be an int >= 0, got {self.seed!r}", key="seed")
        if round(self.duration_s * self.rate_hz) < 1:
            raise ConfigError(f"{self.duration_s} s at {self.rate_hz} Hz is less than one frame",
                              key="duration_s")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


def _is_finite(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def skeleton(size: float = 1.0) -> Skeleton:
    """Return the demo rig scaled by ``size`` (1.0: a 169 cm adult in T-pose, centimetres).

    21 joints; the root ``Hips`` has 6 channels, every other joint 3 (Z X Y rotation);
    End Sites on the head, hands and toes. Joint order is BVH file order.
    """
    if not (_is_finite(size) and size > 0):
        raise ConfigError(f"must be a finite number > 0, got {size!r}", key="size")
    return scaled_skeleton(float(size))


def _joint_angles(p: dict, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Body-frame root rotation ``(n, 3, 3)`` and every joint's ZXY angles ``(n, 21, 3)``.

    Hinges and small axial turns are written straight as (Z, X, Y) channels, so a knee
    bent past 90 deg stays one continuous X curve. Only the upper arms and legs are
    composed from two rotations and decomposed; their caps keep ``|X| < 85`` deg there.
    """
    def g(key, default=0.0):
        return np.broadcast_to(np.asarray(p.get(key, default), dtype=np.float64), (n,))

    E = np.zeros((n, len(JOINT_NAMES), 3))

    def put(name, z=0.0, x=0.0, y=0.0):
        E[:, JOINT_INDEX[name]] = np.stack(np.broadcast_arrays(z, x, y, np.zeros(n))[:3], axis=-1)

    root = rot("y", g("root_yaw")) @ rot("x", g("root_pitch")) @ rot("z", g("root_roll"))
    for seg, name in (("spine", "Spine"), ("chest", "Chest")):
        put(name, z=g(seg + "_bend"), x=g(seg + "_flex"), y=g(seg + "_twist"))
    for seg, name in (("neck", "Neck"), ("head", "Head")):
        put(name, x=g(seg + "_flex"), y=g(seg + "_turn"))
    for s, side, sig in (("l_", "Left", 1.0), ("r_", "Right", -1.0)):
        # Left-side conventions; sig flips the Y and Z angles, i.e. conjugates by M.
        put(side + "Shoulder", z=sig * g(s + "clav"))
        E[:, JOINT_INDEX[side + "UpperArm"]] = euler_zxy(
            rot("x", -g(s + "arm_flex")) @ rot("z", -sig * g(s + "arm_lower", 78.0)))
        put(side + "LowerArm", z=sig * g(s + "elbow_up"), y=-sig * g(s + "elbow_fwd", 8.0))
        put(side + "Hand", z=sig * g(s + "hand_up"))
        hip, knee = g(s + "hip_flex"), g(s + "knee", 3.0)
        E[:, JOINT_INDEX[side + "UpperLeg"]] = euler_zxy(
            rot("x", -hip) @ rot("z", sig * g(s + "hip_abd", 2.0)))
        put(side + "LowerLeg", x=knee)
        # The ankle keeps the sole parallel to the floor (pelvis pitch included) plus
        # any deliberate push-off or pointing of the foot.
        put(side + "Foot", x=-(knee - hip + g("root_pitch") + g(s + "ankle_extra")))
        put(side + "Toes", x=-g(s + "toe"))
    return root, E


def _smooth_noise(rng: np.random.Generator, t: NDArray, shape: tuple[int, ...], amp: float):
    """Sum of three seeded sinusoids (0.15-1.2 Hz) per element: ``(n,) + shape``."""
    freq = rng.uniform(0.15, 1.2, size=(3,) + shape)
    phase = rng.uniform(0, 2 * np.pi, size=(3,) + shape)
    gain = rng.uniform(0.5, 1.0, size=(3,) + shape) * amp / math.sqrt(3)
    arg = 2 * np.pi * freq[None] * t.reshape((-1,) + (1,) * (len(shape) + 1)) + phase[None]
    return (gain[None] * np.sin(arg)).sum(axis=1)


def generate(spec: ClipSpec) -> Motion:
    """Generate one clip; pure and deterministic given ``spec``.

    Returns
    -------
    Motion
        ``values`` float64 ``(spec.n_frames, 66)``: root position in cm then ZXY
        rotations in degrees, unwrapped over time; ``frame_time_s = 1 / rate_hz``.

    Examples
    --------
    >>> generate(ClipSpec("walk")).values.shape
    (120, 66)
    """
    if not isinstance(spec, ClipSpec):
        raise ConfigError(f"expected a ClipSpec, got {type(spec).__name__}", key="spec")
    return _generate(spec)


def _generate(spec: ClipSpec) -> Motion:
    n = spec.n_frames
    # i / rate is correctly rounded, so frame 4k at 120 Hz has exactly the time of frame k at 30 Hz.
    t = np.arange(n, dtype=np.float64) / float(spec.rate_hz)
    rng = np.random.default_rng([int(spec.seed), ACTIONS.index(spec.action)])
    f = BASE_HZ[spec.action] * spec.speed
    u = f * t + rng.random()
    p, plant = POSE_FUNCTIONS[spec.action](t, u, f, float(spec.style))
    root_rot, E = _joint_angles(p, n)
    n_joints = len(JOINT_NAMES)
    # Noise goes on the channels themselves (and on the root as a matrix): small smooth
    # wobbles, the same function of time at any rate.
    noise = _smooth_noise(rng, t, (n_joints, 3), amp=1.2)
    E = np.unwrap(E, period=360.0, axis=0) + noise
    R = zxy_matrices(E)
    R[:, 0] = root_rot @ R[:, 0]

    size = float(spec.size)
    sk = scaled_skeleton(size)
    root = _root_path(R, sk, size, p, plant)
    root[:, [0, 2]] += size * _smooth_noise(rng, t, (2,), amp=0.8)

    root_rot = R[:, 0]
    if spec.left_handed:
        # Mirror the finished body-frame pose: exact, noise included, and the floor
        # contact and planted feet carry over because they are mirror-symmetric.
        E = E[:, MIRROR] * MIRROR_ZXY
        root_rot = root_rot * MIRROR_R
        root[:, 0] = -root[:, 0]
    heading = rot("y", np.full(n, float(spec.heading_deg)))
    R0 = heading @ root_rot
    world = np.einsum("nab,nb->na", heading, root) + [spec.start_x_cm, 0.0, spec.start_z_cm]
    E[:, 0] = np.unwrap(euler_zxy(R0), period=360.0, axis=0)
    # Rounded to the 6 decimals BVH text keeps, so the file reads back to these values.
    values = np.round(np.concatenate([world, E.reshape(n, -1)], axis=1), 6)
    return Motion(skeleton=sk, frame_time_s=1.0 / float(spec.rate_hz), values=values)


def _root_path(R, sk: Skeleton, size: float, p: dict, plant: str | None) -> NDArray[np.float64]:
    """Body-frame root position ``(n, 3)`` in cm: lowest foot point on the floor, plus travel.

    Floor contacts are each foot's heel point, toe joint and toe tip. Locomotion
    (``plant`` None) moves the root by the action's travel and sway; otherwise the
    planted ankle(s) stay at their rest floor position and the hips move instead.
    """
    G, P = fk(R, sk.offsets)
    n = R.shape[0]
    contacts = []
    for side in ("Left", "Right"):
        foot, toes = JOINT_INDEX[side + "Foot"], JOINT_INDEX[side + "Toes"]
        contacts += [P[:, foot] + G[:, foot] @ (HEEL * size), P[:, toes],
                     P[:, toes] + G[:, toes] @ (TOE_TIP * size)]
    root = np.zeros((n, 3))
    root[:, 1] = -np.min(np.stack(contacts)[..., 1], axis=0) + size * np.broadcast_to(p.get("lift", 0.0), (n,))
    if plant is None:
        root[:, 0] = size * np.broadcast_to(p.get("sway", 0.0), (n,))
        root[:, 2] = size * np.broadcast_to(p.get("travel", 0.0), (n,))
        return root
    sides = {"left": ("Left",), "right": ("Right",), "both": ("Left", "Right")}[plant]
    for side in sides:
        ankle = JOINT_INDEX[side + "Foot"]
        rest = (sk.offsets[JOINT_INDEX[side + "UpperLeg"]] + sk.offsets[JOINT_INDEX[side + "LowerLeg"]]
                + sk.offsets[ankle])
        root[:, [0, 2]] += (rest[[0, 2]] - P[:, ankle][:, [0, 2]]) / len(sides)
    return root


def library_specs(n_variations: int = 4, seed: int = 0) -> list[ClipSpec]:
    """The labelled demo library: every action x ``n_variations`` people.

    Speed is drawn from U(0.8, 1.25), size U(0.85, 1.15), style U(0.75, 1.25),
    heading U(-180, 180) deg and start position U(-150, 150) cm, all from
    ``np.random.default_rng(seed)`` and rounded (3 decimals, 0.1 deg/cm) so that
    ``labels.csv`` states them exactly. Odd variations are left-handed.
    """
    if not isinstance(n_variations, int) or isinstance(n_variations, bool) or n_variations < 1:
        raise ConfigError(f"must be an int >= 1, got {n_variations!r}", key="n_variations")
    rng = np.random.default_rng(seed)
    return [_draw(rng, action, i % 2 == 1, 4.0, 0) for action in ACTIONS for i in range(n_variations)]


def query_specs(seed: int = 1) -> list[ClipSpec]:
    """One clip per action that is not in any library: other noise seeds and 2.5-6 s long.

    Noise seeds are >= 2**31 while :func:`library_specs` draws them below 2**31.
    """
    rng = np.random.default_rng([seed, 99])
    return [_draw(rng, action, bool(rng.random() < 0.5), float(rng.uniform(5, 12)) / 2, 2**31)
            for action in ACTIONS]


def _draw(rng, action, left_handed, duration_s, seed_base):
    return ClipSpec(action, speed=round(float(rng.uniform(0.8, 1.25)), 3),
                    size=round(float(rng.uniform(0.85, 1.15)), 3),
                    style=round(float(rng.uniform(0.75, 1.25)), 3),
                    heading_deg=round(float(rng.uniform(-180, 180)), 1),
                    start_x_cm=round(float(rng.uniform(-150, 150)), 1),
                    start_z_cm=round(float(rng.uniform(-150, 150)), 1),
                    duration_s=round(duration_s, 1), seed=seed_base + int(rng.integers(0, 2**31)),
                    left_handed=left_handed)


def write_library(out_dir: str | os.PathLike[str], specs: Sequence[ClipSpec], *,
                  overwrite: bool = False) -> list[Path]:
    """Write ``<action>_<i>.bvh`` for every spec plus ``labels.csv``; return the BVH paths.

    ``i`` counts clips of the same action from 0 in ``specs`` order. ``labels.csv``
    has the columns ``file,label,speed,size,style,heading_deg,frames,fps``. Files that
    already hold exactly the content being written are left alone (idempotent).

    Raises
    ------
    MotionwordsError
        A file exists with other content and ``overwrite`` is false.
    ConfigError
        ``specs`` holds something that is not a :class:`ClipSpec`.
    """
    for k, spec in enumerate(specs):
        if not isinstance(spec, ClipSpec):
            raise ConfigError(f"specs[{k}] is a {type(spec).__name__}, not a ClipSpec", key="specs")
    out = Path(out_dir)
    counts: dict[str, int] = {}
    files: dict[Path, str] = {}
    motions: dict[Path, Motion] = {}
    rows: list[tuple[str, ...]] = [LABEL_COLUMNS]
    for spec in specs:
        i = counts[spec.action] = counts.get(spec.action, -1) + 1
        path = out / f"{spec.action}_{i}.bvh"
        motion = motions[path] = _generate(spec)
        files[path] = format_bvh(motion)
        rows.append((path.name, spec.action, *(repr(float(v)) for v in (
            spec.speed, spec.size, spec.style, spec.heading_deg)), str(motion.n_frames), repr(float(spec.rate_hz))))
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    paths = list(files)
    files[out / "labels.csv"] = buf.getvalue()
    # Every existing file is checked before anything is written, so a refusal
    # leaves the folder as it was.
    todo = {path: text for path, text in files.items() if _needs_write(path, text, overwrite)}
    out.mkdir(parents=True, exist_ok=True)
    for path, text in todo.items():
        if path in motions:
            write_bvh(path, motions[path])
        else:  # labels.csv, atomically like write_bvh
            tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
            tmp.write_text(text, encoding="ascii", newline="\n")
            os.replace(tmp, path)
    log.info("demo library: %d clips in %s (%d files written)", len(paths), out, len(todo))
    return paths


def _needs_write(path: Path, text: str, overwrite: bool) -> bool:
    if overwrite or not path.exists():
        return True
    if path.read_bytes() == text.encode("ascii"):
        return False
    raise MotionwordsError(f"{path} exists with other content than the file being written; "
                           "pass overwrite=True (--overwrite) to replace it")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``python -m motionwords.clients.synth``."""
    parser.add_argument("out_dir", type=Path, help="folder for <action>_<i>.bvh and labels.csv")
    parser.add_argument("--variations", type=int, default=4, help="people per action (default 4)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the drawn parameters")
    parser.add_argument("--queries", action="store_true", help="write query_specs(seed) instead")
    parser.add_argument("--overwrite", action="store_true", help="replace files with other content")


def run(args: argparse.Namespace) -> int:
    """Write the clips; 0, or raise (a bad setting: exit 2; a file in the way or a refused write: 1)."""
    specs = query_specs(args.seed) if args.queries else library_specs(args.variations, args.seed)
    write_library(args.out_dir, specs, overwrite=args.overwrite)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Write the demo library (or the query clips) to a folder; exit 0, 1 or 2."""
    return command.run_main("python -m motionwords.clients.synth", add_arguments, run, argv,
                            "Write motionwords' synthetic demo library.")


if __name__ == "__main__":
    sys.exit(main())
