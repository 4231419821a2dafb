"""The supervisor's step function: the authoritative tank, the approved limits, the checks and the veto."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from upaa.common import faults
from upaa.common.config import Config
from upaa.common.law import tank
from upaa.common.law.floats import clip, dot  # numpy's clip and 3-vector dot, bit for bit
from upaa.common.params import LiveParams
from upaa.common.tick import M_AXES, initial_limits
from upaa.common.wire.messages import SAFETY_MODE_NORMAL, Lifecycle, Limits, PPlus, RobotState, Telemetry
from upaa.services.supervisor.holds import Holds, Verdict

HISTORY = 256  # limits kept to check which ones a telemetry message used


class SupervisorInputs(NamedTuple):
    """What the shell gathered for tick k; None means nothing new arrived."""

    telemetry: Telemetry | None
    state: RobotState | None
    p_plus: PPlus | None  # newest estimator output (p_plus(k-1) in the tick contract)
    kill: bool = False
    reset: bool = False
    stale: frozenset[str] = frozenset()  # inputs the shell found stale ("state", "telemetry", "heartbeat")
    estimator_stale: bool = False
    stale_age_ms: float = 0.0  # how long the stalest of them has been silent [ms]
    now_s: float | None = None  # the shell's clock [s]; None: tick time k * dt (lockstep, in process)


class SupervisorCore:
    """Integrates the tank from telemetry, approves p_plus, runs the checks, latches the veto."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.dt = cfg.robot.dt_s
        first = initial_limits(cfg)
        self.tank_energy_j, self.alpha, self.phi = first.tank_energy_j, first.alpha, first.phi
        self.p_plus_initial = first.p_plus_w
        self.p_plus = self.p_plus_initial.copy()
        self.p_plus_sum_w = float(self.p_plus.sum())  # the measured-power check's bound: set with p_plus
        self.lifecycle = Lifecycle.INIT
        self.countdown = 0
        self.veto_reason = ""
        self.veto_tick = -1
        self.vetoes: list[tuple[int, str]] = []  # (tick, reason) of every latch
        self.reset_ticks: list[int] = []  # the tick of every granted reset
        self.tank_min_j = self.tank_energy_j
        self._drawn_j = 0.0
        self._stored_j = 0.0
        self._last_tel_seq = -1
        self._last_state_seq = -1
        self._consecutive = False  # this telemetry directly follows the previous one
        self._drawn_delta_j = 0.0  # energy the last telemetry says it drew
        self._energy_gap_j = 0.0  # expected minus reported drawn energy, summed over consecutive telemetry
        self._offered_delta_j = 0.0  # energy the last telemetry says it offered the tank
        self._offered_excess_j = 0.0  # offered beyond what its own numbers allow, summed (never below 0)
        self._counter_fell = False  # the last telemetry's cumulative drawn_j or stored_j fell
        self._ft_silent = False  # the newest telemetry reports the F/T source silent
        self.reset_refused = ""  # the check that refused the last reset, "" when it was granted
        self.reset_refused_tick = -1  # the tick of that refusal
        self._reset_until_s: float | None = None  # a reset waiting out a stale input, until then
        self._floor_breach = False
        self._estimator_silent_s = 0.0
        self._p_plus_hold = self.p_plus  # p_plus is replaced, never changed in place: no copy is needed
        self._history = [[0.0] * M_AXES for _ in range(HISTORY)]  # p_plus(k) of limits(k), per slot
        self._history_seq = [-1] * HISTORY
        s = cfg.supervisor
        self._power_a = 1.0 - math.exp(-self.dt / s.power_filter_s) if s.power_filter_s > 0 else 1.0
        self.measured_power_w = 0.0  # low-passed -F.v: what the robot puts into the world
        self.holds = Holds(s)
        self.now_s = 0.0
        self._ft_stale_since_s: float | None = None  # when telemetry began to report a silent F/T source
        self.params = LiveParams(cfg, "supervisor")  # p_min, p_max and the limits, at tick boundaries
        self.fault_stale_state = faults.schedule(cfg.scenario.faults, "supervisor.stale_state")
        self._vectors_of: RobotState | None = None  # the state _state_vectors were taken from
        self._state_vectors: tuple | None = None  # filled from the first state

    @property
    def vetoed(self) -> bool:
        return bool(self.veto_reason)

    def arm(self) -> None:
        """All services are READY: arm, then run once the F/T tare window has passed."""
        if self.lifecycle in (Lifecycle.INIT, Lifecycle.READY):
            self._arm(self.cfg.ft.tare_ticks)

    def step(self, k: int, inp: SupervisorInputs) -> Limits:
        self.now_s = k * self.dt if inp.now_s is None else inp.now_s
        changed = self.params.step(k, self.p_plus)
        if changed is not None:
            self.cfg = changed
        if inp.telemetry is not None:
            self._integrate(inp.telemetry)
        self._approve_p_plus(inp)
        if inp.state is not None:
            self._filter_power(inp.state)
            self._last_state_seq = inp.state.seq
        reason = self._check(inp) or self._grade_staleness(k, inp)
        blocker = (reason or self._still_failing(inp)) if self.vetoed else ""
        if reason and not self.vetoed:
            self._latch(k, reason)
        elif self.vetoed and (inp.reset or self._reset_until_s is not None):
            self._decide_reset(k, blocker, inp.reset)
        self._advance_lifecycle(inp)
        # positional, in Limits' field order (a keyword call costs ~0.7 us more, once a tick)
        limits = Limits(
            k, self.p_plus.copy(), self.alpha, self.phi, self.tank_energy_j, self.lifecycle,
            self.vetoed, self.veto_reason, self.holds.cause() if self.lifecycle == Lifecycle.HOLD else "",
            len(self.holds.done) + self.holds.active,
            min(self._last_state_seq, self._last_tel_seq),  # basis_seq: how old, in robot ticks
        )  # fmt: skip
        self._history[k % HISTORY] = self.p_plus.tolist()
        self._history_seq[k % HISTORY] = k
        return limits

    def _decide_reset(self, k: int, blocker: str, asked: bool) -> None:
        """A reset is granted at a tick where no check fails. One that meets a stale input waits for it
        to be fresh for up to supervisor.hold_max_ms, the gap a HOLD rides through (a stall of the
        host); any other failing check, or the wait running out, refuses it."""
        if asked:
            self._reset_until_s = self.now_s + 1e-3 * self.cfg.supervisor.hold_max_ms
        if blocker.startswith("stale_") and self.now_s < self._reset_until_s:
            return
        self._reset_until_s = None
        if blocker:
            self.reset_refused, self.reset_refused_tick = blocker, k
            return
        self.reset_refused = ""
        self.veto_reason, self._energy_gap_j, self._offered_excess_j = "", 0.0, 0.0
        self.reset_ticks.append(k)
        self._arm(self.cfg.ft.tare_ticks)

    def _arm(self, countdown: int) -> None:
        self.lifecycle, self.countdown = Lifecycle.ARMED, countdown

    def _grade_staleness(self, k: int, inp: SupervisorInputs) -> str:
        """RUNNING or in HOLD: a stale input holds; fresh again for resume_ticks, it re-arms; too long or
        too often, it latches its stale_* veto. Before RUNNING staleness is not checked."""
        if self.vetoed or self.lifecycle not in (Lifecycle.RUNNING, Lifecycle.HOLD):
            return ""
        cause, age_ms = self._stale_input(inp)
        stalled_s = faults.since(self.fault_stale_state, k * self.dt)
        if not cause and stalled_s is not None:  # supervisor.stale_state: silent since the window began
            cause, age_ms = "state", 1e3 * stalled_s + self.cfg.supervisor.heartbeat_timeout_ms
        verdict = self.holds.step(k, cause, age_ms, self.now_s)
        if verdict is Verdict.LATCH:
            return "stale_" + cause
        if verdict is Verdict.HOLD:
            self.lifecycle = Lifecycle.HOLD
        elif verdict is Verdict.RESUME:
            self._arm(2)  # HOLD -> one ARMED tick -> RUNNING; the controller re-anchors while not RUNNING
        return ""

    def _stale_input(self, inp: SupervisorInputs) -> tuple[str, float]:
        """(the stale input, how long it has been silent [ms]), or ("", 0.0) when all are fresh."""
        tel = inp.telemetry
        if tel is not None and not tel.ft_stale:
            self._ft_stale_since_s = None
        elif tel is not None and self._ft_stale_since_s is None:
            self._ft_stale_since_s = self.now_s
        if inp.stale:
            return sorted(inp.stale)[0], inp.stale_age_ms
        if self._ft_stale_since_s is not None:  # the controller saw the F/T source silent for timeout_ms
            return "ft", 1e3 * (self.now_s - self._ft_stale_since_s) + self.cfg.ft.timeout_ms
        return "", 0.0

    def _still_failing(self, inp: SupervisorInputs) -> str:
        """While vetoed: the check that refuses a reset. A stale input, a silent F/T source, or a failing
        state check; the robot's protective stop is the veto's own doing (ARMED waits for its release)."""
        if inp.telemetry is not None:
            self._ft_silent = inp.telemetry.ft_stale
        if inp.stale:
            return "stale_" + sorted(inp.stale)[0]
        reason = self._check_state(inp.state, own_stop=True) if inp.state is not None else ""
        return reason or ("stale_ft" if self._ft_silent else "")

    def _latch(self, k: int, reason: str) -> None:
        self.veto_reason, self.veto_tick = reason, k
        self.vetoes.append((k, reason))
        self.lifecycle = Lifecycle.STOPPED
        self.holds.end(self.now_s)  # a hold in progress ends with the veto

    def _advance_lifecycle(self, inp: SupervisorInputs) -> None:
        """ARMED counts down to RUNNING only while every input is fresh and the robot reports a normal
        safety mode (so RUNNING never begins on a silent robot or controller)."""
        st = inp.state
        robot_ok = st is None or st.safety_mode == SAFETY_MODE_NORMAL
        if self.lifecycle == Lifecycle.ARMED and robot_ok and not inp.stale:
            self.countdown -= 1
            if self.countdown <= 0:
                self.lifecycle = Lifecycle.RUNNING

    def _integrate(self, tel: Telemetry) -> None:
        """Tank (14)-(20) from the cumulative energies: a lost message loses nothing."""
        drawn_j, offered_j = tel.drawn_j - self._drawn_j, tel.stored_j - self._stored_j
        self._counter_fell = drawn_j < 0.0 or offered_j < 0.0  # both are cumulative: they never fall
        flows = tank.TankFlows(max(drawn_j, 0.0), max(offered_j, 0.0))  # a falling counter refills nothing
        self._drawn_j, self._stored_j = tel.drawn_j, tel.stored_j
        self._consecutive, self._last_tel_seq = tel.seq == self._last_tel_seq + 1, tel.seq
        self._drawn_delta_j, self._offered_delta_j = flows.drawn_j, flows.offered_j
        floor_j = self.cfg.tank.t_min_j - self.cfg.supervisor.energy_tolerance_j
        self._floor_breach = self.tank_energy_j - flows.drawn_j < floor_j
        step = tank.apply_flows(self.tank_energy_j, flows, self.cfg.tank)
        self.tank_energy_j, self.alpha, self.phi = step.tank_energy_j, step.alpha, step.phi
        self.tank_min_j = min(self.tank_min_j, self.tank_energy_j)

    def _approve_p_plus(self, inp: SupervisorInputs) -> None:
        """Clamp the estimate to [p_min, p_max]; hold, then decay to p_plus_initial if it is lost."""
        c, s = self.cfg.controller, self.cfg.supervisor
        if inp.p_plus is not None and not inp.estimator_stale:
            self._estimator_silent_s = 0.0
            estimate = np.asarray(inp.p_plus.p_plus_w, dtype=float).tolist()
            approved = [clip(v, c.p_min, c.p_max) for v in estimate]
            self.p_plus = self._p_plus_hold = np.array(approved)
            self.p_plus_sum_w = 0.0
            for v in approved:  # in index order, as numpy sums a 3-vector (a -0.0 total reads +0.0)
                self.p_plus_sum_w += v
            return
        self._estimator_silent_s += self.dt
        decay_s = self._estimator_silent_s - s.estimator_hold_s
        if decay_s > 0.0:
            w = math.exp(-decay_s / s.estimator_decay_s)
            self.p_plus = np.clip(
                self.p_plus_initial + w * (self._p_plus_hold - self.p_plus_initial), c.p_min, c.p_max
            )
            self.p_plus_sum_w = float(self.p_plus.sum())

    def estimator_fallback(self) -> bool:
        """The estimator is missing: p_plus is being held, then decayed to p_plus_initial."""
        return self._estimator_silent_s > 0.0

    def _check(self, inp: SupervisorInputs) -> str:
        """The first failed check that latches at once (staleness is graded apart), or "" when clear."""
        if inp.kill:
            return "kill"
        tel, st = inp.telemetry, inp.state
        if tel is not None and self.lifecycle == Lifecycle.RUNNING and tel.running:
            reason = self._check_telemetry(tel)
            if reason:
                return reason
        if st is not None and self.lifecycle in (Lifecycle.RUNNING, Lifecycle.HOLD):
            return self._check_state(st)
        return ""

    def _check_telemetry(self, tel: Telemetry) -> str:
        s = self.cfg.supervisor
        if self._floor_breach:
            return "tank_floor"
        # per axis in floats, numpy's operations in its order (common/law/floats.py)
        xdot, gamma_star, w_bar = tel.xdot.tolist(), tel.gamma_star.tolist(), tel.w_bar.tolist()
        terms = [x * g * w for x, g, w in zip(xdot, gamma_star, w_bar, strict=True)]
        slot = tel.limits_seq % HISTORY
        if self._history_seq[slot] != tel.limits_seq:
            return "unknown_limits_seq"
        tol = s.valve_tolerance_w
        for a, p in zip(terms, self._history[slot], strict=True):  # p_plus(k-1) of those limits
            if a > p + tol + 1e-12 * abs(a):
                return "valve"
        # the applied (> 0) and the braking (< 0) power terms, each summed in index order from 0, as
        # np.sum(where=...) adds a 3-vector (a NaN term is in neither)
        applied_w, braking_w = 0, 0
        for a in terms:
            if a > 0.0:
                applied_w += a
            elif a < 0.0:
                braking_w += a
        expected_j = self.dt * float(applied_w)
        # summed while the telemetry is consecutive, so that a small steady under-report adds up
        self._energy_gap_j = (
            self._energy_gap_j + expected_j - self._drawn_delta_j if self._consecutive else 0.0
        )
        if abs(self._energy_gap_j) > s.energy_tolerance_j:
            return "energy_mismatch"  # its cumulative energy disagrees with its own numbers
        # eq. (20) with phi <= 1: it may offer at most dt (eta d + braking power); an excess, summed
        # while consecutive (an honest tick only lowers it), would refill the tank from nothing
        offered_max_j = self.dt * (self.cfg.controller.eta * tel.d - float(braking_w))
        excess_j = (
            self._offered_excess_j + self._offered_delta_j - offered_max_j if self._consecutive else 0.0
        )
        self._offered_excess_j = max(excess_j, 0.0)
        if self._counter_fell or self._offered_excess_j > s.energy_tolerance_j:
            return "energy_mismatch"
        return ""

    def _vectors(self, st: RobotState) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The TCP's (force, speed, position) of st as float 3-tuples, taken once for every check of it."""
        if st is not self._vectors_of:
            (fx, fy, fz, *_), (vx, vy, vz, *_) = st.actual_TCP_force.tolist(), st.actual_TCP_speed.tolist()
            x, y, z, *_ = st.actual_TCP_pose.tolist()
            self._vectors_of, self._state_vectors = st, ((fx, fy, fz), (vx, vy, vz), (x, y, z))
        return self._state_vectors

    def _filter_power(self, st: RobotState) -> None:
        """Low-pass -F.v from every finite state, in every lifecycle, so a reset sees the robot at rest."""
        force, speed, _ = self._vectors(st)
        if all(map(math.isfinite, force + speed)):
            self.measured_power_w += self._power_a * (-dot(force, speed) - self.measured_power_w)

    def _check_state(self, st: RobotState, own_stop: bool = False) -> str:
        """own_stop: the robot's protective stop is the latched veto's, not a failure of its own."""
        s = self.cfg.supervisor
        force, speed, (x, y, z) = self._vectors(st)
        if not all(map(math.isfinite, (*force, *speed, x, y, z))):
            return "nonfinite_state"
        if st.safety_mode != SAFETY_MODE_NORMAL and not own_stop:
            return "robot_protective_stop"  # the robot stopped itself (a Stop, its own limits)
        if self.measured_power_w > self.p_plus_sum_w + s.power_margin_w:
            return "measured_power"  # F.v the robot puts into the world, independent of telemetry
        if math.sqrt(dot(speed, speed)) > s.tcp_speed_max:
            return "tcp_speed"
        if math.sqrt(dot(force, force)) > s.contact_force_max_n:
            return "contact_force"
        (x0, y0, z0), (x1, y1, z1) = s.workspace_min, s.workspace_max
        if x < x0 or y < y0 or z < z0 or x > x1 or y > y1 or z > z1:
            return "workspace"
        return ""
