"""Each equation of the control law against values computed by hand."""

import math

import numpy as np
import pytest

from upaa.common.config import TankConfig
from upaa.common.law import adaptation, admittance, power_bound, tank, valve, wrench
from upaa.common.law.reference import reference_at


def test_eq4_eq5_pose_and_sliding_error():
    x_err = admittance.pose_error(np.array([1.0, 0.5]), np.array([0.9, 0.7]))
    np.testing.assert_allclose(x_err, [0.1, -0.2])
    # eps = xdot_err + delta x_err = 0.2 + 5 * 0.1 and -0.1 + 5 * -0.2
    np.testing.assert_allclose(admittance.sliding_error(x_err, np.array([0.2, -0.1]), 5.0), [0.7, -1.1])


def test_eq7_both_damping_variants():
    kp, m = np.array([16.0, 20.0]), np.array([4.0, 7.0])
    np.testing.assert_allclose(admittance.damping_kd(kp, m, "paper"), [8.0, 2 * math.sqrt(20)])
    np.testing.assert_allclose(admittance.damping_kd(kp, m, "critical"), [16.0, 2 * math.sqrt(140)])
    # the paper's form on Table I's M = 7 kg is a damping ratio of 1/sqrt(7), underdamped
    zeta = admittance.damping_kd(kp, m, "paper")[1] / (2 * math.sqrt(20 * 7))
    assert zeta == pytest.approx(1 / math.sqrt(7))
    with pytest.raises(ValueError, match="paper"):
        admittance.damping_kd(kp, m, "other")


def test_eq8_split_into_active_part_and_dissipation():
    kp, kd, w_ff = np.array([20.0]), np.array([8.0]), np.array([1.5])
    x_err, xdot_d, xdot = np.array([0.1]), np.array([0.1]), np.array([0.04])
    w_bar = wrench.active_wrench(kp, x_err, kd, xdot_d, w_ff)
    np.testing.assert_allclose(w_bar, [20 * 0.1 + 8 * 0.1 + 1.5])
    # eq. (21) with Gamma = I is eq. (8): Kp x_err + Kd (xdot_d - xdot) + w_ff
    eq8 = kp * x_err + kd * (xdot_d - xdot) + w_ff
    np.testing.assert_allclose(wrench.saturated_wrench(np.ones(1), w_bar, kd, xdot), eq8)
    assert wrench.dissipated_power(xdot, kd) == pytest.approx(8 * 0.04**2)


def test_force_clamp_keeps_direction_and_limits_the_norm():
    w = np.array([300.0, 400.0, 0.0])
    clamped = wrench.clamp_norm(w, 140.0)
    assert np.linalg.norm(clamped) == pytest.approx(140.0)
    np.testing.assert_allclose(clamped / np.linalg.norm(clamped), w / 500.0)
    small = np.array([1.0, 2.0, 3.0])
    assert wrench.clamp_norm(small, 140.0) is small


def test_eq19_valve_scales_only_injected_power_above_the_bound():
    p = np.array([1.0, 0.2, -3.0, 0.5])
    gamma = valve.valve_gain(p, np.full(4, 0.5))
    np.testing.assert_allclose(gamma, [0.5, 1.0, 1.0, 1.0])


def test_applied_gain_alpha_only_on_injecting_axes_and_tank_cap():
    gamma, p = np.array([0.5, 1.0, 1.0]), np.array([1.0, 0.2, -3.0])
    gs = valve.applied_gain(gamma, p, alpha=0.5, room_j=1.0, dt=0.002)
    np.testing.assert_allclose(gs, [0.25, 0.5, 1.0])  # braking axis untouched
    # draw = dt * (0.25 * 1 + 0.5 * 0.2) = 0.0007 J; with only 0.00035 J of room it halves
    capped = valve.applied_gain(gamma, p, alpha=0.5, room_j=0.00035, dt=0.002)
    np.testing.assert_allclose(capped, [0.125, 0.25, 1.0])
    empty = valve.applied_gain(gamma, p, alpha=1.0, room_j=0.0, dt=0.002)
    np.testing.assert_allclose(empty, [0.0, 0.0, 1.0])
    below = valve.applied_gain(gamma, p, alpha=1.0, room_j=-0.5, dt=0.002)  # a tank below T-
    np.testing.assert_allclose(below, [0.0, 0.0, 1.0])
    braking = np.array([-1.0, -0.2, -3.0])  # nothing drawn: below T- too, every axis keeps its gain
    np.testing.assert_array_equal(valve.applied_gain(gamma, braking, 0.5, -0.5, 0.002), gamma)


