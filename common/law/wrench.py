"""The control wrench of eq. (8), its active/dissipative split (13) and the saturated form (21)."""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from upaa.common.law.floats import dot

# Per-axis loops over vectors in, arrays out, as common/law/floats.py says.


@register_jitable
def active_wrench(kp, x_err, kd, xdot_d, w_ff) -> np.ndarray:
    """w_bar = Kp x_err + Kd xdot_d + w_ff [N]: eq. (8) is w_bar - Kd xdot (docs/paper.md, eq. 8)."""
    out = np.empty(len(kp))
    for i in range(len(kp)):
        out[i] = kp[i] * x_err[i] + kd[i] * xdot_d[i] + w_ff[i]
    return out


@register_jitable
def clamp_norm(w, limit_n: float):
    """Scale w so that |w| <= limit_n [N], keeping its direction (quasi-static force clamp); w itself
    when it is within the limit.

    Applied to w_bar before the valve, so the tank accounts exactly for what is applied; the
    dissipative -Kd xdot acts on top of it and only ever opposes the motion.
    """
    norm = math.sqrt(dot(w, w))
    if not norm > limit_n:
        return w
    scale = limit_n / norm
    out = np.empty(len(w))
    for i in range(len(w)):
        out[i] = w[i] * scale
    return out


@register_jitable
def dissipated_power(xdot, kd) -> float:
    """d = xdot^T Kd xdot >= 0 [W], eq. (13): the products added in index order, as numpy's dot."""
    s = 0.0
    for i in range(len(xdot)):
        s += xdot[i] * (kd[i] * xdot[i])
    return s


@register_jitable
def saturated_wrench(gamma_star, w_bar, kd, xdot) -> np.ndarray:
    """w_c* = Gamma* w_bar - Kd xdot [N], eq. (21)."""
    out = np.empty(len(w_bar))
    for i in range(len(w_bar)):
        out[i] = gamma_star[i] * w_bar[i] - kd[i] * xdot[i]
    return out
