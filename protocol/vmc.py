"""VMC (Virtual Motion Capture protocol) input: OSC bone transforms -> world-space Frames.

A VMC performer sends, per frame, the avatar's root (``/VMC/Ext/Root/Pos``), every Unity
``HumanBodyBones`` bone's *local* transform (``/VMC/Ext/Bone/Pos``: position relative to
its parent bone and a rotation quaternion) and a clock (``/VMC/Ext/T``), usually as one OSC
bundle. :class:`VmcReceiver` keeps the last transform of each bone per sender, decides when
a frame is complete (the end of a bundle; or, for senders that do not bundle, a
``/VMC/Ext/T`` or a repeated ``Hips``), and turns it into a
:class:`~motionwords.protocol.messages.Frame` of world joint positions by forward
kinematics over the humanoid hierarchy, after converting Unity's left-handed Y-up axes to
the project's right-handed Y-up ones. Joint names stay Unity's, which ``rigs.py``'s
``unity_humanoid`` scheme maps. Sockets are the caller's business; OSC framing is read by
the bounded walker of :mod:`motionwords.protocol.osc_codec`; the humanoid hierarchy, the
axis conversion and the kinematics are :mod:`motionwords.protocol.vmc_humanoid`'s. The VMC
addresses live here, not in ``osc.py``: they are another protocol's, read by this module alone.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits
from motionwords.protocol.messages import Frame
from motionwords.protocol.osc_codec import is_bundle, message_address, parse_message, split_datagram
from motionwords.protocol.vmc_humanoid import (
    BONE_INDEX,
    BONE_PARENTS,
    BONES,
    HIPS,
    quaternion_matrices,
    unity_to_right_handed,
    world_positions,
)

__all__ = [
    "VMC_PORT",
    "ADDR_ROOT",
    "ADDR_BONE",
    "ADDR_TIME",
    "BONE_PARENTS",
    "BONES",
    "REASONS",
    "VmcReceiver",
    "unity_to_right_handed",
    "quaternion_matrices",
]

#: The port VMC receivers ("marionettes") listen on by convention.
VMC_PORT = 39539
#: name s ("root"), p x y z f, q x y z w f [, scale x y z, offset x y z] (VMC 2.1 MR).
ADDR_ROOT = "/VMC/Ext/Root/Pos"
#: bone s (HumanBodyBones name), local p x y z f, local q x y z w f.
ADDR_BONE = "/VMC/Ext/Bone/Pos"
#: time f: the performer's clock, seconds.
ADDR_TIME = "/VMC/Ext/T"


#: Every ``reason`` :meth:`VmcReceiver.feed` can raise with.
REASONS = (
    "too_large",         # LimitExceeded: datagram > max_message_bytes
    "osc_parse",         # DecodeError: not OSC, bad bundle framing, bad UTF-8
    "osc_args",          # DecodeError: a VMC message with a type tag outside ifhds
    "vmc_args",          # DecodeError: a VMC transform or time with the wrong arguments
    "non_finite",        # InvalidFrame: NaN/inf in a transform or time, or a zero quaternion
    "vmc_incomplete",    # InvalidFrame: a frame is due but Hips was never sent
    "too_many_streams",  # LimitExceeded: a new sender beyond max_senders (the least recent is dropped)
)

_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(slots=True)
class _Sender:
    """One performer's state: the last transform of every bone, in right-handed axes."""

    stream: str
    first_received_s: float
    last_active: int = 0
    seq: int = 0
    t: float | None = None  # last /VMC/Ext/T
    root_p: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    root_q: NDArray[np.float64] = field(default_factory=lambda: _IDENTITY_Q.copy())
    local_p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((len(BONES), 3)))
    local_q: NDArray[np.float64] = field(default_factory=lambda: np.tile(_IDENTITY_Q, (len(BONES), 1)))
    present: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(len(BONES), dtype=bool))
    pending: bool = False  # transforms received since the last frame
    pending_hips: bool = False  # Hips among them (plain form: a second Hips closes the frame)


@dataclass(frozen=True, slots=True)
class _Transforms:
    """The transforms of one datagram, in arrival order: bone indices (-1 = root) and their
    right-handed positions and unit quaternions, one numpy conversion for all of them."""

    bones: list[int]
    p: NDArray[np.float64]  # (n, 3)
    q: NDArray[np.float64]  # (n, 4)


