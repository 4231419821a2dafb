"""The controller's step function: state(k) and limits(k-1) in, speedj(k) and telemetry(k) out."""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np

from upaa.common import faults
from upaa.common.config import Config
from upaa.common.law import adaptation, admittance, compiled
from upaa.common.law.ft_filter import FtFilter
from upaa.common.law.reference import reference_at
from upaa.common.model import ik, kinematics
from upaa.common.model.kinematics import KinState
from upaa.common.params import LiveParams
from upaa.common.tick import M_AXES, axes
from upaa.common.wire.messages import Lifecycle, Limits, RobotState, SpeedJ, Telemetry


class Kinematics(Protocol):
    n: int  # joints: the length of state.actual_q

    def evaluate(self, q: np.ndarray) -> KinState: ...


class IkSolver(Protocol):
    def __call__(
        self, st: KinState, v_des: np.ndarray, p_des: np.ndarray, r_des: np.ndarray
    ) -> np.ndarray: ...


class ControllerOutput(NamedTuple):
    speedj: SpeedJ
    telemetry: Telemetry


class TareOutcome(NamedTuple):
    """How a `upaa tare` ended: at which tick, whether the new tare is in place, and why not."""

    tick: int
    accepted: bool
    reason: str  # "" when accepted
    bias_n: tuple[float, ...]  # the tare subtracted from the F/T wrench after it [N]


RUNNING_REFUSAL = (
    "the run is under way (RUNNING, or a HOLD it resumes from by itself): tare while vetoed (upaa kill) "
    "or before the run"
)
SILENT_REFUSAL = (
    "the F/T source stayed silent longer than supervisor.hold_max_ms in the tare window: the old tare stays"
)
SILENT_AT_ONCE = "the F/T source is silent: nothing to tare on"


