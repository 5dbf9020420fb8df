"""A tiny text progress bar for long CLI steps (stderr; redraws in place on a terminal)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """Call with ``(done, total)``; draws ``label [#####.....]  50% 12/24 3.1 s``.

    On a terminal the bar is redrawn in place at most every 0.1 s; elsewhere (a log, CI) only
    every tenth of the way is written, one line each, so logs stay short.
    """

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.start = time.monotonic()
        self._last_draw = 0.0
        self._last_tenth = -1
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        now = time.monotonic()
        if self._tty:
            if done < total and now - self._last_draw < 0.1:
                return
        else:
            tenth = int(frac * 10)
            if tenth == self._last_tenth and done < total:
                return
            self._last_tenth = tenth
        self._last_draw = now
        filled = round(frac * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        line = f"{self.label} [{bar}] {frac:4.0%} {done}/{total} {now - self.start:.1f} s"
        end = "\n" if done >= total or not self._tty else ""
        self.stream.write(("\r" if self._tty else "") + line + end)
        self.stream.flush()
