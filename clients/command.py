"""How every ``motionwords`` command starts and ends: ``main(argv)``, exit codes, log set-up.

Each subcommand module exposes ``add_arguments(parser)`` (its flags), ``run(args) -> int``
(the job, given the parsed flags) and ``main(argv: list[str] | None = None) -> int``, which
parses ``argv`` and runs the job through :func:`run_job`, so a test or a script can run any
command in-process. ``motionwords`` itself (``daemon/cli.py``) mounts ``add_arguments`` and
``run`` of every module as its subcommands and calls :func:`run_job` too. One exit-code rule
for all of them:

==== =======================================================================================
0    done
1    the job failed: a daemon that does not answer, a port in use, a missing or unusable
     index, recording or dataset, a write the disk refuses, inputs that could not be used
     (``MotionwordsError``, ``OSError``)
2    usage: what argparse refuses, a flag value out of range, flags that do not go together
     (:class:`UsageError`) and a bad ``--config`` / ``--set`` (``ConfigError``)
130  interrupted (Ctrl-C) before the job ended
==== =======================================================================================

Every failure prints one line on stderr, ``motionwords COMMAND: error: <what>``, never a
traceback. Logging is configured here and nowhere else (``-v``: DEBUG; ``serve`` then applies
``service.log_level`` through :func:`set_log_level`). Protocol-only, like the wire clients
that use it.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable

from motionwords.protocol.errors import ConfigError, MotionwordsError, UsageError
from motionwords.protocol.fields import check_range

__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_INTERRUPTED", "EXIT_STATUS_HELP", "UsageError",
           "run_job", "run_main", "configure_logging", "set_log_level", "positive_int", "non_negative_int",
           "number_in", "zmq_endpoints", "command_description"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
#: The exit-code rule in one line, for every ``-h`` (argparse epilog).
EXIT_STATUS_HELP = ("exit status: 0 done, 1 the job failed (a daemon that does not answer, a missing or unusable "
                    "file or index, a write refused), 2 a usage or configuration error, 130 interrupted (Ctrl-C)")

Job = Callable[[argparse.Namespace], int]


def configure_logging(verbose: bool = False) -> None:
    """One stderr handler on the root logger: DEBUG with ``verbose``, else INFO."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format=LOG_FORMAT)


def set_log_level(verbose: bool, level: str) -> None:
    """A configured level (``service.log_level``) for the rest of the run, unless ``-v`` asked for DEBUG."""
    if not verbose:
        logging.getLogger().setLevel(level)


def run_job(prog: str, job: Job, args: argparse.Namespace) -> int:
    """Run ``job(args)`` and map what it raises to the exit codes above, with one stderr line."""
    try:
        return int(job(args) or 0)
    except (UsageError, ConfigError) as exc:
        _error(prog, str(exc))
        return EXIT_USAGE
    except MotionwordsError as exc:
        _error(prog, str(exc))
        return EXIT_FAILED
    except OSError as exc:  # a missing file, a disk that refuses a write (full, read-only)
        where = f" ({exc.filename})" if exc.filename else ""
        _error(prog, f"{exc.strerror or exc}{where}")
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def run_main(prog: str, add_arguments: Callable[[argparse.ArgumentParser], None], job: Job,
             argv: list[str] | None, description: str | None = None) -> int:
    """``main(argv)`` of one command: parse ``argv`` with ``add_arguments``, log, :func:`run_job`.

    ``-h`` returns 0 and a usage error 2 (argparse's own message) instead of raising
    ``SystemExit``.
    """
    parser = argparse.ArgumentParser(prog=prog, description=command_description(prog.rpartition(" ")[2], description),
                                     epilog=EXIT_STATUS_HELP)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_arguments(parser)
    args = parse_or_code(parser, argv)
    if isinstance(args, int):
        return args
    configure_logging(args.verbose)
    return run_job(prog, job, args)


def parse_or_code(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace | int:
    """``parser.parse_args(argv)``, or the exit code argparse chose (0 after ``-h``, 2 on a usage error)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (EXIT_OK if exc.code is None else EXIT_USAGE)


def positive_int(text: str) -> int:
    """An argparse ``type``: an int >= 1 (so ``--top 0`` is a usage error, exit 2).

    >>> positive_int("3")
    3
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def number_in(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
              hi_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number within bounds (the project's one range rule, ``check_range``).

    >>> number_in(lo=0.0, lo_open=True)("1.5")
    1.5
    >>> number_in(lo=0.0, hi=1.0, hi_open=True)("1")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: must be in [0.0, 1.0), got 1.0
    """
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        try:
            check_range("value", value, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, error=ValueError)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None
        return value

    return parse


def non_negative_int(text: str) -> int:
    """An argparse ``type``: an int >= 0 (a seed).

    >>> non_negative_int("0")
    0
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


#: ZeroMQ transports an endpoint may name (``tcp://HOST:PORT``, ``ipc://PATH``...).
ZMQ_TRANSPORTS = ("tcp", "ipc", "inproc", "pgm", "epgm", "vmci", "ws", "wss", "udp")


def zmq_endpoints(text: str) -> str:
    """An argparse ``type``: one ZeroMQ endpoint or a comma list of them, returned as given.

    A bare ``HOST:PORT`` (the commonest slip) is refused with the ``tcp://`` spelling to use,
    before any socket is made.

    >>> zmq_endpoints("tcp://127.0.0.1:5771,ipc:///tmp/mw.sock")
    'tcp://127.0.0.1:5771,ipc:///tmp/mw.sock'
    >>> zmq_endpoints("localhost:5772")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: must be a ZeroMQ endpoint such as tcp://127.0.0.1:5772, got 'localhost:5772'
    (did you mean tcp://localhost:5772?)
    """
    for item in text.split(","):
        piece = item.strip()
        transport, sep, address = piece.partition("://")
        if not piece or (sep and transport in ZMQ_TRANSPORTS and address):
            continue
        hint = f" (did you mean tcp://{piece}?)" if not sep and ":" in piece else ""
        raise argparse.ArgumentTypeError(f"must be a ZeroMQ endpoint such as tcp://127.0.0.1:5772, "
                                         f"got {piece!r}{hint}")
    return text


def command_description(name: str, doc: str | None) -> str | None:
    """The ``-h`` description of a command from its module docstring: the first paragraph, plain text.

    >>> command_description("tag", "``motionwords tag``: write a ``CSV`` timeline.\\n\\nMore.")
    'Write a CSV timeline.'
    """
    if not doc:
        return None
    text = " ".join(doc.strip().split("\n\n")[0].split())
    text = text.removeprefix(f"``motionwords {name}``: ").replace("``", "")
    return text[:1].upper() + text[1:]


def _error(prog: str, message: str) -> None:
    print(f"{prog}: error: {message}", file=sys.stderr)
