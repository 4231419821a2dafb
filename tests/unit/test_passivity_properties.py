"""Properties of one controller tick over random states: the valve, the tank and eq. (18)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from upaa.common.config import load_config
from upaa.common.law import admittance, tank
from upaa.common.model.kinematics import KinState
from upaa.common.wire.messages import Lifecycle, Limits, RobotState
from upaa.services.controller.core import ControllerCore

DT = 0.002


class FakeKinematics:
    """q is the tool position (a Cartesian robot); a unit-test stand-in for one piece."""

    n = 3

    def evaluate(self, q):
        return KinState(q[:3].copy(), np.eye(3), np.vstack([np.eye(3), np.zeros((3, 3))]))


def fake_ik(st, v_des, p_des, r_des):
    return v_des.copy()


def vec3(lo, hi):
    return st.lists(st.floats(lo, hi, allow_nan=False), min_size=3, max_size=3).map(np.array)


# T in [T-, T+] = [0.5, 40] J (the shipped tank), often within a band of either bound
TANK_J = st.one_of(st.floats(0.5, 40.0), st.floats(0.5, 1.5), st.floats(39.0, 40.0))


@st.composite
def tick_inputs(draw, tank_j=TANK_J, p_plus=(0.1, 5.0)):
    return dict(
        x_err=draw(vec3(-0.6, 0.6)),
        xdot=draw(vec3(-0.5, 0.5)),
        kp=draw(vec3(20.0, 3000.0)),
        w_ff=draw(vec3(-50.0, 50.0)),
        w_ext=draw(vec3(-60.0, 60.0)),
        p_plus=draw(vec3(*p_plus)),
        tank_j=draw(tank_j),
        eta=draw(st.floats(0.0, 1.0)),
        xdot_d=draw(st.floats(-0.3, 0.3)),
    )


def one_tick(inp, *sets):
    """Run one RUNNING tick of the real core from the drawn state; return the core and telemetry."""
    cfg = load_config(overrides=[f"controller.eta={inp['eta']}", f"task.speed={abs(inp['xdot_d'])}", *sets])
    core = ControllerCore(cfg, FakeKinematics(), fake_ik)
    core.started = True
    core.ft.tare[:] = 0.0
    core.ft.a = 1.0  # no filter lag: w_ext is the drawn sample
    core.kp, core.w_ff = inp["kp"], inp["w_ff"]
    x = np.zeros(3)
    core.origin = x + inp["x_err"]  # x_d(0) = x + x_err
    core.adm = admittance.AdmittanceState(x, inp["xdot"])
    t = tank.TankStep(
        inp["tank_j"], 0.0, tank.alpha_of(inp["tank_j"], cfg.tank), tank.phi_of(inp["tank_j"], cfg.tank)
    )
    limits = Limits(0, inp["p_plus"], t.alpha, t.phi, inp["tank_j"], Lifecycle.RUNNING)
    force = np.concatenate([inp["w_ext"], np.zeros(3)])
    state = RobotState(0.0, 0, x.copy(), np.zeros(3), np.zeros(6), np.zeros(6), force)
    out = core.step(state, limits)
    return core, out.telemetry, limits, cfg


@settings(max_examples=400, deadline=None)
@given(tick_inputs())
def test_valve_gain_and_tank_bounds(inp):
    core, tel, limits, cfg = one_tick(inp)
    applied = tel.xdot * tel.gamma_star * tel.w_bar
    # no axis injects more than its bound after the valve
    assert np.all(applied <= limits.p_plus_w * (1 + 1e-12) + 1e-15)
    assert np.all((tel.gamma >= 0) & (tel.gamma <= 1)) and 0.0 <= tel.alpha <= 1.0
    assert np.all((tel.gamma_star >= 0) & (tel.gamma_star <= 1))
    braking = tel.p < 0
    assert np.all(tel.gamma_star[braking] == 1.0)  # braking power is never scaled
    # the draw never takes the tank below T- inside the tick (alpha's shaping, then the draw cap)
    after_draw_j = limits.tank_energy_j - tel.drawn_j
    assert after_draw_j >= cfg.tank.t_min_j - 1e-12
    # phi shapes the inflow so that it fits under T+: apply_flows's clamp at T+ is never what holds
    # T (with phi = 1 at T+ the offered inflow, up to 0.4 J a tick here, would not fit)
    assert tel.stored_j <= cfg.tank.t_max_j - after_draw_j + 1e-12


@settings(max_examples=300, deadline=None)
@given(tick_inputs(tank_j=st.floats(0.5, 0.505), p_plus=(1.0, 5.0)))
def test_the_draw_cap_holds_the_tank_at_t_minus_when_alpha_does_not(inp):
    """alpha_band_j at its smallest: alpha is 1 down to T-, so only the (T - T-)/dt cap can stop a tick
    that requests more than the tank holds. Only ticks where it binds count (assume)."""
    core, tel, limits, cfg = one_tick(inp, "tank.alpha_band_j=1e-6")
    room_j = limits.tank_energy_j - cfg.tank.t_min_j
    inject = tel.p > 0
    requested_j = DT * float(np.sum(limits.alpha * tel.gamma[inject] * tel.p[inject]))
    assume(requested_j > 1.01 * room_j)  # the cap binds
    assert tel.drawn_j <= room_j * (1 + 1e-12) + 1e-15
    assert tel.drawn_j == pytest.approx(room_j, rel=1e-9, abs=1e-15)  # it takes all the room, no more
    assert np.all(tel.gamma_star[inject] < limits.alpha * tel.gamma[inject])  # by scaling Gamma*


@settings(max_examples=400, deadline=None)
@given(tick_inputs())
def test_discrete_passivity_eq18(inp):
    """H_cl + T grows no faster than the port power, up to explicit Euler's own residual.

    Semi-implicit Euler changes H = xdot^T M xdot / 2 by exactly dt xdot.F + dt^2 |F|^2/(2M)
    (F = w_c* + w_ext), and the tank moves by -dt sum(Gamma*_i p_i) + phi-gated inflow, so
    Delta(H + T) - dt xdot.w_ext <= sum_i dt^2 F_i^2 / (2 M_i): that bound is the tolerance.
    """
    core, tel, limits, cfg = one_tick(inp)
    mass = np.asarray(cfg.controller.mass_kg[:3])
    h0 = admittance.kinetic_energy(tel.xdot, mass)
    h1 = admittance.kinetic_energy(core.adm.xdot, mass)
    t1 = tank.apply_flows(
        limits.tank_energy_j, tank.TankFlows(tel.drawn_j, tel.stored_j), cfg.tank
    ).tank_energy_j
    force = tel.w_c_star + tel.w_ext
    residual = float(np.sum(DT**2 * force**2 / (2 * mass)))
    port = DT * float(tel.xdot @ tel.w_ext)
    growth = (h1 - h0) + (t1 - limits.tank_energy_j) - port
    scale = 1e-12 * (abs(h0) + abs(h1) + abs(limits.tank_energy_j) + abs(port) + residual + 1.0)
    assert growth <= residual + scale
