"""A health file for container healthchecks: touched every second while the process is up and reachable."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from pathlib import Path

HEALTH_ENV = "UPAA_HEALTH_FILE"  # `upaa run ... --health-file` defaults to it (docker-compose.yml)
PERIOD_S = 1.0  # how often the file is touched; a healthcheck allows a few periods (compose: 5 s)


class HealthFile:
    """Touches path every period_s while probe() is true, from a daemon thread; removes it on close.

    A healthcheck then costs a file's age (a shell `find -newermt`), not a Python process that opens a
    Zenoh session: five such `upaa status` checks every 5 s took about a quarter of a core.
    """

    def __init__(self, path: str | Path, probe: Callable[[], bool], period_s: float = PERIOD_S) -> None:
        self.path, self.probe, self.period_s = Path(path), probe, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="health", daemon=True)

    def start(self) -> HealthFile:
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            if self.probe():
                self.touch()
            if self._stop.wait(self.period_s):
                return

    def touch(self) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(f"{os.getpid()}\n")
        os.replace(tmp, self.path)  # a reader never sees a half-written file

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * self.period_s + 1.0)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
