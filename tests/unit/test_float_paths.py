"""The per-axis float paths (the law, the supervisor's checks) give numpy's bits: signed zeros, NaN too."""

import itertools
from dataclasses import replace

import numpy as np

from upaa.common.config import load_config
from upaa.common.law import adaptation, admittance, floats, power_bound, tank, valve, wrench
from upaa.common.law.ft_filter import FtFilter
from upaa.common.tick import initial_limits
from upaa.common.wire.messages import SAFETY_MODE_NORMAL
from upaa.services.robot.contract import robot_state
from upaa.services.runs.inprocess import make_cores
from upaa.services.supervisor.core import HISTORY, SupervisorCore

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.1, 5.0, np.nan, np.inf, -np.inf]


def same_bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()  # -0.0 != 0.0, and NaN == NaN


def test_clip_minimum_maximum_follow_numpy_on_every_special_pair():
    for a, b in itertools.product(SPECIAL, SPECIAL):
        assert same_bits(np.maximum(a, b), floats.maximum(a, b)), (a, b)
        assert same_bits(np.minimum(a, b), floats.minimum(a, b)), (a, b)
    values = [*SPECIAL, *np.random.default_rng(0).normal(0.0, 2.0, 2000).tolist()]
    for lo, hi in [(0.1, 5.0), (0.0, 1.0), (-0.0, 0.0), (0.0, 0.0), (-1.0, -0.0)]:
        for v in values:
            assert same_bits(np.clip(np.array([v]), lo, hi)[0], floats.clip(v, lo, hi)), (v, lo, hi)


def adapt_numpy(law, kp, w_ff, eps, gamma_star, g, dt):
    learn = 1.0 if law == "eq6" else gamma_star
    kp_dot = learn * g.beta_p * np.abs(eps) - g.gamma_p
    w_ff_dot = learn * g.beta_f * eps - g.gamma_f * w_ff
    return (
        np.minimum(np.maximum(kp + dt * kp_dot, g.kp0), g.kp_max),
        np.minimum(np.maximum(w_ff + dt * w_ff_dot, -g.w_ff_max_n), g.w_ff_max_n),
    )


def p_plus_numpy(p_plus, gamma, eps, p, g, dt):
    f = g.gamma_c if g.law == "literal" else g.gamma_c * np.clip((p_plus - p) / g.p_band_w, 0.0, 1.0)
    return np.clip(p_plus + dt * ((1.0 - gamma) * g.beta_c * np.abs(eps) - f), g.p_min, g.p_max)


def valve_numpy(p, p_plus, alpha, room_j, dt):
    over = p > p_plus
    gamma = np.where(over, p_plus / np.where(over, p, 1.0), 1.0)
    inject = p > 0.0
    gs = np.where(inject, alpha * gamma, gamma)
    draw_j = dt * float(sum(v for v, i in zip((gs * p).tolist(), inject.tolist(), strict=True) if i))
    if draw_j > room_j:
        gs = np.where(inject, gs * (max(room_j, 0.0) / draw_j), gs)
    return gamma, gs


def test_valve_adaptation_and_power_bound_equal_their_array_forms_bit_for_bit():
    rng = np.random.default_rng(1)
    for _ in range(3000):
        gain = lambda: np.abs(rng.normal(0, 50, 3)) * (rng.uniform(size=3) > 0.2)  # noqa: E731 - some 0
        g = adaptation.AdaptationGains(gain(), gain(), gain(), gain(), gain(), gain() + 100, gain())
        kp, w_ff, eps, gs = gain(), rng.normal(0, 3, 3), rng.normal(0, 0.1, 3), rng.uniform(0, 1, 3)
        for law in ("eq6", "eq23"):
            ours = adaptation.adapt(law, kp, w_ff, eps, gs, g, 0.002)
            assert all(map(same_bits, adapt_numpy(law, kp, w_ff, eps, gs, g, 0.002), ours))
        for law in ("literal", "headroom"):
            pg = power_bound.PowerBoundGains(gain(), gain(), 0.1, 5.0, 0.1, law)
            pp, p = rng.uniform(0.1, 5, 3), rng.normal(0, 3, 3)
            assert same_bits(
                p_plus_numpy(pp, gs, eps, p, pg, 0.002), power_bound.p_plus_step(pp, gs, eps, p, pg, 0.002)
            )
        p, pp, alpha, room = (
            rng.normal(0, 2, 3),
            np.abs(rng.normal(0, 1, 3)),
            rng.uniform(0, 1),
            rng.uniform(0, 0.01),
        )
        gamma, gamma_star = valve_numpy(p, pp, alpha, room, 0.002)
        assert same_bits(gamma, valve.valve_gain(p, pp))
        assert same_bits(gamma_star, valve.applied_gain(gamma, p, alpha, room, 0.002))


