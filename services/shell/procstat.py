"""Per-process CPU time and resident memory, from /proc, and both over a window."""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path


def cpu_seconds(pid: int | str = "self") -> float:
    """utime + stime of a process (all its threads) [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size [MB] (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


class ProcessWindow:
    """CPU percent of one core, and resident-memory growth, per named process between open() and now."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.t0: float | None = None
        self.cpu0: dict[str, float] = {}
        self.rss0: dict[str, float] = {}

    def open(self) -> None:
        self.t0, self.cpu0, self.rss0 = time.monotonic(), self._sample(cpu_seconds), self._sample(rss_mb)

    @property
    def opened(self) -> bool:
        return self.t0 is not None

    def _sample(self, read) -> dict[str, float]:
        out = {}
        for name, pid in self.pids.items():
            with contextlib.suppress(OSError):  # the process is gone
                out[name] = read(pid)
        return out

    def percent(self) -> dict[str, float]:
        """{process: percent of one core} since open() (empty if never opened)."""
        if self.t0 is None:
            return {}
        wall, cpu1 = max(time.monotonic() - self.t0, 1e-9), self._sample(cpu_seconds)
        return {n: round(100.0 * (cpu1[n] - self.cpu0[n]) / wall, 1) for n in cpu1 if n in self.cpu0}

    def rss_growth_mb(self) -> dict[str, float]:
        """{process: RSS now - RSS at open() [MB]}."""
        now = self._sample(rss_mb)
        return {n: round(now[n] - self.rss0[n], 2) for n in now if n in self.rss0}

    def elapsed_s(self) -> float:
        return 0.0 if self.t0 is None else time.monotonic() - self.t0
