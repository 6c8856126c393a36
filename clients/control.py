"""``motionwords ctl``: send one control command to a running daemon and print its reply.

Speaks only the protocol (``motionwords.protocol``): a REQ socket connects to the daemon's
control ROUTER, sends a ``ControlRequest`` and waits, with a timeout, for the ``ControlReply``.
Used by people, scripts and the Docker health check (``ctl ping``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from typing import Any

import zmq

from motionwords.clients import command
from motionwords.clients.curve import CurveClient
from motionwords.clients.curve import add_arguments as add_curve_arguments
from motionwords.clients.curve import from_args as curve_from_args
from motionwords.protocol import wire
from motionwords.protocol.errors import MotionwordsError, ProtocolError, UsageError
from motionwords.protocol.messages import CONTROL_COMMANDS, ControlReply, ControlRequest

__all__ = ["request", "add_arguments", "run", "main", "DEFAULT_CONTROL_ENDPOINT"]

DEFAULT_CONTROL_ENDPOINT = "tcp://127.0.0.1:5772"


class NoAnswer(MotionwordsError):
    """The daemon did not answer within the timeout."""


def request(endpoint: str, cmd: str, args: dict[str, Any] | None = None, *, timeout_ms: int = 2000,
            context: zmq.Context | None = None, curve: CurveClient | None = None) -> ControlReply:
    """Send one control command and return the daemon's reply (``curve``: keys for a CURVE daemon).

    Raises
    ------
    NoAnswer
        Nothing answered within ``timeout_ms`` (no daemon, wrong endpoint, daemon busy).
    MotionwordsError
        ``endpoint`` is not one ZeroMQ can connect to (``localhost:5772`` without ``tcp://``).
    ProtocolError
        The answer was not a control reply.
    """
    ctx = context or zmq.Context.instance()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    if curve is not None:
        curve.apply(sock)
    try:
        try:
            sock.connect(endpoint)
        except zmq.ZMQError as exc:
            raise MotionwordsError(f"cannot connect to {endpoint!r}: {exc}") from exc
        sock.send_multipart(wire.encode(ControlRequest(cmd=cmd, args=args or {}, id=1)))
        if not sock.poll(timeout_ms, zmq.POLLIN):
            raise NoAnswer(f"no daemon answered on {endpoint} within {timeout_ms} ms "
                           "(is `motionwords serve` running there?)")
        reply = wire.decode(sock.recv_multipart())
    finally:
        sock.close(linger=0)
    if not isinstance(reply, ControlReply):
        raise ProtocolError(f"expected a control reply, got {type(reply).__name__}", reason="wrong_message_type")
    return reply


def _parse_arg(item: str) -> tuple[str, Any]:
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise UsageError(f"argument {item!r} is not KEY=VALUE")
    try:
        value = tomllib.loads(f"x = {raw}")["x"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cmd", metavar="COMMAND", help=", ".join(CONTROL_COMMANDS) + " (protocol/SPEC.md)")
    parser.add_argument("args", nargs="*", metavar="KEY=VALUE",
                        help="command arguments, e.g. set_params top_k=3 enter=0.6; lists as joints=[\"a\",\"b\"]")
    parser.add_argument("--endpoint", type=command.zmq_endpoints, default=DEFAULT_CONTROL_ENDPOINT,
                        help=f"the daemon's control endpoint (default {DEFAULT_CONTROL_ENDPOINT})")
    parser.add_argument("--timeout-ms", type=command.positive_int, default=2000, metavar="MS",
                        help="how long to wait for the reply (default 2000)")
    parser.add_argument("--all", type=command.zmq_endpoints, dest="all_endpoints", action="append", metavar="ENDPOINTS",
                        help="status only: ask every daemon's control endpoint (comma list or repeated) and "
                        "print the sums, each daemon's reply and the ones that did not answer")
    add_curve_arguments(parser)


#: ``status`` fields that add up across daemons (the index is replicated: n_clips does not).
SUMMED_FIELDS = ("n_streams", "frames_in", "frames_out")
SUMMED_TABLES = ("drops", "counts")


def status_all(endpoints: list[str], *, timeout_ms: int = 2000, curve: CurveClient | None = None) -> dict[str, Any]:
    """``status`` of several daemons, summed: counters add up, tables add up key by key.

    Returns
    -------
    dict
        ``n_daemons`` (that answered), the :data:`SUMMED_FIELDS` and :data:`SUMMED_TABLES`
        summed, ``daemons`` (endpoint -> its reply) and ``unreachable`` (endpoint -> error).
    """
    out: dict[str, Any] = {"n_daemons": 0, **{k: 0 for k in SUMMED_FIELDS}, **{k: {} for k in SUMMED_TABLES},
                           "daemons": {}, "unreachable": {}}
    for endpoint in endpoints:
        try:
            reply = request(endpoint, "status", timeout_ms=timeout_ms, curve=curve)
        except MotionwordsError as exc:
            out["unreachable"][endpoint] = str(exc)
            continue
        if not reply.ok or not isinstance(reply.result, dict):
            out["unreachable"][endpoint] = f"refused status: {reply.error}"
            continue
        result = reply.result
        out["n_daemons"] += 1
        out["daemons"][endpoint] = result
        for key in SUMMED_FIELDS:
            out[key] += int(result.get(key, 0))
        for key in SUMMED_TABLES:
            for name, value in (result.get(key) or {}).items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    out[key][name] = out[key].get(name, 0) + value
    return out


def main(argv: list[str] | None = None) -> int:
    """``motionwords ctl`` on its own; exit 0, 1 (no answer, refused) or 2 (usage)."""
    return command.run_main("motionwords ctl", add_arguments, run, argv, __doc__)


def run(args: argparse.Namespace) -> int:
    """Send the command; 0 when the daemon (every daemon, with ``--all``) answered ok, else 1."""
    if args.all_endpoints:
        from motionwords.clients.proxy import split_endpoints

        if args.cmd != "status":
            raise UsageError(f"--all works with status only (ctl addresses one daemon otherwise); got {args.cmd}")
        summary = status_all(split_endpoints(args.all_endpoints), timeout_ms=args.timeout_ms,
                             curve=curve_from_args(args))
        print(json.dumps(summary, indent=2, default=str))
        for endpoint, error in summary["unreachable"].items():
            print(f"motionwords ctl status --all: {endpoint}: {error}", file=sys.stderr)
        return 1 if summary["unreachable"] else 0
    reply = request(args.endpoint, args.cmd, dict(_parse_arg(a) for a in args.args), timeout_ms=args.timeout_ms,
                    curve=curve_from_args(args))
    if reply.ok:
        print(json.dumps(reply.result, indent=2, default=str))
        return 0
    print(f"motionwords ctl {args.cmd}: daemon refused: {reply.error}", file=sys.stderr)
    return 1
