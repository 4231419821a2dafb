"""Real-time habits for the hot loops: absolute deadlines, latency statistics, scheduling."""

from __future__ import annotations

import contextlib
import gc
import os
import time

import numpy as np

from common.config import Config


class Deadline:
    """Absolute 500 Hz deadlines: next += period; sleep(next - now); overruns counted, never re-anchored."""

    def __init__(self, period_s: float) -> None:
        self.period = period_s
        self.next = time.monotonic()
        self.periods: list[float] = []
        self._last = self.next
        self.overruns = 0

    def wait(self) -> int:
        """Sleep to the next deadline; returns 1 if it had already passed (an overrun)."""
        self.next += self.period
        left = self.next - time.monotonic()
        if left > 0:
            time.sleep(left)
        now = time.monotonic()
        if len(self.periods) < 200_000:
            self.periods.append(now - self._last)
        self._last = now
        late = int(left <= 0)
        self.overruns += late
        return late

    def metrics(self) -> dict[str, float]:
        if not self.periods:
            return {}
        p = np.asarray(self.periods) * 1e6
        return {"period_p50_us": float(np.percentile(p, 50)), "period_p99_us": float(np.percentile(p, 99)),
                "period_max_us": float(np.max(p)), "period_std_us": float(np.std(p)),
                "overruns": float(self.overruns)}  # fmt: skip


class LatencyLog:
    """End-to-end latencies (state(k) published -> speedj(k) received) and deadline misses."""

    def __init__(self) -> None:
        self.samples: list[float] = []
        self.misses = 0
        self.ticks = 0

    def add(self, seconds: float) -> None:
        if len(self.samples) < 200_000:
            self.samples.append(seconds)

    def miss(self) -> None:
        self.misses += 1

    def metrics(self) -> dict[str, float]:
        out = {"misses": float(self.misses), "samples": float(len(self.samples))}
        if self.samples:
            us = np.asarray(self.samples) * 1e6
            for q in (50, 99, 99.9):
                out[f"e2e_p{q:g}_us"] = float(np.percentile(us, q))
            out["e2e_max_us"] = float(np.max(us))
        return out


def tune_process(cfg: Config) -> None:
    """Optional SCHED_FIFO and a raised GC threshold; quietly skipped where not permitted."""
    gc.set_threshold(100_000, 50, 50)
    with contextlib.suppress(PermissionError, OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
