"""The contract both robot cores keep: speedj's checks and expiry, the watchdog, the latched stop, the state.

The stand-in (core.RtdeCore) and the real UR10e (ur.UrAdapter) apply it the same way, so what the
controller may send and when the arm stops on its own do not depend on which robot runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from upaa.common.config import RobotConfig
from upaa.common.wire.messages import (
    NORMAL,
    PROTECTIVE_STOPPED,
    ROBOT_MODE_RUNNING,
    SAFETY_MODE_NORMAL,
    SAFETY_MODE_REDUCED,
    RobotState,
    SafetyCodes,
    SpeedJ,
)

MOVING_SAFETY_MODES = (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED)  # any other safety mode is a UR stop


@dataclass
class SpeedjCounters:
    accepted: int = 0
    rejected: int = 0  # malformed or out-of-limit commands
    ignored: int = 0  # well-formed commands while not enabled (not running, stale, vetoed, stopped)
    watchdog_stops: int = 0  # no accepted command for robot.watchdog_ms
    stale: int = 0  # valid commands answering a state robot.watchdog_ms old or older: left to the watchdog
    last_error: str = ""


def watchdog_ticks(robot: RobotConfig) -> int:
    """robot.watchdog_ms in whole ticks (20 ms = 10 ticks at 500 Hz)."""
    return max(1, math.ceil(robot.watchdog_ms * 1e-3 / robot.dt_s - 1e-9))


class SpeedjContract:
    """speedj(qd, a, t) as URScript gives it (docs/ur10e.md, "speedj"), counted in whole ticks.

    - a command is rejected unless qd has n finite values within qd_max, 0 < a <= robot.accel_max
      and t >= 0;
    - with t > 0 it expires after t (rounded up to whole ticks);
    - the watchdog: no accepted command for robot.watchdog_ms brings a controlled stop;
    - a command answering a state robot.watchdog_ms old or older is stale and not acted on.

    Ticks, not summed float seconds: those made the watchdog trip after 10 or 11 ticks depending on
    when the command came. 20 ms = 10 ticks at 500 Hz.
    """

    def __init__(self, n: int, qd_max: np.ndarray, robot: RobotConfig, counters: SpeedjCounters) -> None:
        self.n, self.accel_max, self.dt = n, robot.accel_max, robot.dt_s
        self.qd_limit = (qd_max + 1e-9).tolist()  # [rad/s] per joint, with the comparison's margin
        self.watchdog_ticks = watchdog_ticks(robot)
        self.counters = counters
        self.forget()

    def forget(self) -> None:
        """No command yet: the watchdog has nothing to stop, and nothing expires."""
        self.last_cmd_seq: float = -math.inf  # tick of the last accepted command
        self.expires_seq: float = math.inf  # first tick after a speedj with t > 0 ran out

    def validate(self, cmd: SpeedJ) -> str:
        """Why the command must be rejected, or "" when it is valid."""
        try:
            qd = np.asarray(cmd.qd, dtype=float)
            a, t = float(cmd.a), float(cmd.t)
        except (TypeError, ValueError):
            return "speedj has non-numeric values"
        if qd.shape != (self.n,):
            return f"speedj qd must have {self.n} values, got shape {qd.shape}"
        values = qd.tolist()  # checked per joint in floats: numpy's per-call cost exceeds the work
        if not (all(map(math.isfinite, values)) and math.isfinite(a) and math.isfinite(t)):
            return "speedj has non-finite values"
        for v, limit in zip(values, self.qd_limit, strict=True):
            if abs(v) > limit:
                return "speedj qd exceeds the joint speed limits"
        if not 0.0 < a <= self.accel_max:
            return f"speedj a must be in (0, {self.accel_max}] rad/s^2, got {a}"
        if t < 0.0:
            return "speedj t must be >= 0"
        return ""

    def admit(self, cmd: SpeedJ, seq: int) -> bool:
        """Validate for acting at tick seq; a rejected command is counted with its reason.

        A valid command that answers a state watchdog_ticks or more before seq is stale: it was
        computed from where the robot was a watchdog period ago (a backlog on a loaded host). It is
        counted and not acted on, so the watchdog measures the age of the data, not of the message.
        """
        error = self.validate(cmd)
        if error:
            self.counters.rejected += 1
            self.counters.last_error = error
            return False
        if seq - cmd.seq >= self.watchdog_ticks:
            self.counters.stale += 1
            return False
        return True

    def accel(self, cmd: SpeedJ) -> float:
        return min(float(cmd.a), self.accel_max)

    def accepted(self, cmd: SpeedJ, seq: int) -> None:
        """The robot acted on cmd at tick seq."""
        self.last_cmd_seq = seq
        self.expires_seq = seq + max(1, math.ceil(cmd.t / self.dt - 1e-9)) if cmd.t > 0.0 else math.inf
        self.counters.accepted += 1

    def due_stop(self, seq: int) -> tuple[bool, bool]:
        """(stop, starved) at tick seq: stop when t ran out or the watchdog tripped (starved)."""
        starved = seq - self.last_cmd_seq >= self.watchdog_ticks
        return starved or seq >= self.expires_seq, starved


class StopLatch:
    """A UR's protective stop: it latches at once, and unlocking is refused for robot.unlock_delay_s."""

    def __init__(self, robot: RobotConfig) -> None:
        self.delay_s = robot.unlock_delay_s
        self.latched = False
        self.since_s = -math.inf

    def latch(self, t: float) -> None:
        if not self.latched:
            self.latched, self.since_s = True, t

    def too_early(self, t: float) -> bool:
        return t - self.since_s < self.delay_s - 1e-9


def robot_state(timestamp: float, seq: int, q, qd, pose, speed, force, robot_mode: int = ROBOT_MODE_RUNNING,
                codes: SafetyCodes = NORMAL, latched: bool = False) -> RobotState:  # fmt: skip
    """state(k) with RTDE's field names. While only our latch holds (the robot's own codes still
    allow motion), the state reports a protective stop; a stop of the robot's own shows as it is."""
    moving = codes.safety_mode in MOVING_SAFETY_MODES
    mode, bits, runtime = PROTECTIVE_STOPPED if latched and moving else codes
    # positional, in RobotState's field order (a keyword call costs ~0.5 us more, once a tick)
    return RobotState(timestamp, seq, q, qd, pose, speed, force, robot_mode, mode, bits, runtime)