class VmcReceiver:
    """Turns VMC datagrams, per sender, into Frames of world joint positions (metres, Y-up).

    Frame boundaries: a bundle holding any transform gives one frame (every transform in
    it applied, then the frame emitted). A datagram that is a single message (senders that
    do not bundle) updates the sender's state; the frame is emitted when ``/VMC/Ext/T``
    arrives after transforms, or when ``Hips`` arrives again (the frame so far is emitted
    first). A frame's ``t`` is the sender's last ``/VMC/Ext/T`` when it has sent one, else
    the receipt time relative to its first datagram; its ``seq`` counts the sender's frames.
    Bones keep their last transform between frames; joints are the bones sent so far, in
    :data:`BONES` order, with Unity's names. VMC messages this input does not use (blend
    shapes, devices, state...) and unknown bone names are skipped and counted in
    :attr:`counts` (``ignored_messages``, ``unknown_bones``).

    Parameters
    ----------
    limits : Limits
        ``max_message_bytes`` per datagram and ``max_stream_id_len``.
    stream_id : str, optional
        Stream id of every sender's frames; ``""`` (default) names each sender's stream
        ``vmc-<host>:<port>`` from its address. A fixed id suits one performer.
    max_senders : int
        Senders whose state is kept; a new one beyond it drops the least recently active
        (``too_many_streams``, raised on the new sender's first datagram, which is dropped).
    """

    def __init__(self, limits: Limits = DEFAULT_LIMITS, stream_id: str = "", max_senders: int = 16) -> None:
        if isinstance(max_senders, bool) or not isinstance(max_senders, int) or max_senders < 1:
            raise ValueError(f"max_senders must be an int >= 1, got {max_senders!r}")
        self.limits = limits
        self.stream_id = stream_id
        self.max_senders = max_senders
        self.counts: Counter[str] = Counter(ignored_messages=0, unknown_bones=0, frames=0)
        self._senders: dict[Hashable, _Sender] = {}
        self._clock = 0

    @property
    def n_senders(self) -> int:
        """Senders whose state is kept."""
        return len(self._senders)

    def feed(self, datagram: bytes, source: Hashable = None, received_s: float = 0.0) -> list[Frame]:
        """Read one UDP datagram; return the frames it completes (zero or one).

        Parameters
        ----------
        datagram : bytes-like
        source : hashable
            The sender, e.g. ``(host, port)`` from ``recvfrom``; keys its state and names
            its stream.
        received_s : float
            Receipt time (any monotonic clock, seconds); the frame time of senders that
            never send ``/VMC/Ext/T``.

        Raises
        ------
        ProtocolError
            With ``reason`` in :data:`REASONS`, nothing else whatever the bytes. A datagram
            that does not parse changes no state; one that completes a frame without
            ``Hips`` (``vmc_incomplete``) keeps its transforms.
        """
        bones, rows, times = self._read(split_datagram(datagram, self.limits))
        if not bones and not times:
            return []
        transforms = _transforms(bones, rows)
        sender = self._sender(source, received_s)
        if is_bundle(datagram):
            self._apply(sender, transforms)
            if times:
                sender.t = times[-1]
            return [self._emit(sender, received_s)] if sender.pending else []
        # A single message: at most one transform or one time.
        frames = []
        if bones:
            if bones[0] == HIPS and sender.pending_hips:
                frames.append(self._emit(sender, received_s))
            self._apply(sender, transforms)
        else:
            sender.t = times[0]
            if sender.pending:
                frames.append(self._emit(sender, received_s))
        return frames

    # -- parsing (types here; values, as one array, in _transforms) -------------------
    def _read(self, elements: list[bytes]) -> tuple[list[int], list[list[Any]], list[float]]:
        """The transforms (bone index, -1 for the root; p and q args) and times of one datagram."""
        bones: list[int] = []
        rows: list[list[Any]] = []
        times: list[float] = []
        for element in elements:
            address = message_address(element)
            if address == ADDR_BONE:
                args = parse_message(element)[1]
                bone = self._bone(args)
                if bone is not None:
                    bones.append(bone)
                    rows.append(args[1:])
            elif address == ADDR_ROOT:
                args = parse_message(element)[1]
                self._root(args)
                bones.append(-1)
                rows.append(args[1:8])
            elif address == ADDR_TIME:
                times.append(self._time(parse_message(element)[1]))
            else:
                self.counts["ignored_messages"] += 1
        return bones, rows, times

    @staticmethod
    def _check_numbers(address: str, args: list[Any], first: int, n: int) -> None:
        values = args[first:first + n]
        if len(values) != n or not all(type(v) is float or type(v) is int for v in values):
            raise DecodeError(f"{address} takes {'a name s then ' if first else ''}{n} numbers, got "
                              f"{args!r:.100}", reason="vmc_args")

    def _bone(self, args: list[Any]) -> int | None:
        """The bone index of a Bone/Pos message, None for a name that is no HumanBodyBones."""
        if len(args) != 8 or type(args[0]) is not str:
            raise DecodeError(f"{ADDR_BONE} takes (bone s, px py pz, qx qy qz qw), got {args!r:.100}",
                              reason="vmc_args")
        self._check_numbers(ADDR_BONE, args, 1, 7)
        bone = BONE_INDEX.get(args[0].lower())
        if bone is None:
            self.counts["unknown_bones"] += 1
        return bone

    def _root(self, args: list[Any]) -> None:
        # 8 arguments, or 14 with VMC 2.1's scale and offset (not used: positions are the sender's).
        if len(args) not in (8, 14) or type(args[0]) is not str:
            raise DecodeError(f"{ADDR_ROOT} takes (name s, px py pz, qx qy qz qw [, scale xyz, offset xyz]), "
                              f"got {args!r:.100}", reason="vmc_args")
        self._check_numbers(ADDR_ROOT, args, 1, len(args) - 1)
        if not all(math.isfinite(v) for v in args[8:]):
            raise InvalidFrame(f"{ADDR_ROOT} scale or offset holds NaN or infinity: {args!r:.100}",
                               reason="non_finite")

    def _time(self, args: list[Any]) -> float:
        if not args:
            raise DecodeError(f"{ADDR_TIME} takes (time f), got no arguments", reason="vmc_args")
        self._check_numbers(ADDR_TIME, args[:1], 0, 1)
        t = float(args[0])
        if not math.isfinite(t):
            raise InvalidFrame(f"{ADDR_TIME} is {t}", reason="non_finite")
        return t

    # -- state ----------------------------------------------------------------------
    def _sender(self, source: Hashable, received_s: float) -> _Sender:
        self._clock += 1
        sender = self._senders.get(source)
        if sender is not None:
            sender.last_active = self._clock
            return sender
        stream = self.stream_id or _stream_name(source)
        if len(stream) > self.limits.max_stream_id_len:
            stream = stream[: self.limits.max_stream_id_len]
        sender = _Sender(stream=stream, first_received_s=received_s, last_active=self._clock)
        evicted = None
        if len(self._senders) >= self.max_senders:
            evicted = min(self._senders, key=lambda s: self._senders[s].last_active)
            del self._senders[evicted]
        self._senders[source] = sender
        if evicted is not None:
            raise LimitExceeded(f"VMC sender {source!r:.60} is one more than max_senders={self.max_senders}; "
                                f"dropped the least recently active, {evicted!r:.60}, and this datagram",
                                reason="too_many_streams")
        return sender

    @staticmethod
    def _apply(sender: _Sender, tr: _Transforms) -> None:
        if not tr.bones:
            return
        for k in (k for k, b in enumerate(tr.bones) if b < 0):  # the root (rarely more than one)
            sender.root_p, sender.root_q = tr.p[k], tr.q[k]
        rows = [k for k, b in enumerate(tr.bones) if b >= 0]
        index = [tr.bones[k] for k in rows]
        # Fancy-index assignment: a bone sent twice keeps its last transform, as in order.
        sender.local_p[index] = tr.p[rows]
        sender.local_q[index] = tr.q[rows]
        sender.present[index] = True
        sender.pending_hips |= HIPS in index
        sender.pending = True

    def _emit(self, sender: _Sender, received_s: float) -> Frame:
        sender.pending = sender.pending_hips = False
        if not sender.present[HIPS]:
            raise InvalidFrame(f"VMC stream {sender.stream!r}: a frame is due but {ADDR_BONE} 'Hips', the root "
                               "of the humanoid hierarchy, was never sent", reason="vmc_incomplete")
        bones, positions = world_positions(sender.root_p, sender.root_q, sender.local_p, sender.local_q,
                                           tuple(sender.present.tolist()))
        t = sender.t if sender.t is not None else received_s - sender.first_received_s
        frame = Frame(stream=sender.stream, seq=sender.seq, t=t, positions=positions,
                      joints=tuple(BONES[i] for i in bones), units="m", up="y")
        sender.seq += 1
        self.counts["frames"] += 1
        return frame


