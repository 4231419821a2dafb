"""Per-axis power valves, eq. (19), and the gain Gamma* = alpha*Gamma actually applied."""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

# Per-axis loops over vectors in, arrays out (common/law/floats.py says why): the same IEEE operations
# as numpy's on 3-vectors, without its per-call cost.


@register_jitable
def requested_power(xdot, w_bar) -> np.ndarray:
    """p_i = xdot_i * w_bar_i [W]: positive where the active wrench injects power."""
    out = np.empty(len(xdot))
    for i in range(len(xdot)):
        out[i] = xdot[i] * w_bar[i]
    return out


@register_jitable
def valve_gain(p, p_plus) -> np.ndarray:
    """gamma_i = p_plus_i / p_i if p_i > p_plus_i else 1, eq. (19); braking (p_i <= 0) stays 1."""
    out = np.empty(len(p))
    for i in range(len(p)):
        out[i] = p_plus[i] / p[i] if p[i] > p_plus[i] else 1.0
    return out


@register_jitable
def applied_gain(gamma, p, alpha: float, room_j: float, dt: float) -> np.ndarray:
    """Gamma*: alpha scales only the injecting axes, then the tick's draw is capped at room_j.

    room_j = T - T- is the energy the tank may still give; the draw dt * sum(Gamma*_i p_i) over
    injecting axes never exceeds it, so the tank never falls below T- inside a tick (docs/paper.md,
    "Tank rules").
    """
    n = len(p)
    gamma_star = np.empty(n)
    draw_w = 0.0  # the sum over the injecting axes, in index order as np.sum(where=inject) adds
    for i in range(n):
        gamma_star[i] = alpha * gamma[i] if p[i] > 0.0 else gamma[i]
        if p[i] > 0.0:
            draw_w += gamma_star[i] * p[i]
    draw_j = dt * draw_w
    room_j = 0.0 if room_j < 0.0 else room_j  # a tank below T- gives nothing; max(room_j, 0.0)
    if draw_j > room_j:
        scale = room_j / draw_j
        for i in range(n):
            if p[i] > 0.0:
                gamma_star[i] = gamma_star[i] * scale  # braking axes stay as they are
    return gamma_star
