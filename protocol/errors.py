"""The one exception tree of motionwords.

Everything the project raises on purpose derives from :class:`MotionwordsError`::

    MotionwordsError
    ├── ProtocolError            bytes from the wire that we refuse (has .reason)
    │   ├── DecodeError          not msgpack / not a map / wrong field types
    │   ├── UnsupportedVersion   protocol major version we do not speak
    │   ├── LimitExceeded        message, joint or stream limit hit
    │   └── InvalidFrame         well-formed message whose content is unusable
    ├── ControlError             a control command we refuse (has .reason, CONTROL_REASONS)
    ├── BvhError                 a BVH file we cannot read (has .path, .line)
    ├── RigError                 a skeleton lacking canonical joints (has .missing)
    ├── ConfigError              a bad configuration value (has .key)
    ├── ParameterError           an engine parameter out of range (has .parameter; also a ValueError)
    ├── UsageError               a command line that cannot run as given (the CLI exits 2)
    └── IndexFormatError         an index directory we refuse to load (has .path)

Third-party exceptions (msgpack, tomllib, numpy) are translated once, at the edge,
with ``raise ... from exc``. Every ``ProtocolError`` carries a short machine-readable
``reason`` that the daemon uses as the key of its drop counters; every such key is in
:data:`DROP_REASONS`, the one registry (SPEC section 6 documents each, and a test
checks it). A :class:`ControlError` carries one of :data:`CONTROL_REASONS`, sent as
the control reply's ``reason``.
"""

from __future__ import annotations

__all__ = [
    "MotionwordsError",
    "ProtocolError",
    "DecodeError",
    "UnsupportedVersion",
    "LimitExceeded",
    "InvalidFrame",
    "ControlError",
    "DROP_REASONS",
    "CONTROL_REASONS",
    "BvhError",
    "RigError",
    "ConfigError",
    "ParameterError",
    "UsageError",
    "IndexFormatError",
]


class MotionwordsError(Exception):
    """Base of every error motionwords raises on purpose."""


