"""One RUNNING tick of the controller's law, eqs. (2), (4)-(8), (13), (19)-(21), (6)/(23), as one numba call.

The law's modules are plain Python that numba can compile (`register_jitable`); this kernel runs them in
the controller's order on the admittance axes, so a tick pays one call's overhead instead of some
twenty on 3-vectors (docs/performance.md, "The compiled tick"). The results are numpy's bits: the same
IEEE operations in the same order, with no fused multiply-add (numba contracts nothing without
fastmath).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import register_jitable

from upaa.common.jit import sources_digest
from upaa.common.law import adaptation, admittance, floats, ft_filter, tank, valve, wrench

# the rows of running_tick's output, (ROWS, m): what the telemetry reports and the next tick's state
W_EXT, X_ERR, EPS, KD, W_BAR, P, GAMMA, GAMMA_STAR, W_C_STAR, X_NEXT, XDOT_NEXT, KP_NEXT, W_FF_NEXT = range(
    13
)
ROWS = 13
# the entries of LawConstants.scalars
FT_A, DELTA, FORCE_LIMIT_N, ETA, DT_S, CRITICAL, LAW = range(7)
LAW_CODES = {law: float(i) for i, law in enumerate(adaptation.ADAPTATION_LAWS)}


class LawConstants(NamedTuple):
    """What running_tick takes from the configuration, packed once per configuration change."""

    scalars: np.ndarray  # (7,): FT_A .. LAW above
    axes: np.ndarray  # (8, m): mass [kg], then AdaptationGains' seven vectors in their order


def law_constants(ft_a: float, c, dt: float, mass_kg, gains: adaptation.AdaptationGains) -> LawConstants:
    """c: the controller configuration (delta, force_limit_n, eta, damping, adaptation)."""
    scalars = (
        ft_a,
        c.delta,
        c.force_limit_n,
        c.eta,
        dt,
        float(c.damping == "critical"),
        LAW_CODES[c.adaptation],
    )
    return LawConstants(np.array(scalars), np.array([mass_kg, *gains], dtype=float))


@register_jitable
def _put(o, row, v) -> None:
    for i in range(len(v)):
        o[row, i] = v[i]


# One explicit signature of exact types (writable C-contiguous float64 arrays): it compiles, or loads from
# numba's cache, once at import and never in a tick, and each call takes numba's fast path (a call that
# needs a conversion, e.g. of a read-only array, costs a microsecond more; one of another kind is a
# TypeError, never a compile). The controller hands decoded arrays in as copies.
_F = types.float64
_SIGNATURE = types.UniTuple(_F, 4)(*[_F[::1]] * 11, _F[:, ::1], _F, _F, _F, types.boolean, _F[:, ::1])


def _compile(law_digest: str):
    @njit(_SIGNATURE, cache=True)
    def running_tick(w_meas, y, tare, x, xdot, kp, w_ff, x_d, xdot_d, p_plus, scalars, axes,
                     alpha, room_j, phi, exceed, o):  # fmt: skip
        """The law of ControllerCore._run for one tick: writes the ROWS rows into o, (ROWS, m), and returns
        d [W], the energy drawn and offered [J] and |x_err| [m]. alpha is the one the valves apply; exceed
        forces Gamma* = 1 (a fault). The arrays are float64 vectors of the m admittance axes."""
        _ = law_digest  # in the closure, so in numba's cache key: a change of the law's modules recompiles
        dt = scalars[DT_S]
        mass = axes[0]
        w_ext = ft_filter.low_pass(y, w_meas, tare, scalars[FT_A])
        x_err = admittance.pose_error(x_d, x)  # (4)
        xdot_err = admittance.pose_error(xdot_d, xdot)  # the same difference, of the velocities
        eps = admittance.sliding_error(x_err, xdot_err, scalars[DELTA])  # (5)
        if scalars[CRITICAL] == 1.0:
            kd = admittance.damping_kd(kp, mass, "critical")  # (7)
        else:
            kd = admittance.damping_kd(kp, mass, "paper")
        w_bar = wrench.clamp_norm(wrench.active_wrench(kp, x_err, kd, xdot_d, w_ff), scalars[FORCE_LIMIT_N])
        p = valve.requested_power(xdot, w_bar)  # (13)
        gamma = valve.valve_gain(p, p_plus)  # (19)
        gamma_star = valve.applied_gain(gamma, p, alpha, room_j, dt)
        if exceed:
            gamma_star[:] = 1.0
        w_c_star = wrench.saturated_wrench(gamma_star, w_bar, kd, xdot)  # (21)
        d_w = wrench.dissipated_power(xdot, kd)
        flows = tank.tick_flows(xdot, w_bar, gamma_star, d_w, phi, scalars[ETA], dt)  # (20)
        nxt = admittance.euler_step(admittance.AdmittanceState(x, xdot), w_c_star, w_ext, mass, dt)  # (2)
        gains = adaptation.AdaptationGains(axes[1], axes[2], axes[3], axes[4], axes[5], axes[6], axes[7])
        if scalars[LAW] == 2.0:
            nxt_kp = adaptation.adapt("eq23", kp, w_ff, eps, gamma_star, gains, dt)  # (23)
        elif scalars[LAW] == 1.0:
            nxt_kp = adaptation.adapt("eq6", kp, w_ff, eps, gamma_star, gains, dt)  # (6)
        else:
            nxt_kp = adaptation.adapt("none", kp, w_ff, eps, gamma_star, gains, dt)
        (
            _put(o, W_EXT, w_ext),
            _put(o, X_ERR, x_err),
            _put(o, EPS, eps),
            _put(o, KD, kd),
            _put(o, W_BAR, w_bar),
        )
        _put(o, P, p), _put(o, GAMMA, gamma), _put(o, GAMMA_STAR, gamma_star), _put(o, W_C_STAR, w_c_star)
        (
            _put(o, X_NEXT, nxt.x),
            _put(o, XDOT_NEXT, nxt.xdot),
            _put(o, KP_NEXT, nxt_kp.kp),
            _put(o, W_FF_NEXT, nxt_kp.w_ff),
        )
        return d_w, flows.drawn_j, flows.offered_j, math.sqrt(floats.dot(x_err, x_err))

    return running_tick


running_tick = _compile(sources_digest(adaptation, admittance, floats, ft_filter, tank, valve, wrench))
