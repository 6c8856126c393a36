"""Index reloads (``SIGHUP``, control ``reload``): loaded off the loop, swapped in on it.

:class:`Reloader` keeps the queue: one reload at a time is loaded and checked in a thread
that only reads files (:class:`ReloadJob`), at most ``MAX_QUEUED_RELOADS`` wait behind it,
SIGHUPs coalesce. The service collects a finished job between two messages, swaps the new
engine into its stream table and answers the request.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.errors import ControlError

__all__ = ["Reloader", "ReloadJob", "MAX_QUEUED_RELOADS"]

#: Reloads waiting behind the one in progress; more are refused (reason reload_failed).
MAX_QUEUED_RELOADS = 4


@dataclass(slots=True)
class ReloadJob:
    """One reload: loaded off the loop (a thread that only reads and validates files),
    swapped in on the loop thread between two messages."""

    path: str
    envelope: list[bytes] | None  # the control request to answer, None for SIGHUP
    request_id: int | None
    done: threading.Event = field(default_factory=threading.Event)
    engine: Engine | None = None
    error: BaseException | None = None

    def run(self) -> None:
        try:
            self.engine = Engine.load(self.path)
        except BaseException as exc:  # noqa: BLE001 - handed to the loop, which reports it
            self.error = exc
        finally:
            self.done.set()


class Reloader:
    """The reload queue: requests in, finished jobs out, one loading at a time."""

    def __init__(self) -> None:
        self._requested = False
        self._job: ReloadJob | None = None
        self._queue: list[ReloadJob] = []

    def request(self) -> None:
        """Ask for a reload of the current index at the next :meth:`collect` (SIGHUP; signal-safe)."""
        self._requested = True

    @staticmethod
    def target(args: dict[str, Any], current_path: str) -> str:
        """The index directory a control ``reload`` names (``args.path``, or the current one)."""
        unknown = set(args) - {"path"}
        if unknown:
            raise ControlError(f"reload takes only args.path; got {sorted(unknown)}")
        path = args.get("path")
        if path is None:
            return current_path
        if not isinstance(path, str) or not path:
            raise ControlError(f"reload takes args.path, a non-empty index directory (str), or no path to "
                               f"reload the current index; got {path!r:.60}")
        return path

    def queue(self, path: str, envelope: list[bytes] | None, request_id: int | None) -> None:
        """Queue a reload of ``path`` answering ``envelope`` (ControlError ``reload_failed`` when full)."""
        if len(self._queue) >= MAX_QUEUED_RELOADS:
            raise ControlError(f"{MAX_QUEUED_RELOADS} reloads are waiting already; try again once they are done",
                               reason="reload_failed")
        self._queue.append(ReloadJob(path, envelope, request_id))

    def collect(self, current_path: str) -> ReloadJob | None:
        """Queue a requested SIGHUP reload of ``current_path``; the job that finished loading, if any."""
        if self._requested:
            self._requested = False
            if not any(job.envelope is None for job in self._queue):  # SIGHUPs coalesce
                self._queue.append(ReloadJob(current_path, None, None))
        job = self._job
        if job is not None and job.done.is_set():
            self._job = None
            return job
        return None

    def start_next(self) -> None:
        """Start loading the next queued reload when none is loading."""
        if self._job is None and self._queue:
            self._job = job = self._queue.pop(0)
            threading.Thread(target=job.run, name="motionwords-reload", daemon=True).start()
