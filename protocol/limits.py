"""Size limits applied to everything that arrives from the wire (ZeroMQ and OSC).

:class:`Limits` is the one place the daemon's input bounds live: message bytes,
joints per frame, concurrent streams and name lengths. ``wire.decode`` and
``osc.OscFrameAssembler`` take a ``Limits``; the daemon's configuration builds one.
Nothing here knows about sockets or about the engine.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from motionwords.protocol.errors import ConfigError
from motionwords.protocol.fields import check_range

__all__ = ["Limits", "DEFAULT_LIMITS"]


@dataclass(frozen=True, slots=True)
class Limits:
    """Bounds on input from the wire; every field must be a positive int.

    Parameters
    ----------
    max_message_bytes : int
        Largest message accepted, in bytes: the sum of all ZeroMQ parts
        (topic + payload), or one OSC datagram. Checked before any parsing.
    max_joints : int
        Most joints in one frame.
    max_streams : int
        Most streams the daemon tracks at once; also bounds the OSC assembler's
        partial frames.
    max_stream_id_len : int
        Longest stream id, in characters (``len(str)``).
    max_name_len : int
        Longest joint name or skeleton id, in characters.

    Raises
    ------
    ConfigError
        If a field is not a positive int; ``key`` is ``"limits.<field>"``.

    Examples
    --------
    >>> Limits(max_joints=64).max_joints
    64
    """

    max_message_bytes: int = 1_048_576
    max_joints: int = 512
    max_streams: int = 64
    max_stream_id_len: int = 128
    max_name_len: int = 128

    def __post_init__(self) -> None:
        for f in fields(self):
            check_range(f"limits.{f.name}", getattr(self, f.name), lo=1, integer=True, error=ConfigError)

#: The limits used when the caller passes none (the daemon's defaults too).
DEFAULT_LIMITS = Limits()
