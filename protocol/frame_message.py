"""The :class:`Frame` message (one pose of one stream, sender -> daemon) and its checks.

The one message on the hot path: a frame validates itself on construction with the
rules of ``fields`` and ``names``, raising what decoding it from the wire would, and a
frame whose fields are already valid and in normal form (what ``wire`` hands over for a
well-formed frame) passes through a short fast check instead of the full one. The other
messages live in ``messages``, which re-exports everything here; bytes in ``wire``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import InvalidFrame
from motionwords.protocol.fields import (
    check_float,
    check_id,
    check_int,
    check_positions,
    check_str,
    check_stream,
    is_printable,
    schema_error,
    value_error,
)
from motionwords.protocol.names import joint_names_problem

__all__ = ["UNITS", "UP_AXES", "Frame"]

#: Length units a frame may declare; ``"unknown"`` lets the daemon guess from body size.
UNITS = ("m", "cm", "mm", "in", "unknown")
#: Up axes a frame may declare; ``None`` lets the daemon detect it.
UP_AXES = ("y", "z")

@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One pose of one stream, sent to the daemon.

    Parameters
    ----------
    stream : str
        Stream id, non-empty and printable (``fields.is_printable``: no C0/C1 controls,
        U+2028/U+2029 or surrogates).
    seq : int
        Sender's frame counter, >= 0.
    t : float
        Sender clock, seconds (any origin; finite).
    positions : array_like, float32 (n_joints, 3), read-only
        Joint positions in ``units``; converted to float32 once and made read-only
        (copied when the caller's array is writeable).
    joints : tuple of str, length n_joints, or None
        Joint names (unique, non-empty, printable), in the row order of ``positions``.
    skeleton : str or None
        Id of a skeleton declared on the control channel (``declare_skeleton``).
        Exactly one of ``joints`` and ``skeleton`` is given.
    units : str
        One of :data:`UNITS`.
    up : {"y", "z"} or None
        Up axis; ``None`` lets the daemon detect it.

    Raises
    ------
    DecodeError
        ``bad_schema`` for a wrong type, ``bad_value`` for a bad seq, t, units or up.
    InvalidFrame
        ``bad_shape`` (positions not (n_joints, 3), n_joints = 0, or not matching
        ``joints``), ``non_finite`` (NaN or inf, including float32 overflow),
        ``bad_joints`` (duplicate or empty names, or both/neither of joints and skeleton).
    """

    stream: str
    seq: int
    t: float
    positions: NDArray[np.float32]
    joints: tuple[str, ...] | None = None
    skeleton: str | None = None
    units: str = "m"
    up: str | None = None

    def __post_init__(self) -> None:
        if _is_normal_frame(self.stream, self.seq, self.t, self.positions, self.joints, self.skeleton, self.units,
                            self.up):
            return  # every field valid and already in its normal form (a decoded frame, mostly)
        set_ = object.__setattr__  # frozen: normalise fields through the back door, once
        set_(self, "stream", check_stream("Frame", self.stream))
        set_(self, "seq", check_int("Frame", "seq", self.seq))
        set_(self, "t", check_float("Frame", "t", self.t))
        if check_str("Frame", "units", self.units, empty=True) not in UNITS:
            raise value_error("Frame", "units", f"one of {UNITS}", self.units)
        if check_str("Frame", "up", self.up, optional=True, empty=True) not in (None, *UP_AXES):
            raise value_error("Frame", "up", f"one of {UP_AXES} or None (nil; OSC spells it '')", self.up)
        if (self.joints is None) == (self.skeleton is None):
            raise InvalidFrame(
                f"Frame for stream {self.stream!r} must name exactly one of joints and skeleton, "
                f"got joints={'None' if self.joints is None else 'given'}, skeleton={self.skeleton!r}",
                reason="bad_joints",
            )
        if self.joints is not None:
            if not isinstance(self.joints, (tuple, list)):
                raise schema_error("Frame", "joints", "a tuple of str", self.joints)
            joints = tuple(self.joints)
            problem = joint_names_problem(joints)
            if problem is not None:
                raise InvalidFrame(f"Frame for stream {self.stream!r}: {problem}, got {joints!r:.80}",
                                   reason="bad_joints")
            set_(self, "joints", joints)
        else:
            check_id("Frame", "skeleton", self.skeleton)
        set_(self, "positions", self._checked_positions())

    @classmethod
    def decoded(cls, stream: Any, seq: Any, t: Any, positions: Any, joints: Any, skeleton: Any, units: Any,
                up: Any) -> Frame:
        """``Frame(stream, seq, t, positions, joints, skeleton, units, up)``, for decoders.

        The same checks, errors and frame as the constructor; when every field is already
        valid and in its normal form (what ``wire`` hands over for a well-formed frame) the
        frame is assembled without the dataclass call, which is most of a frame's cost.
        """
        if not _is_normal_frame(stream, seq, t, positions, joints, skeleton, units, up):
            return cls(stream, seq, t, positions, joints, skeleton, units, up)
        frame = object.__new__(cls)
        set_ = object.__setattr__
        set_(frame, "stream", stream)
        set_(frame, "seq", seq)
        set_(frame, "t", t)
        set_(frame, "positions", positions)
        set_(frame, "joints", joints)
        set_(frame, "skeleton", skeleton)
        set_(frame, "units", units)
        set_(frame, "up", up)
        return frame

    def _checked_positions(self) -> NDArray[np.float32]:
        n_joints = None if self.joints is None else len(self.joints)
        return check_positions(self.positions, f"Frame for stream {self.stream!r} seq {self.seq}", n_joints)

    @property
    def n_joints(self) -> int:
        return int(self.positions.shape[0])


_UNITS_SET = frozenset(UNITS)
_UP_SET = frozenset(UP_AXES)
_F32 = np.dtype(np.float32)
_MAX_SEQ = 2**64 - 1  # check_int's bound: what msgpack carries
_isfinite = np.isfinite


@functools.lru_cache(maxsize=1024)
def _is_plain_id(text: str) -> bool:
    return bool(text) and is_printable(text)


def _is_normal_frame(stream: Any, seq: Any, t: Any, pos: Any, joints: Any, skeleton: Any, units: Any,
                     up: Any) -> bool:
    """Whether the full checks of ``Frame.__post_init__`` would pass and change nothing.

    The fast path of the hot one: exact types only (an ``int`` seq, a ``float`` t, a
    ``tuple`` of names, a read-only float32 array), so that the slow path, which also
    normalises, would return each field as it is. Anything else, valid or not, goes the
    slow way, which raises what it always raised.
    """
    if not (type(stream) is str and _is_plain_id(stream) and type(seq) is int and 0 <= seq <= _MAX_SEQ
            and type(t) is float and t - t == 0.0  # false for inf and NaN
            and type(units) is str and units in _UNITS_SET and (up is None or type(up) is str and up in _UP_SET)):
        return False
    if joints is not None:
        if skeleton is not None or type(joints) is not tuple or joint_names_problem(joints) is not None:
            return False
        n_joints = len(joints)
    elif type(skeleton) is str and _is_plain_id(skeleton):
        n_joints = pos.shape[0] if type(pos) is np.ndarray and pos.ndim == 2 else 0
    else:
        return False
    return (type(pos) is np.ndarray and pos.dtype == _F32 and not pos.flags.writeable and n_joints > 0
            and pos.shape == (n_joints, 3) and bool(_isfinite(pos).all()))
