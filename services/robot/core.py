"""The stand-in's RTDE-like joint-velocity interface as a step core: speedj, stops, watchdog, state."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from upaa.common import faults
from upaa.common.config import Config
from upaa.common.wire.messages import RobotState, SpeedJ
from upaa.services.robot.contract import SpeedjContract, SpeedjCounters, StopLatch, robot_state
from upaa.services.robot.sim.plant import Plant


class RtdeCore:
    """A simulated plant driven as a UR drives its arm (the contract in contract.py):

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
        self.counters = SpeedjCounters()
        self.contract = SpeedjContract(self.n, plant.qd_max, cfg.robot, self.counters)
        # state.timestamp, RTDE's time since the controller started [s]: the simulated time t,
        # unless a realtime shell sets a clock (then the measured time at each tick)
        self.clock: Callable[[], float] | None = None
        specs = cfg.scenario.faults
        self.fault_nan, self.fault_bias = (
            faults.schedule(specs, "robot.nonfinite_state"),
            faults.schedule(specs, "ft.bias"),
        )
        self.fault_stop = faults.schedule(specs, "robot.protective_stop")
        self.fault_lost = faults.schedule(specs, "robot.lost_speedj")
        self.fault_overspeed, self.fault_leak = (
            faults.schedule(specs, "robot.overspeed"),
            faults.schedule(specs, "robot.power_leak"),
        )
        self.reset()

    @property
    def protective(self) -> bool:
        return self.latch.latched

    def reset(self) -> RobotState:
        self.t = 0.0
        self.seq = 0
        self.qd_cmd = np.zeros(self.n)  # the profile's current joint velocity [rad/s]
        self.qd_target = np.zeros(self.n)
        self.accel = self.cfg.robot.protective_stop_decel
        self.contract.forget()
        self.latch = StopLatch(self.cfg.robot)
        self.leak_qd: np.ndarray | None = None  # robot.power_leak: the joint velocities the stuck servo keeps
        self.reading = self.plant.reset()
        return self.state()

    # -- commands -----------------------------------------------------------------------------
    def speedj(self, cmd: SpeedJ) -> bool:
        """Accept a valid command; reject (and count) anything malformed or past the limits."""
        if not self.contract.admit(cmd, self.seq):
            return False
        if self.protective:
            self.counters.ignored += 1
            return False
        self.qd_target = self._injected(np.asarray(cmd.qd, dtype=float).copy())
        self.accel = self.contract.accel(cmd)
        self.contract.accepted(cmd, self.seq)
        return True

    def _injected(self, qd: np.ndarray) -> np.ndarray:
        """The command as a faulty servo executes it (robot.overspeed, robot.power_leak; docs/faults.md)."""
        if faults.active(self.fault_overspeed, self.t):
            qd[0] = faults.OVERSPEED  # joint 0 runs away: the IK's correction cannot reach it
        if faults.active(self.fault_leak, self.t):
            if self.leak_qd is None:  # stuck at the motion it had, at LEAK_SPEED_M_S
                speed = float(np.linalg.norm(self.reading.tcp_speed[:3]))
                self.leak_qd = self.reading.qd * (faults.LEAK_SPEED_M_S / speed) if speed > 1e-3 else None
            qd = qd if self.leak_qd is None else self.leak_qd.copy()
        return qd

    def speed_stop(self, a: float | None = None) -> None:
        if self.protective:
            return  # a latched stop keeps its fixed deceleration
        self.qd_target = np.zeros(self.n)
        self.accel = min(a if a and a > 0 else self.cfg.robot.protective_stop_decel, self.cfg.robot.accel_max)

    def protective_stop(self) -> None:
        self.latch.latch(self.t)
        self._stop()  # at the fixed deceleration, never the last speedj's a

    def unlock_protective_stop(self) -> bool:
        """Refused for unlock_delay_s after the stop, and while still moving, as on a UR."""
        if not self.protective or self.latch.too_early(self.t) or (self.qd_cmd != 0.0).any():
            return False
        self.latch.latched = False
        self.contract.forget()
        return True

    def _stop(self) -> None:
        self.qd_target = np.zeros(self.n)
        self.accel = self.cfg.robot.protective_stop_decel

    # -- one tick -----------------------------------------------------------------------------
    def tick(self, cmd: SpeedJ | None, enabled: bool, veto: bool) -> RobotState:
        """Apply what arrived, then advance the plant by one period and return the new state.

        enabled: the supervisor's heartbeat is fresh and the system is RUNNING. Otherwise the
        robot holds position and ignores speedj. veto: a latched veto, obeyed at once.
        """
        if veto or faults.active(self.fault_stop, self.t):
            self.protective_stop()
        if faults.active(self.fault_lost, self.t):
            cmd = None  # robot.lost_speedj: it never arrived
        if cmd is not None:
            if enabled:
                self.speedj(cmd)
            else:
                self.counters.ignored += 1
        if not enabled and not self.protective:
            self._stop()
        self._watchdog()
        self._ramp()
        self.reading = self.plant.step(self.qd_cmd, self.dt, self.t)
        self.seq += 1
        self.t = self.seq * self.dt
        return self.state()

    def _watchdog(self) -> None:
        """A stop at the fixed deceleration when speedj's t ran out or no command came for watchdog_ms."""
        stop, starved = self.contract.due_stop(self.seq)
        if stop and (self.qd_target != 0.0).any():
            self._stop()
            self.counters.watchdog_stops += int(starved)  # an expired t is a normal end, not a watchdog trip

    def _ramp(self) -> None:
        """Move qd_cmd towards qd_target with the leading axis at accel (others in proportion)."""
        delta = self.qd_target - self.qd_cmd
        lead = max(map(abs, delta.tolist()), default=0.0)  # as np.abs(delta).max() for finite qd
        step = self.accel * self.dt
        self.qd_cmd = self.qd_target.copy() if lead <= step else self.qd_cmd + delta * (step / lead)

    def state(self) -> RobotState:
        r = self.reading
        t = self.t if self.clock is None else self.clock()
        force = r.tcp_force
        if faults.active(self.fault_bias, self.t):
            force = force + np.r_[np.full(3, faults.FT_BIAS_N), np.zeros(3)]
        if faults.active(self.fault_nan, self.t):
            force = np.full(6, np.nan)
        return robot_state(t, self.seq, r.q, r.qd, r.tcp_pose, r.tcp_speed, force, latched=self.protective)
