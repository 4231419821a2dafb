"""Stiffness and feedforward adaptation: ref. [19]'s eq. (6) and the saturation-aware eq. (23)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

from upaa.common.law.floats import maximum, minimum

ADAPTATION_LAWS = ("none", "eq6", "eq23")


class AdaptationGains(NamedTuple):
    """Table I's per-axis gains and the bounds that keep every adapted state finite (one vector each)."""

    beta_p: np.ndarray
    gamma_p: np.ndarray
    beta_f: np.ndarray
    gamma_f: np.ndarray
    kp0: np.ndarray  # [N/m]
    kp_max: np.ndarray  # [N/m]
    w_ff_max_n: np.ndarray  # [N]


class Adapted(NamedTuple):
    kp: np.ndarray  # [N/m]
    w_ff: np.ndarray  # [N]


@register_jitable
def adapt(law: str, kp, w_ff, eps, gamma_star, g: AdaptationGains, dt: float) -> Adapted:
    """One explicit-Euler step of the chosen law, clamped to the bounds (so nothing winds up).

    eq6:  Kp_dot = beta_p|eps| - gamma_p,          w_ff_dot = beta_f eps - gamma_f w_ff
    eq23: Kp_dot = Gamma* beta_p|eps| - gamma_p,   w_ff_dot = Gamma* beta_f eps - gamma_f w_ff
    Gamma* = alpha*Gamma, so an empty tank stops the learning too (docs/paper.md, eq. 23).
    """
    if law == "none":
        return Adapted(kp.copy(), w_ff.copy())  # copies: the same kind of result as the laws' own
    if law != "eq6" and law != "eq23":
        raise ValueError("adaptation law must be one of ('none', 'eq6', 'eq23')")
    n = len(eps)
    kp_next, w_ff_next = np.empty(n), np.empty(n)
    for i in range(n):  # per axis, in numpy's order of operations (the same bits)
        learn = 1.0 if law == "eq6" else gamma_star[i]
        kp_dot = learn * g.beta_p[i] * abs(eps[i]) - g.gamma_p[i]  # (6a) / (23a)
        w_ff_dot = learn * g.beta_f[i] * eps[i] - g.gamma_f[i] * w_ff[i]  # (6b) / (23b)
        kp_next[i] = minimum(maximum(kp[i] + dt * kp_dot, g.kp0[i]), g.kp_max[i])
        w_ff_next[i] = minimum(maximum(w_ff[i] + dt * w_ff_dot, -g.w_ff_max_n[i]), g.w_ff_max_n[i])
    return Adapted(kp_next, w_ff_next)
