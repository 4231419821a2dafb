"""The law's per-axis float paths give numpy's bits: signed zeros and NaN included."""

import itertools

import numpy as np

from upaa.common.law import adaptation, admittance, floats, power_bound, tank, valve, wrench
from upaa.common.law.ft_filter import FtFilter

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
