"""Per-element paths (the law compiled or not, the IK, the supervisor's checks) give numpy's bits, NaN too."""

import itertools
from dataclasses import replace

import numpy as np
import pinocchio as pin

from upaa.common.config import load_config
from upaa.common.law import (
    adaptation,
    admittance,
    compiled,
    floats,
    ft_filter,
    power_bound,
    tank,
    valve,
    wrench,
)
from upaa.common.law.ft_filter import FtFilter
from upaa.common.model import ik, kinematics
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
    room_j = max(room_j, 0.0)  # a tank below T- gives nothing
    if draw_j > room_j:
        gs = np.where(inject, gs * (room_j / draw_j), gs)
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
        f.y = ft_filter.low_pass(f.y, u, f.tare, f.a)
        assert same_bits(y, f.y)


def running_tick_numpy(w_meas, y, tare, x, xdot, kp, w_ff, x_d, xdot_d, p_plus, k, g, alpha, room_j, phi,
                       exceed):  # fmt: skip
    """The law of one RUNNING tick in numpy, as ControllerCore._run computed it before it was compiled."""
    with np.errstate(all="ignore"):
        w_ext = y + k["a"] * ((w_meas - tare) - y)
        x_err = x_d - x
        eps = (xdot_d - xdot) + k["delta"] * x_err
        kd = 2.0 * np.sqrt(kp * k["mass"]) if k["damping"] == "critical" else 2.0 * np.sqrt(kp)
        w_bar = kp * x_err + kd * xdot_d + w_ff
        norm = float(np.sqrt(w_bar @ w_bar))
        w_bar = w_bar * (k["limit"] / norm) if norm > k["limit"] else w_bar
        p = xdot * w_bar
        gamma, gs = valve_numpy(p, p_plus, alpha, room_j, k["dt"])
        gs = np.ones(3) if exceed else gs
        w_c_star = gs * w_bar - kd * xdot
        d = float(xdot @ (kd * xdot))
        applied = (xdot * gs * w_bar).tolist()
        drawn_j = k["dt"] * float(sum(a for a in applied if a > 0.0))
        braking = -float(sum(a for a in applied if a < 0.0))
        offered_j = k["dt"] * phi * (k["eta"] * d + braking)
        xdot_n = xdot + (k["dt"] / k["mass"]) * (w_c_star + w_ext)
        x_n = x + k["dt"] * xdot_n
        if k["law"] == "none":
            kp_n, w_ff_n = kp, w_ff
        else:
            kp_n, w_ff_n = adapt_numpy(k["law"], kp, w_ff, eps, gs, g, k["dt"])
        rows = (w_ext, x_err, eps, kd, w_bar, p, gamma, gs, w_c_star, x_n, xdot_n, kp_n, w_ff_n)
        return np.array(rows), (d, drawn_j, offered_j, float(np.sqrt(x_err @ x_err)))


