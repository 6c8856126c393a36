"""The control channel's commands: a dispatch table from ``cmd`` to one method each.

:class:`ControlCommands` runs one decoded request's command against the service (its stream
table, engine and counters) and returns the result, or raises ``ControlError`` (a sentence
and a code). Decoding, the per-request error handling and the reply are the service's;
``reload`` is the reloader's (``service_reload.py``), answered once the index is loaded.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import msgpack

from motionwords.daemon.streams import LiveParams, Outputs
from motionwords.protocol.errors import ControlError
from motionwords.protocol.names import validate_skeleton

if TYPE_CHECKING:
    from motionwords.daemon.service import Service

__all__ = ["ControlCommands", "MAX_COUNT", "params_dict", "params_from", "display_path", "peek_id"]

#: Largest value a counter reports (msgpack's uint64): counters saturate, never overflow.
MAX_COUNT = 2**64 - 1


class ControlCommands:
    """Every control command but ``reload``, by name; each takes the request's ``args``.

    Parameters
    ----------
    service : Service
        Read and changed through its public attributes (``table``, ``engine``, ``limits``,
        ``status()``, ``publish()``, ``last_reload``, ``last_drops``).
    """

    def __init__(self, service: Service) -> None:
        self._service = service
        self.handlers: dict[str, Callable[[dict[str, Any]], Any]] = {
            "ping": self._ping, "status": self._status, "list_streams": self._list_streams,
            "list_clips": self._list_clips, "get_params": self._get_params,
            "set_params": self._set_params, "reset_stream": self._reset_stream,
            "declare_skeleton": self._declare_skeleton, "forget_skeleton": self._forget_skeleton,
        }

    def names(self) -> list[str]:
        """Every command the daemon knows (``reload`` included), sorted."""
        return sorted([*self.handlers, "reload"])

    def run(self, cmd: str, args: dict[str, Any]) -> Any:
        """The result of command ``cmd``; ControlError (``unknown_command``, ``bad_args``...) otherwise."""
        handler = self.handlers.get(cmd)
        if handler is None:
            raise ControlError(f"there is no command {cmd!r}; the daemon knows {', '.join(self.names())}",
                               reason="unknown_command")
        return handler(args)

    def _ping(self, args: dict[str, Any]) -> Any:
        return "pong"

    def _status(self, args: dict[str, Any]) -> Any:
        s = self._service.status()
        return {"uptime_s": s.uptime_s, "n_streams": s.n_streams, "frames_in": s.frames_in,
                "frames_out": s.frames_out, "drops": s.drops, "index_version": s.index_version,
                "index_path": s.index_path, "n_clips": s.n_clips,
                "counts": {k: min(v, MAX_COUNT) for k, v in self._service.table.counts.items()},
                "reload": self._service.last_reload, "last_drops": dict(self._service.last_drops)}

    def _list_streams(self, args: dict[str, Any]) -> Any:
        return self._service.table.describe()

    def _list_clips(self, args: dict[str, Any]) -> Any:
        return [{"clip": i, "name": n, "label": lab} for i, (n, lab)
                in enumerate(zip(self._service.engine.clip_names, self._service.engine.clip_labels))]

    def _get_params(self, args: dict[str, Any]) -> Any:
        return params_dict(self._service.table.params)

    def _set_params(self, args: dict[str, Any]) -> Any:
        params = params_from(self._service.table.params, args)
        events = self._service.table.set_params(params)
        if events:
            self._service.publish(Outputs(events=events))
        return params_dict(params)

    def _reset_stream(self, args: dict[str, Any]) -> Any:
        stream = args.get("stream")
        if not isinstance(stream, str):
            raise ControlError(f"reset_stream needs args.stream, a stream id (str); got {stream!r:.60}")
        events = self._service.table.reset_stream(stream)
        if events:
            self._service.publish(Outputs(events=events))
        return {"reset": events is not None, "events": len(events or [])}

    def _declare_skeleton(self, args: dict[str, Any]) -> Any:
        # The very rules (and reasons) a frame carrying these names would be refused with.
        sk = args.get("skeleton")
        joints = validate_skeleton(sk, args.get("joints"), self._service.limits)
        assert isinstance(sk, str)  # validate_skeleton refused anything else
        limit = 4 * self._service.limits.max_streams
        if sk not in self._service.table.skeletons and len(self._service.table.skeletons) >= limit:
            raise ControlError(f"{limit} skeletons are declared already (4 x limits.max_streams); "
                               "forget one first (forget_skeleton)")
        self._service.table.skeletons[sk] = joints
        return {"skeleton": sk, "n_joints": len(joints)}

    def _forget_skeleton(self, args: dict[str, Any]) -> Any:
        sk = args.get("skeleton")
        if not isinstance(sk, str):
            raise ControlError(f"forget_skeleton needs args.skeleton, a skeleton id (str); got {sk!r:.60}")
        # Streams already opened with it keep their joints; new frames naming it are refused.
        return {"skeleton": sk, "forgotten": self._service.table.skeletons.pop(sk, None) is not None}


def params_dict(p: LiveParams) -> dict[str, Any]:
    """The live parameters as ``get_params`` answers them (every MatchParams field is one)."""
    return {"window_s": p.window_s, "hop_s": p.hop_s, "top_k": p.top_k, "min_fill": p.min_fill,
            **{f.name: getattr(p.match, f.name) for f in dataclasses.fields(p.match)}}


def params_from(p: LiveParams, args: dict[str, Any]) -> LiveParams:
    """``p`` with ``args`` applied; WindowConfig (ConfigError naming the key) and MatchParams
    (ParameterError naming the field) check the ranges.

    Raises ControlError for an unknown name, a value that is not a finite number, or a
    top_k that is not a whole number.
    """
    known = set(params_dict(p))
    unknown = set(args) - known
    if unknown:
        raise ControlError(f"set_params knows no parameter {', '.join(sorted(unknown))}; "
                           f"it knows {', '.join(sorted(known))}")
    for k, v in args.items():
        # ints are finite (and may be too large for a float: math.isfinite would overflow)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not math.isfinite(v)):
            raise ControlError(f"set_params: {k} must be a finite number; got {v!r:.60}")
    if "top_k" in args and (isinstance(args["top_k"], float) and not args["top_k"].is_integer()):
        raise ControlError(f"set_params: top_k must be a whole number; got {args['top_k']!r}")
    window_args: dict[str, Any] = {k: (int(v) if k == "top_k" else float(v)) for k, v in args.items()
                                   if k in ("window_s", "hop_s", "top_k", "min_fill")}
    match_keys = {f.name for f in dataclasses.fields(p.match)}
    match_args = {k: float(v) for k, v in args.items() if k in match_keys}
    return LiveParams(window=replace(p.window, **window_args), match=replace(p.match, **match_args),
                      live_order=p.live_order, live_events=p.live_events)


def display_path(path: str) -> str:
    """``path`` as valid UTF-8 for the wire: undecodable bytes (a non-UTF-8 file name) become U+FFFD."""
    try:
        return path.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:  # a lone surrogate that is no escaped byte
        return path.encode("utf-8", "replace").decode("utf-8")


def peek_id(body: list[bytes], limits: Any) -> int | None:
    """The ``id`` of a refused request, when its payload is a msgpack map with an int ``id``."""
    if len(body) != 1 or len(body[0]) > limits.max_message_bytes:
        return None
    try:
        obj = msgpack.unpackb(body[0], raw=False, max_ext_len=0)
    except Exception:  # noqa: BLE001 - anything unreadable simply has no id to echo
        return None
    value = obj.get("id") if isinstance(obj, dict) else None
    if isinstance(value, int) and not isinstance(value, bool) and -(2**63) <= value <= MAX_COUNT:
        return value
    return None