def test_dot_adds_like_numpys_dot_signed_zeros_included():
    zeros_and_more = [0.0, -0.0, 1.0, -1.0, 1e-300, 3.5, np.inf]
    for a in itertools.product(zeros_and_more, repeat=3):
        for b in [(1.0, 1.0, 1.0), (-1.0, -1.0, -1.0), (-0.0, 2.0, -1.0), (0.0, -0.0, 0.0)]:
            with np.errstate(invalid="ignore"):
                assert same_bits(np.array(a) @ np.array(b), floats.dot(a, b)), (a, b)
    rng = np.random.default_rng(3)
    for _ in range(3000):
        a, b = rng.normal(0, 10, 3) * 10.0 ** rng.integers(-6, 6), rng.normal(0, 1, 3)
        assert same_bits(a @ b, floats.dot(a.tolist(), b.tolist()))


def test_the_controllers_law_in_floats_equals_its_array_form_bit_for_bit():
    """The errors, damping, wrench, power, tank flows, Euler step and F/T filter, against the numpy
    forms they replaced."""
    rng = np.random.default_rng(4)
    for _ in range(3000):
        x_d, x, xd_d, xd = (rng.normal(0, 0.5, 3) for _ in range(4))
        kp, m = rng.uniform(0, 5000, 3) * (rng.uniform(size=3) > 0.1), rng.uniform(0.5, 10, 3)
        w_ff, gs, w_ext = rng.normal(0, 50, 3), rng.uniform(0, 1, 3), rng.normal(0, 30, 3)
        fl = lambda v: v.tolist()  # noqa: E731
        x_err = x_d - x
        assert same_bits(x_err, admittance.pose_error(fl(x_d), fl(x)))
        assert same_bits((xd_d - xd) + 5.0 * x_err, admittance.sliding_error(fl(x_err), fl(xd_d - xd), 5.0))
        for variant, kd_np in (("paper", 2.0 * np.sqrt(kp)), ("critical", 2.0 * np.sqrt(kp * m))):
            assert same_bits(kd_np, admittance.damping_kd(fl(kp), fl(m), variant))
        kd = 2.0 * np.sqrt(kp)
        w_bar = kp * x_err + kd * xd_d + w_ff
        assert same_bits(w_bar, wrench.active_wrench(fl(kp), fl(x_err), fl(kd), fl(xd_d), fl(w_ff)))
        norm = float(np.sqrt(w_bar @ w_bar))
        clamped = w_bar * (140.0 / norm) if norm > 140.0 else w_bar
        assert same_bits(clamped, wrench.clamp_norm(fl(w_bar), 140.0))
        assert same_bits(xd * w_bar, valve.requested_power(fl(xd), fl(w_bar)))
        assert same_bits(float(xd @ (kd * xd)), wrench.dissipated_power(fl(xd), fl(kd)))
        assert same_bits(gs * w_bar - kd * xd, wrench.saturated_wrench(fl(gs), fl(w_bar), fl(kd), fl(xd)))
        applied = (xd * gs * w_bar).tolist()
        flows = tank.tick_flows(fl(xd), fl(w_bar), fl(gs), 2.0, 0.7, 0.5, 0.002)
        assert same_bits(0.002 * float(sum(a for a in applied if a > 0.0)), flows.drawn_j)
        braking = -float(sum(a for a in applied if a < 0.0))
        assert same_bits(0.002 * 0.7 * (0.5 * 2.0 + braking), flows.offered_j)
        s = admittance.AdmittanceState(x, xd)
        v_np = xd + (0.002 / m) * (w_bar + w_ext)
        nxt = admittance.euler_step(s, fl(w_bar), fl(w_ext), fl(m), 0.002)
        assert same_bits(v_np, nxt.xdot) and same_bits(x + 0.002 * v_np, nxt.x)
    f, y = FtFilter(3, 20.0, 0.002, 1), np.zeros(3)
    f.add_tare_sample(rng.normal(0, 1, 3))
    for _ in range(200):
        u = rng.normal(0, 30, 3)
        y += f.a * (u - f.tare - y)
        assert same_bits(y, f.update(u))


