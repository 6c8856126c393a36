"""The control channel's messages: :class:`ControlRequest`, :class:`ControlReply` and the commands.

A client sends a request (a command name, plain-data arguments, an optional id) and the
daemon answers with one reply (ok, a plain-data result or an error sentence plus a reason
code). Like the other messages (``messages``, which re-exports these), each validates
itself on construction with the rules of ``fields`` and raises what decoding it from the
wire would. What each command does is the daemon's (SPEC section 4.6); bytes are ``wire``'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from motionwords.protocol.fields import check_int, check_plain, check_str, schema_error, value_error

__all__ = ["CONTROL_COMMANDS", "ControlRequest", "ControlReply"]

#: Commands the daemon implements on the control channel (args in SPEC.md).
CONTROL_COMMANDS = (
    "ping",
    "status",
    "list_streams",
    "list_clips",
    "get_params",
    "set_params",
    "reset_stream",
    "reload",
    "declare_skeleton",
    "forget_skeleton",
)


@dataclass(frozen=True, slots=True)
class ControlRequest:
    """A command to the daemon on the control channel.

    Parameters
    ----------
    cmd : str
        Usually one of :data:`CONTROL_COMMANDS`; others are carried and refused by
        the daemon with an error reply, so new commands need no protocol change.
    args : dict
        Command arguments: plain data (None, bool, int, float, str, bytes, list,
        dict with str keys). Copied on construction.
    id : int or None
        Echoed in the reply so DEALER clients can match replies to requests.
    """

    cmd: str
    args: dict[str, Any] = field(default_factory=dict)
    id: int | None = None

    def __post_init__(self) -> None:
        check_str("ControlRequest", "cmd", self.cmd)
        if not isinstance(self.args, dict):
            raise schema_error("ControlRequest", "args", "a dict", self.args)
        check_plain(self.args, "ControlRequest.args")
        object.__setattr__(self, "args", dict(self.args))
        if self.id is not None:
            object.__setattr__(self, "id", check_int("ControlRequest", "id", self.id, None))


@dataclass(frozen=True, slots=True)
class ControlReply:
    """The daemon's answer to one :class:`ControlRequest`.

    Parameters
    ----------
    ok : bool
    result : Any
        Plain data (as for ``ControlRequest.args``); ``None`` when not ok.
    error : str or None
        Why the command failed, as a sentence for people; required when ``ok`` is False,
        None otherwise.
    id : int or None
        The request's id.
    reason : str or None
        Why the command failed, as a code for programs (one of
        ``errors.CONTROL_REASONS``, or a drop reason when the request itself was
        refused); None when ok. Optional on input (protocol 1.0 daemons send none).
    """

    ok: bool
    result: Any = None
    error: str | None = None
    id: int | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.ok, bool):
            raise schema_error("ControlReply", "ok", "a bool", self.ok)
        check_plain(self.result, "ControlReply.result")
        if self.ok and self.error is not None:
            raise value_error("ControlReply", "error", "None when ok is True", self.error)
        if self.ok and self.reason is not None:
            raise value_error("ControlReply", "reason", "None when ok is True", self.reason)
        if not self.ok:
            check_str("ControlReply", "error", self.error)
            check_str("ControlReply", "reason", self.reason, optional=True)
        if self.id is not None:
            object.__setattr__(self, "id", check_int("ControlReply", "id", self.id, None))
