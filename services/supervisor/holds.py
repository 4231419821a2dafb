"""The graded response to a stale input: HOLD, re-arm once fresh, or latch when too long or too often."""

from __future__ import annotations

from collections import deque
from enum import Enum
from typing import NamedTuple

from upaa.common.config import SupervisorConfig

MINUTE_S = 60.0


class Verdict(Enum):
    RUN = "run"  # nothing stale, no hold in progress
    HOLD = "hold"  # a hold began or goes on: the robot decelerates, the controller freezes
    RESUME = "resume"  # every input was fresh for resume_ticks: re-arm
    LATCH = "latch"  # stale for longer than hold_max_ms, or too many holds a minute: stale_* veto


class Hold(NamedTuple):
    """One finished (or latched) hold."""

    tick: int  # the supervisor's tick when it began
    cause: str  # the stale input: "state", "telemetry", "ft" or "heartbeat"
    start_s: float  # the supervisor's clock when it began [s]
    duration_s: float


class HoldTotals(NamedTuple):
    """The figures the summary and `upaa status` report."""

    holds: int
    hold_time_s: float
    longest_hold_ms: float


class Holds:
    """The hold state machine the supervisor runs while RUNNING or in HOLD (docs/architecture.md, HOLD)."""

    def __init__(self, s: SupervisorConfig) -> None:
        self.hold_max_ms, self.resume_ticks = s.hold_max_ms, s.resume_ticks
        self.per_minute = s.max_holds_per_min
        self.done: list[Hold] = []
        self.current: tuple[int, str, float] | None = None  # (tick, cause, start_s) of the hold in progress
        self.fresh_ticks = 0
        self._starts: deque[float] = deque()  # start times of the holds of the last minute
        self.why_latched = ""  # for the log: how long the input was silent, or how many holds

    @property
    def active(self) -> bool:
        return self.current is not None

    def step(self, k: int, cause: str, age_ms: float, now_s: float) -> Verdict:
        """One supervisor tick: cause is the stale input ("" if all are fresh), age_ms its silence."""
        if cause and age_ms > self.hold_max_ms:
            self.end(now_s)
            self.why_latched = f"{cause} silent for {age_ms:.0f} ms > hold_max_ms {self.hold_max_ms:g}"
            return Verdict.LATCH
        if cause:
            self.fresh_ticks = 0
            if self.active or self._begin(k, cause, now_s):
                return Verdict.HOLD
            self.why_latched = f"{len(self._starts)} holds in a minute > max_holds_per_min {self.per_minute}"
            return Verdict.LATCH
        if not self.active:
            return Verdict.RUN
        self.fresh_ticks += 1
        if self.fresh_ticks < self.resume_ticks:
            return Verdict.HOLD
        self.end(now_s)
        return Verdict.RESUME

    def cause(self) -> str:
        """The cause of the hold in progress, or of the last one."""
        if self.current is not None:
            return self.current[1]
        return self.done[-1].cause if self.done else ""

    def _begin(self, k: int, cause: str, now_s: float) -> bool:
        """Start a hold; False when that would make more than max_holds_per_min in a minute."""
        while self._starts and now_s - self._starts[0] >= MINUTE_S:
            self._starts.popleft()
        self._starts.append(now_s)
        self.current = (k, cause, now_s)
        return len(self._starts) <= self.per_minute

    def end(self, now_s: float) -> None:
        """The hold in progress ends now (it re-armed, or a veto latched)."""
        if self.current is not None:
            tick, cause, start_s = self.current
            self.done.append(Hold(tick, cause, start_s, max(0.0, now_s - start_s)))
            self.current = None

    def totals(self, now_s: float) -> HoldTotals:
        durations = [h.duration_s for h in self.done]
        if self.current is not None:
            durations.append(max(0.0, now_s - self.current[2]))
        return HoldTotals(len(durations), float(sum(durations)), 1e3 * max(durations, default=0.0))
