"""One live progress line on stderr for long runs (rewritten in place on a terminal)."""

from __future__ import annotations

import sys
import time


class ProgressLine:
    def __init__(self, label: str, every_s: float = 1.0) -> None:
        self.label, self.every_s = label, every_s
        self.tty = sys.stderr.isatty()
        self._last = -1e9
        self._start = time.monotonic()

    def __call__(self, k: int, total: int, fields: dict[str, float]) -> None:
        now = time.monotonic()
        if now - self._last < (0.2 if self.tty else self.every_s):
            return
        self._last = now
        text = " ".join(f"{name}={value}" if isinstance(value, int) else f"{name}={value:.3f}"
                        for name, value in fields.items())  # fmt: skip
        self.show(f"tick {k}/{total} {text}", now - self._start)

    def show(self, text: str, elapsed_s: float) -> None:
        """Write "<label>: <text> (<elapsed> s)" now, in place on a terminal."""
        line = f"{self.label}: {text} ({elapsed_s:.0f} s)"
        sys.stderr.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
