"""A RUNNING tick's telemetry: every field is the quantity it names, by the law's own equations."""

import numpy as np

from upaa.common.config import load_config
from upaa.common.law import adaptation, admittance, valve, wrench
from upaa.common.law.admittance import AdmittanceState
from upaa.common.tick import axes, initial_limits
from upaa.common.wire.messages import Lifecycle
from upaa.services.controller.core import adaptation_gains
from upaa.services.runs.inprocess import make_cores
from upaa.services.supervisor.core import SupervisorInputs

TICKS = 1500  # 3 s of a push: contact, adaptation and the valves at work


def same_bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def closed_loop(cfg):
    """(telemetry(k), the limits it used) of each tick of an in-process push, in the runner's order."""
    cores = make_cores(cfg)
    state, limits, p_prev, pending = cores.robot.reset(), initial_limits(cfg), None, None
    cores.supervisor.arm()
    ticks = []
    for k in range(TICKS):
        out = cores.controller.step(state, limits)
        ticks.append((out.telemetry, limits))
        p_plus = cores.estimator.step(out.telemetry)
        limits_k = cores.supervisor.step(k, SupervisorInputs(out.telemetry, state, p_prev))
        state = cores.robot.tick(pending, limits_k.lifecycle == Lifecycle.RUNNING, limits_k.veto)
        pending, limits, p_prev = out.speedj, limits_k, p_plus
    return ticks, cores.controller


def violations(cfg, tel, lim, nxt) -> list[str]:
    """The fields of tel (a RUNNING tick, with the limits lim it used and the next tick's telemetry nxt)
    that are not what their equation gives from the others."""
    c, dt = cfg.controller, cfg.robot.dt_s
    mass = axes(c.mass_kg).tolist()
    x_err = admittance.pose_error(tel.x_d, tel.x)  # (4)
    eps = admittance.sliding_error(x_err, admittance.pose_error(tel.xdot_d, tel.xdot), c.delta)  # (5)
    kd = admittance.damping_kd(tel.kp, mass, c.damping)  # (7)
    w_bar = wrench.clamp_norm(wrench.active_wrench(tel.kp, x_err, kd, tel.xdot_d, tel.w_ff), c.force_limit_n)
    p = valve.requested_power(tel.xdot, w_bar)  # (13)
    w_c_star = wrench.saturated_wrench(tel.gamma_star, w_bar, kd, tel.xdot)  # (21)
    step = admittance.euler_step(AdmittanceState(tel.x, tel.xdot), w_c_star, tel.w_ext, mass, dt)  # (2)
    learned = adaptation.adapt(c.adaptation, tel.kp, tel.w_ff, eps, tel.gamma_star, adaptation_gains(c), dt)
    checks = {
        "seq, limits_seq": tel.seq == nxt.seq - 1 and tel.limits_seq == lim.seq,
        "running, ft_stale, param_tick": (tel.running, tel.ft_stale, tel.param_tick) == (True, False, -1),
        "x_err": same_bits(tel.x_err, x_err),
        "eps": same_bits(tel.eps, eps),
        "kd": same_bits(tel.kd, kd),
        "w_bar": same_bits(tel.w_bar, w_bar),
        "p": same_bits(tel.p, p),
        "gamma": same_bits(tel.gamma, valve.valve_gain(p, lim.p_plus_w)),  # (19)
        "gamma_star <= gamma": bool(np.all(tel.gamma_star <= tel.gamma)),
        "alpha": tel.alpha == lim.alpha,
        "w_c_star": same_bits(tel.w_c_star, w_c_star),
        "d": same_bits(tel.d, wrench.dissipated_power(tel.xdot, kd)),
        "x, xdot (next)": same_bits(nxt.x, step.x) and same_bits(nxt.xdot, step.xdot),
        "kp, w_ff (next)": same_bits(nxt.kp, learned.kp) and same_bits(nxt.w_ff, learned.w_ff),
        "drawn_j, stored_j": 0.0 <= tel.drawn_j <= nxt.drawn_j and 0.0 <= tel.stored_j <= nxt.stored_j,
        "tau_s": nxt.tau_s - tel.tau_s in (0.0, dt) or abs(nxt.tau_s - tel.tau_s - dt) < 1e-12,
        "xdot_d": tel.xdot_d[cfg.task.axis] == cfg.task.speed,
    }
    return [name for name, ok in checks.items() if not ok]


def test_every_field_of_a_running_tick_is_what_its_equation_gives():
    """The controller builds the telemetry positionally (in its field order, for speed): a field out of
    place breaks one of these equations. The control: two fields swapped are found."""
    cfg = load_config(None, ['robot.env="pointmass"'])
    ticks, controller = closed_loop(cfg)
    pairs = zip(ticks[:-1], ticks[1:], strict=True)
    running = [(tel, lim, nxt) for (tel, lim), (nxt, _) in pairs if tel.running and nxt.running]
    assert len(running) > 1000
    assert any(tel.gamma_star.min() < 1.0 for tel, _, _ in running)  # the valves close: gamma is tested
    assert any(tel.w_ext.any() for tel, _, _ in running)  # in contact: w_ext is tested
    for tel, lim, nxt in running:
        assert violations(cfg, tel, lim, nxt) == [], tel.seq
    assert same_bits(running[-1][0].ft_bias, controller.ft.tare)
    tel, lim, nxt = running[len(running) // 2]
    assert "kd" in violations(cfg, tel._replace(kd=tel.p, p=tel.kd), lim, nxt)
    assert "x, xdot (next)" in violations(cfg, tel._replace(w_ext=tel.w_c_star, w_c_star=tel.w_ext), lim, nxt)