class ControllerCore:
    """Adaptive admittance (eqs. 2, 5-8, 23) behind the power valves (19-21) the supervisor approved.

    standard, vaa and upaa are the same core with cfg.controller.adaptation set to none, eq6 or
    eq23; eq. (22) runs in the estimator and reaches this core through limits.p_plus_w.
    """

    def __init__(self, cfg: Config, kin: Kinematics, ik: IkSolver) -> None:
        c = cfg.controller
        self.cfg, self.kin, self.ik = cfg, kin, ik
        self.dt = cfg.robot.dt_s
        self.mass = axes(c.mass_kg).tolist()
        self.gains = adaptation_gains(c)
        self.ft = FtFilter(M_AXES, cfg.ft.filter_hz, self.dt, cfg.ft.tare_ticks)
        self.law = compiled.law_constants(self.ft.a, c, self.dt, self.mass, self.gains)
        self.kp = np.array(self.gains.kp0)
        self.w_ff = np.zeros(M_AXES)
        self.adm = admittance.AdmittanceState(np.zeros(M_AXES), np.zeros(M_AXES))
        self.origin = np.zeros(M_AXES)  # x_d(0): the task starts where the tool was
        self.r_des = np.eye(3)  # orientation held by the IK
        self.tau = 0.0  # task clock [s]: stands still unless running and tracking
        self.started = False
        self.drawn_j = 0.0
        self.stored_j = 0.0
        specs = cfg.scenario.faults
        self.fault_exceed = faults.schedule(specs, "controller.exceed_valve")
        self.fault_underreport = faults.schedule(specs, "controller.underreport_energy")
        self.fault_stale = faults.schedule(specs, "controller.stale_limits")
        self.fault_alpha = faults.schedule(specs, "controller.ignore_alpha")
        self.tare_requests = 0  # raised by the shell for each `upaa tare`; taken at the next tick
        self._tares_taken = 0
        self.tare_outcome: TareOutcome | None = None
        self.params = LiveParams(cfg, "controller")  # `upaa param set` and --param-at, at tick boundaries
        self.param_tick = -1  # the tick of the newest live parameter change
        self.reanchors = 0  # RUNNING ticks on which the arm had not followed (max_track_err_m)
        self.resuming = False  # in a HOLD, or re-arming from one: the run goes on by itself
        self._tare_silent_ticks = 0  # consecutive ticks of a silent F/T source in a tare window

    @classmethod
    def for_robot(cls, cfg: Config) -> ControllerCore:
        """The core with the kinematics and IK of robot.env's robot (pinocchio for the UR10e)."""
        kin = kinematics.for_env(cfg.robot.env)
        return cls(cfg, kin, ik.solver(kin, cfg.controller))

    def configure(self, cfg: Config) -> None:
        """Live parameters for this tick on: the gains, the F/T cut-off, and task.speed from where x_d is
        (the origin moves so that x_d stays put; xdot_d follows the ramped speed)."""
        if cfg.task != self.cfg.task:
            was, now = (
                reference_at(self.cfg.task, self.origin, self.tau),
                reference_at(cfg.task, self.origin, self.tau),
            )
            self.origin = self.origin + np.subtract(was.x_d, now.x_d)
        self.cfg, self.gains, self.param_tick = cfg, adaptation_gains(cfg.controller), self.params.param_tick
        self.ft.set_cutoff(cfg.ft.filter_hz, self.dt)
        self.law = compiled.law_constants(self.ft.a, cfg.controller, self.dt, self.mass, self.gains)

    def anchor(self, p_meas: np.ndarray, r_meas: np.ndarray) -> None:
        """Re-anchor the admittance to the measured pose with zero velocity; x_d restarts there."""
        x_d = reference_at(self.cfg.task, self.origin, self.tau).x_d
        self.origin = self.origin + (p_meas - x_d)
        self.adm = admittance.AdmittanceState(p_meas.copy(), np.zeros(M_AXES))
        if not self.started:
            self.r_des = r_meas.copy()

    def step(self, state: RobotState, limits: Limits, ft_stale: bool = False) -> ControllerOutput:
        """One tick; with ft_stale (the F/T source went silent) it freezes as when not running."""
        changed = self.params.step(state.seq)
        if changed is not None:
            self.configure(changed)
        w_meas = state.actual_TCP_force[:M_AXES]
        running = limits.lifecycle == Lifecycle.RUNNING and not limits.veto and not ft_stale
        active = limits.lifecycle in (Lifecycle.RUNNING, Lifecycle.HOLD) and not limits.veto
        if active or limits.veto:
            self.resuming = active and limits.lifecycle == Lifecycle.HOLD
        if self.tare_requests != self._tares_taken:
            self._tares_taken = self.tare_requests
            self._begin_tare(state.seq, active or self.resuming, ft_stale)
        if self.ft.retaring:
            self._tare_through_silence(state.seq, ft_stale)
        st = self.kin.evaluate(state.actual_q)  # the measured pose and the IK's Jacobian, once a tick
        if not running:
            out = self._hold(state, limits, st, w_meas, ft_stale)
            return out._replace(telemetry=out.telemetry._replace(ft_stale=ft_stale)) if ft_stale else out
        if not self.started:
            self.started = True
            self.ft.reset_output()
        if self.ft.retaring:  # RUNNING came before the window was full
            self.ft.abort_retare()
            self._end_tare(
                state.seq, "RUNNING began before ft.tare_ticks samples were taken: the old tare stays"
            )
        self._keep_track(st.p)
        return self._run(state, limits, w_meas, st)

    def _keep_track(self, p_meas: np.ndarray) -> None:
        """The arm did not follow (its watchdog stopped it, or its commands came late) when the admittance
        pose is more than max_track_err_m from the measured one; the IK's catch-up would be a lurch of
        ik_pos_gain x the gap. So x and x_d move together to the arm (x_err, Kp and w_ff go on) and the
        admittance velocity restarts from 0 (docs/architecture.md, "Tracking")."""
        (px, py, pz), (ax, ay, az) = p_meas.tolist(), self.adm.x.tolist()  # floats: no array a tick
        gx, gy, gz = px - ax, py - ay, pz - az
        if gx * gx + gy * gy + gz * gz > self.cfg.controller.max_track_err_m**2:
            self.reanchors += 1
            self.origin = self.origin + (p_meas - self.adm.x)
            self.adm = admittance.AdmittanceState(p_meas.copy(), np.zeros(M_AXES))

    def _begin_tare(self, k: int, under_way: bool, ft_stale: bool) -> None:
        """`upaa tare` at tick k: refused while the run is under way (RUNNING, or in a HOLD or re-arming
        from one, when the tool may still touch the box) or the sensor is silent; else the next
        ft.tare_ticks samples make the new tare."""
        if under_way or ft_stale:
            self._end_tare(k, RUNNING_REFUSAL if under_way else SILENT_AT_ONCE)
        else:
            self._tare_silent_ticks = 0
            self.ft.begin_retare()

    def _tare_through_silence(self, k: int, ft_stale: bool) -> None:
        """The held wrench of a silent source is no measurement: the window starts again once the source
        is fresh. Silent for longer than supervisor.hold_max_ms (a gap no HOLD would ride through), the
        tare is refused and the old one stays."""
        if not ft_stale:
            self._tare_silent_ticks = 0
            return
        self._tare_silent_ticks += 1
        if 1e3 * self.dt * self._tare_silent_ticks > self.cfg.supervisor.hold_max_ms:
            self.ft.abort_retare()
            self._end_tare(k, SILENT_REFUSAL)
        else:
            self.ft.begin_retare()

    def _end_tare(self, k: int, refused: str = "") -> None:
        self.tare_outcome = TareOutcome(k, not refused, refused, tuple(float(v) for v in self.ft.tare))

    def _hold(self, state, limits, st: KinState, w_meas, ft_stale: bool) -> ControllerOutput:
        """Not running: no task clock, no adaptation; follow the measured pose; tare the sensor."""
        if self.ft.retaring:  # a silent source's held wrench is no sample (_tare_through_silence)
            if not ft_stale and self.ft.add_retare_sample(w_meas):
                self._end_tare(state.seq)
        elif not self.started:
            self.ft.add_tare_sample(w_meas)
        self.anchor(st.p, st.R)
        x_d, xdot_d = reference_at(self.cfg.task, self.origin, self.tau)
        zeros, ones = np.zeros(M_AXES), np.ones(M_AXES)
        kd = admittance.damping_kd(self.kp.tolist(), self.mass, self.cfg.controller.damping)
        x_err = admittance.pose_error(x_d, self.adm.x.tolist())
        tel = Telemetry(
            seq=state.seq, limits_seq=limits.seq, running=False,
            x=self.adm.x, x_d=np.array(x_d), xdot=zeros, xdot_d=np.array(xdot_d), x_err=x_err,
            eps=zeros, w_ext=zeros, w_bar=zeros, kd=kd, kp=self.kp, w_ff=self.w_ff, p=zeros,
            gamma=ones, gamma_star=ones, alpha=limits.alpha, w_c_star=zeros, d=0.0,
            drawn_j=self.drawn_j, stored_j=self.stored_j, tau_s=self.tau, ft_bias=self.ft.tare,
            param_tick=self.param_tick,
        )  # fmt: skip
        qd = self.ik(st, zeros, st.p, self.r_des)
        return ControllerOutput(self._speedj(state, qd), tel)

    def _run(self, state: RobotState, limits: Limits, w_meas: np.ndarray, st: KinState) -> ControllerOutput:
        c, dt = self.cfg.controller, self.dt
        t_s = state.seq * dt  # tick time, the clock of the faults (docs/faults.md)
        ref = reference_at(self.cfg.task, self.origin, self.tau)
        x_d, xdot_d = np.array(ref.x_d), np.array(ref.xdot_d)
        alpha = 1.0 if faults.active(self.fault_alpha, t_s) else limits.alpha
        room_j = limits.tank_energy_j - self.cfg.tank.t_min_j
        o = np.empty((compiled.ROWS, M_AXES))  # the law's vectors, one compiled call (common/law/compiled.py)
        d, drawn_j, offered_j, x_err_m = compiled.running_tick(
            np.array(w_meas), self.ft.y, self.ft.tare, self.adm.x, self.adm.xdot, self.kp, self.w_ff,
            x_d, xdot_d, np.array(limits.p_plus_w), self.law.scalars, self.law.axes, alpha, room_j,
            limits.phi, faults.active(self.fault_exceed, t_s), o,
        )  # fmt: skip
        self.ft.y = o[compiled.W_EXT]
        self.drawn_j += 0.5 * drawn_j if faults.active(self.fault_underreport, t_s) else drawn_j
        self.stored_j += offered_j
        if x_err_m <= c.max_x_err_m:
            self.tau += dt  # x_d pauses while the tool lags too far behind
        limits_seq = limits.seq + faults.NEVER_SENT if faults.active(self.fault_stale, t_s) else limits.seq
        C = compiled
        # positional, in Telemetry's field order: a call with 26 keywords costs ~1.6 us more a tick
        # (tests/unit/test_running_telemetry.py checks each field against its equation)
        tel = Telemetry(
            state.seq, limits_seq, True,
            self.adm.x, x_d, self.adm.xdot, xdot_d, o[C.X_ERR], o[C.EPS], o[C.W_EXT], o[C.W_BAR], o[C.KD],
            self.kp, self.w_ff, o[C.P], o[C.GAMMA], o[C.GAMMA_STAR], limits.alpha, o[C.W_C_STAR],
            d, self.drawn_j, self.stored_j, self.tau, False, self.ft.tare, self.param_tick,
        )  # fmt: skip
        self.adm = admittance.AdmittanceState(o[C.X_NEXT], o[C.XDOT_NEXT])  # (2)
        self.kp, self.w_ff = o[C.KP_NEXT], o[C.W_FF_NEXT]  # (6) / (23)
        qd = self.ik(st, self.adm.xdot, self.adm.x, self.r_des)
        return ControllerOutput(self._speedj(state, qd), tel)

    def _speedj(self, state: RobotState, qd: np.ndarray) -> SpeedJ:
        if not all(map(math.isfinite, qd.tolist())):
            qd = np.zeros_like(qd)  # fail safe: never forward a non-finite command
        return SpeedJ(seq=state.seq, qd=qd, a=self.cfg.robot.speedj_accel)


def adaptation_gains(c) -> adaptation.AdaptationGains:
    """The gains of eqs. (6)/(23) and their saturations, per axis."""
    return adaptation.AdaptationGains(*(
        axes(v) for v in (c.beta_p, c.gamma_p, c.beta_f, c.gamma_f, c.kp0, c.kp_max, c.w_ff_max_n)
    ))  # fmt: skip