class ProtocolError(MotionwordsError):
    """A message from the wire was refused; ``reason`` keys the drop counter."""

    default_reason = "protocol"

    def __init__(self, message: str, *, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason or self.default_reason


class DecodeError(ProtocolError):
    """Bytes that are not a well-formed message (msgpack, schema, types)."""

    default_reason = "decode"


class UnsupportedVersion(ProtocolError):
    """A message whose protocol major version this build does not speak."""

    default_reason = "version"


class LimitExceeded(ProtocolError):
    """A message over a configured limit (bytes, joints, streams, rate)."""

    default_reason = "limit"


class InvalidFrame(ProtocolError):
    """A well-formed frame whose content cannot be used (shape, NaN, rig)."""

    default_reason = "frame"


class ControlError(MotionwordsError):
    """A control command refused (unknown, bad arguments, failed); ``reason`` is its code.

    The message is a sentence for people (it becomes the reply's ``error``); ``reason``,
    one of :data:`CONTROL_REASONS`, is for programs (the reply's ``reason``).
    """

    def __init__(self, message: str, *, reason: str = "bad_args") -> None:
        super().__init__(message)
        self.reason = reason


#: Every reason a dropped message is counted under in ``status.drops``, with its cause.
#: Decoders (``wire.REASONS``, ``osc.REASONS``) first, in the order their checks run, then
#: the daemon's own, then the counters of things lost on the way out. The daemon starts
#: every one at 0, so ``status`` always lists them all.
DROP_REASONS: dict[str, str] = {
    # wire.decode (ZeroMQ), in check order
    "bad_parts": "not [topic, payload] / [payload]",
    "too_large": "over max_message_bytes, or over an unpacker cap",
    "bad_topic": "unknown topic, non-UTF-8 stream in the topic, topic stream differs from the payload's",
    "not_msgpack": "invalid, truncated or trailing bytes, invalid UTF-8, non-str map key",
    "bad_schema": "payload not a map, required key missing, value of the wrong type",
    "bad_version": "v missing or not 'major.minor', or another major",
    "unknown_type": "type not defined by this major",
    "wrong_message_type": "a known type on the wrong topic or socket",
    "bad_value": "right type, value not allowed",
    "too_long": "stream id or name over its limit",
    "too_many_joints": "more than max_joints joints",
    "bad_shape": "pos not 12 bytes per joint, rows != joints, ragged rows, no joints",
    "non_finite": "NaN or inf in pos",
    "bad_joints": "duplicate, empty or non-printable joint names; not exactly one of joints/skeleton",
    # osc.OscFrameAssembler (also too_large ... bad_joints above)
    "osc_parse": "not OSC, bad bundle framing, nesting > 8, truncated, not UTF-8",
    "osc_address": "an address that is not /mw/frame, /mw/joint, /mw/commit",
    "osc_args": "wrong argument count or types, or a tag outside ifhds",
    "osc_no_header": "/mw/joint or /mw/commit with no open frame",
    "osc_incomplete": "/mw/frame while a frame from that sender was open",
    "osc_stream_mismatch": "/mw/commit names another stream",
    "too_many_streams": "more streams (or open OSC frames, or frames per bundle) than max_streams",
    # the daemon (valid frames it cannot use)
    "rate_limited": "a stream faster than streams.max_frame_rate_hz",
    "duplicate_seq": "the same seq twice in a row",
    "out_of_order": "a seq below the last one (not a restart)",
    "time_not_increasing": "t not after the previous frame's",
    "time_out_of_range": "|t| too large for the analysis grid",
    "unknown_skeleton": "skeleton names an id never declared",
    "rig_unmapped": "joint names that cannot be mapped to the canonical joints",
    "degenerate_pose": "a pose whose joints (nearly) coincide",
    "internal": "a bug while handling the message",
    # other inputs and the security layer (protocol/vmc.py, daemon/security.py)
    "vmc_args": "a VMC transform or time with the wrong arguments",
    "vmc_incomplete": "a VMC frame is due but Hips was never sent",
    "osc_sender_refused": "an OSC datagram from a sender not in osc.allow_senders",
    "curve_client_refused": "a ZeroMQ client whose CURVE key is not allowed",
    "control_read_only": "a command that changes the daemon, on a read-only control channel",
    # lost on the way, not refused
    "seq_gap": "frames a sender numbered that never arrived",
    "results_backpressure": "results dropped because the PUB queue was full",
    "osc_send_failed": "OSC datagrams the daemon could not send",
    "control_reply_failed": "control replies the daemon could not send",
}

#: The ``reason`` codes of a refused control command (``ControlError``); a request the
#: decoder refused carries its drop reason instead (e.g. ``bad_schema``).
CONTROL_REASONS: tuple[str, ...] = (
    "unknown_command",  # cmd is not one the daemon implements
    "bad_args",         # an argument missing, of the wrong type or out of range
    "reload_failed",    # the index could not be loaded; the old one keeps serving
    "internal",         # a bug while running the command (logged with its traceback)
)


class BvhError(MotionwordsError):
    """A BVH file that cannot be read; names the file and, if known, the line."""

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None) -> None:
        self.path = path
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(where + message)


class RigError(MotionwordsError):
    """A skeleton that lacks canonical joints; ``missing`` lists them."""

    def __init__(self, message: str, *, missing: tuple[str, ...] = (), path: str | None = None) -> None:
        self.missing = tuple(missing)
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


class ConfigError(MotionwordsError):
    """A configuration value that is unknown, of the wrong type or out of range."""

    def __init__(self, message: str, *, key: str | None = None) -> None:
        self.key = key
        super().__init__(f"config key '{key}': {message}" if key else message)


class ParameterError(MotionwordsError, ValueError):
    """An engine parameter out of its range; ``parameter`` is its name in the engine (``enter``).

    The engine knows no config keys: the config layer turns this into a ``ConfigError``
    naming the key (``match.enter``). A ``ValueError`` too, as a bad argument is.
    """

    def __init__(self, message: str, *, parameter: str | None = None) -> None:
        self.parameter = parameter
        super().__init__(message)


class UsageError(MotionwordsError):
    """A command line that cannot run as given: a flag value out of range, flags that do not go together."""


class IndexFormatError(MotionwordsError):
    """An index directory that is missing, corrupt, or of another format version."""

    def __init__(self, message: str, *, path: str | None = None) -> None:
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)
