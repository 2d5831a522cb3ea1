"""A plain progress bar on stderr for long replays (the tools' one way to show progress)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """A plain text bar on stderr: redrawn in place on a TTY, a line per 10 % otherwise."""

    def __init__(self, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_draw_s = 0.0
        self._last_decile = -1
        self._label = ""

    def update(self, done: float, total: float, label: str) -> None:
        if not self.enabled or total <= 0:
            return
        frac = max(0.0, min(1.0, done / total))
        if self.tty:
            now = time.monotonic()
            if now - self._last_draw_s < 0.1 and frac < 1.0:
                return
            self._last_draw_s = now
            width = 30
            bar = "#" * int(frac * width)
            self.stream.write(f"\r{label[:40]:<40} [{bar:<{width}}] {frac * 100:5.1f}%")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile != self._last_decile or label != self._label:
                self._last_decile, self._label = decile, label
                self.stream.write(f"{label}: {decile * 10}%\n")
                self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