def test_tank_flows_eq17_and_phi_gates_every_inflow():
    xdot, w_bar = np.array([0.1, -0.2]), np.array([4.0, 3.0])  # axis 0 injects, axis 1 brakes
    flows = tank.tick_flows(xdot, w_bar, np.array([0.5, 1.0]), d_w=2.0, phi=0.5, eta=0.25, dt=0.01)
    assert flows.drawn_j == pytest.approx(0.01 * 0.1 * 0.5 * 4.0)
    # offered = dt * phi * (eta d + braking) = 0.01 * 0.5 * (0.25 * 2 + 0.6)
    assert flows.offered_j == pytest.approx(0.01 * 0.5 * (0.5 + 0.6))
    assert tank.tick_flows(xdot, w_bar, np.ones(2), 2.0, phi=0.0, eta=1.0, dt=0.01).offered_j == 0.0


def test_tank_integrates_T_within_its_bounds():
    cfg = TankConfig(initial_j=10.0, t_min_j=1.0, t_max_j=20.0, alpha_band_j=2.0, phi_band_j=2.0)
    step = tank.apply_flows(10.0, tank.TankFlows(drawn_j=3.0, offered_j=0.5), cfg)
    assert step.tank_energy_j == pytest.approx(7.5)
    assert (step.alpha, step.phi) == (1.0, 1.0)
    full = tank.apply_flows(19.5, tank.TankFlows(0.0, 5.0), cfg)
    assert full.tank_energy_j == pytest.approx(20.0) and full.accepted_j == pytest.approx(0.5)
    assert full.phi == 0.0
    empty = tank.apply_flows(1.2, tank.TankFlows(5.0, 0.0), cfg)
    assert empty.tank_energy_j == pytest.approx(1.0) and empty.alpha == 0.0
    assert tank.alpha_of(2.0, cfg) == pytest.approx(0.5)  # middle of the band [1, 3]
    assert tank.phi_of(19.0, cfg) == pytest.approx(0.5)  # middle of the band [18, 20]


def test_shaping_band_is_smooth_and_monotone():
    u = np.linspace(-0.5, 1.5, 2001)
    s = np.array([tank.cosine_band(v) for v in u])
    assert s[0] == 0.0 and s[-1] == 1.0
    assert np.all(np.diff(s) >= 0.0)
    assert np.max(np.abs(np.diff(s))) < 2e-3  # no jumps: the steepest step is pi/2 * du
    assert tank.cosine_band(0.5) == pytest.approx(0.5)


GAINS = adaptation.AdaptationGains(
    beta_p=np.array([80.0]), gamma_p=np.array([8.0]), beta_f=np.array([200.0]), gamma_f=np.array([10.0]),
    kp0=np.array([20.0]), kp_max=np.array([100.0]), w_ff_max_n=np.array([5.0]),
)  # fmt: skip


def test_eq6_and_eq23_adaptation_by_hand():
    kp, w_ff, eps, dt = np.array([30.0]), np.array([1.0]), np.array([-0.5]), 0.01
    a6 = adaptation.adapt("eq6", kp, w_ff, eps, np.array([0.25]), GAINS, dt)
    assert a6.kp[0] == pytest.approx(30 + dt * (80 * 0.5 - 8))
    assert a6.w_ff[0] == pytest.approx(1 + dt * (200 * -0.5 - 10 * 1))
    a23 = adaptation.adapt("eq23", kp, w_ff, eps, np.array([0.25]), GAINS, dt)
    assert a23.kp[0] == pytest.approx(30 + dt * (0.25 * 80 * 0.5 - 8))
    assert a23.w_ff[0] == pytest.approx(1 + dt * (0.25 * 200 * -0.5 - 10 * 1))
    none = adaptation.adapt("none", kp, w_ff, eps, np.array([0.25]), GAINS, dt)
    assert none.kp.tolist() == kp.tolist() and none.w_ff.tolist() == w_ff.tolist()  # unchanged (copies)


