"""A small progress bar on stderr for long offline work (build, eval, tag).

Draws in place on a terminal; on a pipe or CI log prints a line at most every few seconds,
so logs stay readable. No dependency: a bar is a counter and a clock.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Counts ``n_done`` out of ``n_total`` items and shows it on ``stream``.

    Parameters
    ----------
    n_total : int
        Items expected.
    label : str
        What is being counted ("files", "queries").
    stream : text file or None
        Where to draw; ``None`` draws nothing (quiet mode).
    """

    def __init__(self, n_total: int, label: str, stream: TextIO | None = sys.stderr) -> None:
        self.n_total = max(int(n_total), 0)
        self.label = label
        self.stream = stream
        self.n_done = 0
        self._t0 = time.monotonic()
        self._last_draw = 0.0
        self._tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def advance(self, n: int = 1, note: str = "") -> None:
        """Mark ``n`` more items done; redraw when it is time to."""
        self.n_done += n
        now = time.monotonic()
        interval = 0.1 if self._tty else 5.0
        if self.n_done >= self.n_total or now - self._last_draw >= interval:
            self._last_draw = now
            self._draw(note)

    def close(self) -> None:
        """Draw the final state and end the line."""
        if self.stream is None:
            return
        if self._tty:
            self.stream.write("\n")
        self.stream.flush()

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self._t0

    def _draw(self, note: str) -> None:
        if self.stream is None:
            return
        width = 30
        frac = self.n_done / self.n_total if self.n_total else 1.0
        bar = "#" * int(frac * width)
        text = f"[{bar:<{width}}] {self.n_done}/{self.n_total} {self.label} {self.elapsed_s:6.1f}s {note}"
        if self._tty:
            self.stream.write("\r" + text[:120].ljust(120))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
