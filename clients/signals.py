"""Signal handling shared by the long-running clients (replay, monitor): SIGINT/SIGTERM set a stop flag."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

_Handler = Callable[[int, FrameType | None], Any] | int | None

__all__ = ["stop_on_signals"]


class stop_on_signals:  # noqa: N801 - used as a context manager, reads like a function
    """SIGINT/SIGTERM set ``stop`` while inside (main thread only; elsewhere a no-op)."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.saved: dict[int, _Handler] = {}

    def __enter__(self) -> None:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.saved[sig] = signal.signal(sig, lambda *_: self.stop.set())

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