def test_the_compiled_running_tick_equals_the_laws_numpy_form_bit_for_bit():
    """common/law/compiled.py's one-call tick against the numpy law it replaced: every row and scalar, for
    each adaptation law and damping variant, with the force clamp, the valve, the tank cap and the exceed
    fault all occurring, and NaN, infinities and signed zeros in the inputs."""
    rng = np.random.default_rng(6)
    cfg = load_config()
    seen = {"clamped": 0, "valve": 0, "capped": 0, "nonfinite": 0}
    for i in range(3000):
        law, damping = ("none", "eq6", "eq23")[i % 3], ("paper", "critical")[i % 2]
        c = replace(
            cfg.controller, adaptation=law, damping=damping, force_limit_n=float(rng.uniform(20, 200))
        )
        gain = lambda: np.abs(rng.normal(0, 50, 3)) * (rng.uniform(size=3) > 0.2)  # noqa: E731 - some 0
        g = adaptation.AdaptationGains(gain(), gain(), gain(), gain(), gain(), gain() + 100, gain())
        mass = rng.uniform(0.5, 10, 3)
        k = {"a": float(rng.uniform(0, 1)), "delta": c.delta, "limit": c.force_limit_n, "eta": c.eta,
             "dt": 0.002, "damping": damping, "law": law, "mass": mass}  # fmt: skip
        vecs = [rng.normal(0, s, 3) for s in (60, 20, 1, 0.5, 0.3, 0.0, 30, 0.5, 0.3)]
        vecs[5] = rng.uniform(0, 5000, 3) * (rng.uniform(size=3) > 0.1)  # kp
        if rng.uniform() < 0.05:
            vecs[rng.integers(9)][rng.integers(3)] = rng.choice(np.array(SPECIAL))
        w_meas, y, tare, x, xdot, kp, w_ff, x_d, xdot_d = vecs
        p_plus = np.abs(rng.normal(0, 1, 3))
        alpha, room_j, phi = float(rng.uniform(0, 1)), float(rng.uniform(-0.001, 0.01)), float(rng.uniform())
        exceed = bool(rng.uniform() < 0.1)
        want_rows, want = running_tick_numpy(w_meas, y, tare, x, xdot, kp, w_ff, x_d, xdot_d, p_plus, k, g,
                                             alpha, room_j, phi, exceed)  # fmt: skip
        lc = compiled.law_constants(k["a"], c, 0.002, mass, g)
        o = np.empty((compiled.ROWS, 3))
        got = compiled.running_tick(w_meas, y, tare, x, xdot, kp, w_ff, x_d, xdot_d, p_plus, lc.scalars,
                                    lc.axes, alpha, room_j, phi, exceed, o)  # fmt: skip
        assert same_bits(want_rows, o), (i, want_rows - o)
        assert same_bits(want, got), (i, want, got)
        seen["clamped"] += bool(want_rows[compiled.W_BAR] @ want_rows[compiled.W_BAR] >= c.force_limit_n**2)
        seen["valve"] += bool((want_rows[compiled.GAMMA] < 1.0).any())
        seen["capped"] += bool(room_j < 0.0 or (want_rows[compiled.GAMMA_STAR] < alpha - 1e-12).any())
        seen["nonfinite"] += not np.isfinite(want_rows).all()
    assert all(n > 30 for n in seen.values()), seen  # each branch is exercised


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
            st = st._replace(safety_mode=3)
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
        tel = tel0._replace(xdot=xdot, gamma_star=gs, w_bar=w_bar, limits_seq=i)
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


def ik_numpy(st, qd_max, v_des, p_des, R_des, damping, pos_gain, rot_gain):
    """ik.solve_at in the numpy form it had before its per-element steps were compiled."""
    pos_err = p_des - st.p
    rot_err = pin.log3(R_des @ st.R.T)
    twist = np.concatenate([v_des + pos_gain * pos_err, rot_gain * rot_err])
    A = st.J @ st.J.T
    A += np.diag(np.full(6, damping * damping))
    qd = st.J.T @ np.linalg.solve(A, twist)
    ratio = max([abs(v) / m for v, m in zip(qd.tolist(), qd_max.tolist(), strict=True)])
    return (qd * (1.0 / ratio), 1.0 / ratio) if ratio > 1.0 else (qd, 1.0), pos_err, rot_err


def test_the_ik_equals_its_numpy_form_bit_for_bit():
    """ik.solve_at (ndarray.dot for the BLAS products, the twist and the speed limit compiled) against the
    numpy form it replaced, on the UR10e's Jacobians and the point robot's, limited and not."""
    rng = np.random.default_rng(7)
    kins = (kinematics.Ur10eKinematics(), kinematics.CartesianKinematics())
    limited = 0
    for i in range(2000):
        kin = kins[i % 2]
        st = kin.evaluate(rng.uniform(-3, 3, kin.n))
        R_des = pin.exp3(rng.normal(0, 0.3, 3)) @ st.R
        v_des, p_des = rng.normal(0, 10.0 ** rng.uniform(-3, 1), 3), st.p + rng.normal(0, 0.01, 3)
        args = (st, kin.qd_max, v_des, p_des, R_des, 0.05, 5.0, 2.0)
        (qd, scale), pos_err, rot_err = ik_numpy(*args)
        got = ik.solve_at(*args)
        assert same_bits(qd, got.qd) and same_bits(pos_err, got.pos_err) and same_bits(rot_err, got.rot_err)
        assert same_bits(scale, got.scale)
        limited += scale < 1.0
    assert 100 < limited < 1900  # both branches