def test_adaptation_clamps_without_windup():
    kp, w_ff = np.array([20.0]), np.array([0.0])
    for _ in range(10_000):  # a huge error for 100 s drives both into their bounds
        kp, w_ff = adaptation.adapt("eq6", kp, w_ff, np.array([3.0]), np.ones(1), GAINS, 0.01)
    assert kp[0] == 100.0 and w_ff[0] == 5.0
    # the moment the error vanishes, the states leave the bounds at once: no stored excess
    kp, w_ff = adaptation.adapt("eq6", kp, w_ff, np.array([0.0]), np.ones(1), GAINS, 0.01)
    assert kp[0] == pytest.approx(100.0 - 0.01 * 8.0)
    assert w_ff[0] == pytest.approx(5.0 - 0.01 * 10 * 5.0)
    for _ in range(10_000):
        kp, w_ff = adaptation.adapt("eq6", kp, w_ff, np.array([0.0]), np.ones(1), GAINS, 0.01)
    assert kp[0] == 20.0  # never below Kp0


def pb(law: str) -> power_bound.PowerBoundGains:
    return power_bound.PowerBoundGains(np.array([0.4]), np.array([0.33]), 0.1, 5.0, 0.1, law)


def test_eq22_literal_and_headroom_by_hand():
    p_plus, gamma, eps, p, dt = np.array([0.4]), np.array([0.5]), np.array([-1.0]), np.array([0.8]), 0.01
    lit = power_bound.p_plus_step(p_plus, gamma, eps, p, pb("literal"), dt)
    assert lit[0] == pytest.approx(0.4 + dt * (0.5 * 0.4 * 1.0 - 0.33))
    # saturated (p > p_plus): no headroom, so nothing is forgotten
    head = power_bound.p_plus_step(p_plus, gamma, eps, p, pb("headroom"), dt)
    assert head[0] == pytest.approx(0.4 + dt * (0.5 * 0.4 * 1.0))
    # half the band of headroom forgets half of gamma_c
    half = power_bound.p_plus_step(np.array([1.0]), np.ones(1), eps, np.array([0.95]), pb("headroom"), dt)
    assert half[0] == pytest.approx(1.0 - dt * 0.33 * 0.5)


def test_eq22_stays_within_p_min_and_p_max():
    low = power_bound.p_plus_step(np.array([0.1]), np.ones(1), np.zeros(1), np.zeros(1), pb("literal"), 1.0)
    high = power_bound.p_plus_step(
        np.array([4.9]), np.zeros(1), np.array([100.0]), np.zeros(1), pb("literal"), 1.0
    )
    assert low[0] == 0.1 and high[0] == 5.0


def test_eq2_semi_implicit_euler_and_its_energy_residual():
    s = admittance.AdmittanceState(np.array([0.0]), np.array([0.2]))
    f_c, f_e, m, dt = np.array([3.0]), np.array([-1.0]), np.array([7.0]), 0.002
    nxt = admittance.euler_step(s, f_c, f_e, m, dt)
    assert nxt.xdot[0] == pytest.approx(0.2 + dt * 2.0 / 7.0)
    assert nxt.x[0] == pytest.approx(dt * nxt.xdot[0])
    dh = admittance.kinetic_energy(nxt.xdot, m) - admittance.kinetic_energy(s.xdot, m)
    assert dh == pytest.approx(dt * 0.2 * 2.0 + dt**2 * 4.0 / (2 * 7.0), rel=1e-12)


def test_reference_constant_velocity_and_back_and_forth():
    from upaa.common.config import TaskConfig

    task = TaskConfig(speed=0.1, distance=1.0, axis=1)
    r = reference_at(task, np.zeros(3), 4.0)
    np.testing.assert_allclose(r.x_d, [0, 0.4, 0])
    np.testing.assert_allclose(r.xdot_d, [0, 0.1, 0])
    end = reference_at(task, np.zeros(3), 50.0)
    np.testing.assert_allclose(end.x_d, [0, 1.0, 0])
    np.testing.assert_allclose(end.xdot_d, 0.0)
    bf = TaskConfig(speed=0.1, distance=1.0, axis=1, back_and_forth=True)
    back = reference_at(bf, np.zeros(3), 13.0)
    np.testing.assert_allclose(back.x_d, [0, 0.7, 0])
    np.testing.assert_allclose(back.xdot_d, [0, -0.1, 0])
