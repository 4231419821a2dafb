"""Properties of one controller tick over random states: the valve, the tank and eq. (18)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from upaa.common.config import load_config
from upaa.common.law import admittance, tank
from upaa.common.wire.messages import Lifecycle, Limits, RobotState
from upaa.services.controller.core import ControllerCore

DT = 0.002


class FakeKinematics:
    """q is the tool position (a Cartesian robot); a unit-test stand-in for one piece."""

    n = 3

    def forward(self, q):
        return q[:3].copy(), np.eye(3)


def fake_ik(q, v_des, p_des, r_des):
    return v_des.copy()


def vec3(lo, hi):
    return st.lists(st.floats(lo, hi, allow_nan=False), min_size=3, max_size=3).map(np.array)


CFG = load_config(
    overrides=["tank.t_min_j=0.5", "tank.t_max_j=40", "tank.initial_j=20", "controller.eta=0.5"]
)


@st.composite
def tick_inputs(draw):
    return dict(
        x_err=draw(vec3(-0.6, 0.6)),
        xdot=draw(vec3(-0.5, 0.5)),
        kp=draw(vec3(20.0, 3000.0)),
        w_ff=draw(vec3(-50.0, 50.0)),
        w_ext=draw(vec3(-60.0, 60.0)),
        p_plus=draw(vec3(0.1, 5.0)),
        tank_j=draw(st.floats(0.5, 40.0)),
        eta=draw(st.floats(0.0, 1.0)),
        xdot_d=draw(st.floats(-0.3, 0.3)),
    )


def one_tick(inp):
    """Run one RUNNING tick of the real core from the drawn state; return the core and telemetry."""
    cfg = load_config(overrides=[f"controller.eta={inp['eta']}", f"task.speed={abs(inp['xdot_d'])}"])
    core = ControllerCore(cfg, FakeKinematics(), fake_ik)
    core.started = True
    core.ft.tare[:] = 0.0
    core.ft.a = 1.0  # no filter lag: w_ext is the drawn sample
    core.kp, core.w_ff = inp["kp"], inp["w_ff"]
    x = np.zeros(3)
    core.origin = x + inp["x_err"]  # x_d(0) = x + x_err
    core.adm = admittance.AdmittanceState(x, inp["xdot"])
    t = tank.TankStep(
        inp["tank_j"], 0.0, tank.alpha_of(inp["tank_j"], CFG.tank), tank.phi_of(inp["tank_j"], CFG.tank)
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
    flows = tank.TankFlows(tel.drawn_j, tel.stored_j)
    nxt = tank.apply_flows(limits.tank_energy_j, flows, cfg.tank)
    assert cfg.tank.t_min_j - 1e-12 <= nxt.tank_energy_j <= cfg.tank.t_max_j + 1e-12
    # the draw never takes the tank below T- inside the tick
    assert limits.tank_energy_j - tel.drawn_j >= cfg.tank.t_min_j - 1e-12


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
