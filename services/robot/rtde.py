"""The RTDE-like joint-velocity interface as a step core: speedj, stops, watchdog and state codes."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common import types as T
from common.config import Config
from common.types import RobotState, SpeedJ
from services.robot.plant import Plant, PlantReading


@dataclass
class RtdeCounters:
    accepted: int = 0
    rejected: int = 0  # malformed or out-of-limit commands
    ignored: int = 0  # well-formed commands while not enabled (not running, stale, vetoed)
    watchdog_stops: int = 0
    last_error: str = ""


class RtdeCore:
    """speedj semantics as URScript gives them (reference/UR10E.md):

    - speedj(qd, a, t): ramp the joint velocities linearly, the leading axis at `a` [rad/s^2],
      to qd and hold it; with t > 0 the command expires after t seconds;
    - speed_stop(a): ramp to zero at a;
    - protective_stop(): latched, ramps to zero at the fixed robot.protective_stop_decel;
      unlock_protective_stop() is refused for robot.unlock_delay_s after the stop;
    - the watchdog: no accepted command for robot.watchdog_ms brings a controlled stop.
    """

    def __init__(self, plant: Plant, cfg: Config) -> None:
        self.plant, self.cfg = plant, cfg
        self.dt = cfg.robot.dt_s
        self.n = plant.n_joints
        # Timing is counted in whole ticks: summed float seconds made the watchdog trip after 10 or
        # 11 ticks depending on when the command came. 20 ms = 10 ticks at 500 Hz.
        self.watchdog_ticks = max(1, math.ceil(cfg.robot.watchdog_ms * 1e-3 / self.dt - 1e-9))
        self.counters = RtdeCounters()
        # state.timestamp, RTDE's time since the controller started [s]: the simulated time t,
        # unless a realtime shell sets a clock (then the measured time at each tick)
        self.clock: Callable[[], float] | None = None
        self.reset()

    def reset(self) -> RobotState:
        self.t = 0.0
        self.seq = 0
        self.qd_cmd = np.zeros(self.n)  # the profile's current joint velocity [rad/s]
        self.qd_target = np.zeros(self.n)
        self.accel = self.cfg.robot.protective_stop_decel
        self.last_cmd_seq: float = -math.inf  # tick of the last accepted command
        self.expires_seq: float = math.inf  # first tick after a speedj with t > 0 ran out
        self.protective = False
        self.stop_t = -math.inf
        self.reading = self.plant.reset()
        return self.state()

    # -- commands -----------------------------------------------------------------------------
    def speedj(self, cmd: SpeedJ) -> bool:
        """Accept a valid command; reject (and count) anything malformed or past the limits."""
        error = self._validate(cmd)
        if error:
            self.counters.rejected += 1
            self.counters.last_error = error
            return False
        if self.protective:
            self.counters.ignored += 1
            return False
        self.qd_target = np.asarray(cmd.qd, dtype=float).copy()
        self.accel = min(float(cmd.a), self.cfg.robot.accel_max)
        self.last_cmd_seq = self.seq
        self.expires_seq = self.seq + max(1, math.ceil(cmd.t / self.dt - 1e-9)) if cmd.t > 0.0 else math.inf
        self.counters.accepted += 1
        return True

    def speed_stop(self, a: float | None = None) -> None:
        if self.protective:
            return  # a latched stop keeps its fixed deceleration
        self.qd_target = np.zeros(self.n)
        self.accel = min(a if a and a > 0 else self.cfg.robot.protective_stop_decel, self.cfg.robot.accel_max)

    def protective_stop(self) -> None:
        if not self.protective:
            self.protective = True
            self.stop_t = self.t
        self.qd_target = np.zeros(self.n)
        self.accel = self.cfg.robot.protective_stop_decel  # fixed, never the last speedj's a

    def unlock_protective_stop(self) -> bool:
        """Refused for unlock_delay_s after the stop, and while still moving, as on a UR."""
        early = self.t - self.stop_t < self.cfg.robot.unlock_delay_s - 1e-9
        if not self.protective or early or np.any(self.qd_cmd != 0.0):
            return False
        self.protective = False
        self.last_cmd_seq = -math.inf
        return True

    def _validate(self, cmd: SpeedJ) -> str:
        try:
            qd = np.asarray(cmd.qd, dtype=float)
            a, t = float(cmd.a), float(cmd.t)
        except (TypeError, ValueError):
            return "speedj has non-numeric values"
        if qd.shape != (self.n,):
            return f"speedj qd must have {self.n} values, got shape {qd.shape}"
        if not (np.all(np.isfinite(qd)) and math.isfinite(a) and math.isfinite(t)):
            return "speedj has non-finite values"
        if np.any(np.abs(qd) > self.plant.qd_max + 1e-9):
            return "speedj qd exceeds the joint speed limits"
        if not 0.0 < a <= self.cfg.robot.accel_max:
            return f"speedj a must be in (0, {self.cfg.robot.accel_max}] rad/s^2, got {a}"
        if t < 0.0:
            return "speedj t must be >= 0"
        return ""

    # -- one tick -----------------------------------------------------------------------------
    def tick(self, cmd: SpeedJ | None, enabled: bool, veto: bool) -> RobotState:
        """Apply what arrived, then advance the plant by one period and return the new state.

        enabled: the supervisor's heartbeat is fresh and the system is RUNNING. Otherwise the
        robot holds position and ignores speedj. veto: a latched veto, obeyed at once.
        """
        if veto:
            self.protective_stop()
        if cmd is not None:
            if enabled:
                self.speedj(cmd)
            else:
                self.counters.ignored += 1
        if not enabled and not self.protective:
            self.qd_target = np.zeros(self.n)
            self.accel = self.cfg.robot.protective_stop_decel
        self._watchdog()
        self._ramp()
        self.reading = self.plant.step(self.qd_cmd, self.dt, self.t)
        self.seq += 1
        self.t = self.seq * self.dt
        return self.state()

    def _watchdog(self) -> None:
        """A stop at the fixed deceleration when speedj's t ran out or no command came for watchdog_ms."""
        starved = self.seq - self.last_cmd_seq >= self.watchdog_ticks
        if (starved or self.seq >= self.expires_seq) and np.any(self.qd_target != 0.0):
            self.qd_target = np.zeros(self.n)
            self.accel = self.cfg.robot.protective_stop_decel
            self.counters.watchdog_stops += int(starved)  # an expired t is a normal end, not a watchdog trip

    def _ramp(self) -> None:
        """Move qd_cmd towards qd_target with the leading axis at accel (others in proportion)."""
        delta = self.qd_target - self.qd_cmd
        lead = float(np.max(np.abs(delta))) if self.n else 0.0
        step = self.accel * self.dt
        self.qd_cmd = self.qd_target.copy() if lead <= step else self.qd_cmd + delta * (step / lead)

    def state(self) -> RobotState:
        r: PlantReading = self.reading
        mode, bits, runtime = T.PROTECTIVE_STOPPED if self.protective else T.NORMAL
        return RobotState(
            timestamp=self.t if self.clock is None else self.clock(),
            seq=self.seq,
            actual_q=r.q,
            actual_qd=r.qd,
            actual_TCP_pose=r.tcp_pose,
            actual_TCP_speed=r.tcp_speed,
            actual_TCP_force=r.tcp_force,
            robot_mode=T.ROBOT_MODE_RUNNING,
            safety_mode=mode,
            safety_status_bits=bits,
            runtime_state=runtime,
        )