def _transforms(bones: list[int], rows: list[list[Any]]) -> _Transforms:
    """Unity (p, q) rows -> right-handed, unit quaternions; refuses NaN/inf and zero quaternions."""
    values = np.array(rows, dtype=np.float64).reshape(len(rows), 7)
    if not np.isfinite(values).all():
        k = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise InvalidFrame(f"{ADDR_ROOT if bones[k] < 0 else ADDR_BONE} {_name(bones[k])!r} holds NaN or infinity: "
                           f"{values[k].tolist()}", reason="non_finite")
    norm = np.sqrt(np.einsum("ij,ij->i", values[:, 3:], values[:, 3:]))
    if (norm < 1e-6).any():
        k = int(np.flatnonzero(norm < 1e-6)[0])
        raise InvalidFrame(f"{ADDR_ROOT if bones[k] < 0 else ADDR_BONE} {_name(bones[k])!r}: rotation quaternion "
                           f"{values[k, 3:].tolist()} has no length", reason="non_finite")
    p, q = unity_to_right_handed(values[:, :3], values[:, 3:] / norm[:, None])
    return _Transforms(bones, p, q)


def _name(bone: int) -> str:
    return "root" if bone < 0 else BONES[bone]


def _stream_name(source: Hashable) -> str:
    if isinstance(source, tuple) and len(source) >= 2:
        return f"vmc-{source[0]}:{source[1]}"
    return "vmc" if source is None else f"vmc-{source}"