def state_reason_numpy(sup, st) -> str:
    """SupervisorCore._check_state in the array form it replaced."""
    s = sup.cfg.supervisor
    force, speed, pos = st.actual_TCP_force[:3], st.actual_TCP_speed[:3], st.actual_TCP_pose[:3]
    if not (np.isfinite(force).all() and np.isfinite(speed).all() and np.isfinite(pos).all()):
        return "nonfinite_state"
    if st.safety_mode != SAFETY_MODE_NORMAL:
        return "robot_protective_stop"
    if sup.measured_power_w > float(sup.p_plus.sum()) + s.power_margin_w:
        return "measured_power"
    if float(np.sqrt(speed @ speed)) > s.tcp_speed_max:
        return "tcp_speed"
    if float(np.sqrt(force @ force)) > s.contact_force_max_n:
        return "contact_force"
    if (pos < np.array(s.workspace_min)).any() or (pos > np.array(s.workspace_max)).any():
        return "workspace"
    return ""


def test_the_supervisors_checks_in_floats_equal_their_array_forms_bit_for_bit():
    """The state checks, the filtered F.v and the valve check with its applied power, against the numpy
    forms they replaced; every reason occurs (positive controls), NaN and infinities included."""
    cfg = load_config()
    sup = SupervisorCore(cfg)
    rng = np.random.default_rng(5)
    special = np.array(SPECIAL)
    reasons = set()
    for i in range(4000):
        vec = lambda scale: rng.normal(0, scale, 6)  # noqa: E731
        force, speed, pose = vec(80.0), vec(0.4), vec(1.2)
        for v in (force, speed, pose):
            if rng.uniform() < 0.05:
                v[rng.integers(3)] = rng.choice(special)
        st = robot_state(0.0, i, np.zeros(6), np.zeros(6), pose, speed, force)
        if rng.uniform() < 0.05:
            st = replace(st, safety_mode=3)
        bound_w = sup.p_plus.sum() + cfg.supervisor.power_margin_w  # the measured_power check's
        sup.measured_power_w = float(rng.uniform(0.0, 1.1 * bound_w))
        before = sup.measured_power_w
        want = state_reason_numpy(sup, st)
        assert sup._check_state(st) == want, st
        reasons.add(want)
        f, v = st.actual_TCP_force[:3], st.actual_TCP_speed[:3]
        with np.errstate(invalid="ignore", over="ignore"):
            filtered = before + sup._power_a * (-float(f @ v) - before)
        sup._filter_power(st)
        expect = filtered if np.isfinite(f).all() and np.isfinite(v).all() else before
        assert same_bits(sup.measured_power_w, expect), st
    assert reasons == {"", "nonfinite_state", "robot_protective_stop", "measured_power", "tcp_speed",
                       "contact_force", "workspace"}  # fmt: skip
    cores = make_cores(cfg)
    tel0 = cores.controller.step(cores.robot.reset(), initial_limits(cfg), False).telemetry
    valves = 0
    for i in range(3000):
        xdot, gs, w_bar = rng.normal(0, 0.3, 3), rng.uniform(0, 1, 3), rng.normal(0, 40, 3)
        tel = replace(tel0, xdot=xdot, gamma_star=gs, w_bar=w_bar, limits_seq=i)
        sup._history[i % HISTORY], sup._history_seq[i % HISTORY] = rng.uniform(0.0, 3.0, 3), i
        sup._floor_breach, sup._consecutive, sup._energy_gap_j, sup._drawn_delta_j = False, True, 0.0, 0.0
        applied = xdot * gs * w_bar
        valve_np = (applied > sup._history[i % HISTORY] + cfg.supervisor.valve_tolerance_w
                    + 1e-12 * np.abs(applied)).any()  # fmt: skip
        reason = sup._check_telemetry(tel)
        assert (reason == "valve") == valve_np, (applied, sup._history[i % HISTORY])
        valves += valve_np
        if not valve_np:  # the energy check's sum of the applied power, from the same terms
            expected_j = sup.dt * float(sum(a for a in applied.tolist() if a > 0.0))
            assert same_bits(sup._energy_gap_j, expected_j)
    assert 0 < valves < 3000  # both outcomes occur
