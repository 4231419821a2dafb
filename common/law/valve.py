"""Per-axis power valves, eq. (19), and the gain Gamma* = alpha*Gamma actually applied."""

from __future__ import annotations

import numpy as np


def requested_power(xdot: np.ndarray, w_bar: np.ndarray) -> np.ndarray:
    """p_i = xdot_i * w_bar_i [W]: positive where the active wrench injects power."""
    return xdot * w_bar


def valve_gain(p: np.ndarray, p_plus: np.ndarray) -> np.ndarray:
    """gamma_i = p_plus_i / p_i if p_i > p_plus_i else 1, eq. (19); braking (p_i <= 0) stays 1."""
    # per axis in plain floats: the same IEEE division as numpy's, without its per-call cost on 3-vectors
    return np.array([pp / pi if pi > pp else 1.0 for pi, pp in zip(p.tolist(), p_plus.tolist(), strict=True)])


def applied_gain(gamma: np.ndarray, p: np.ndarray, alpha: float, room_j: float, dt: float) -> np.ndarray:
    """Gamma*: alpha scales only the injecting axes, then the tick's draw is capped at room_j.

    room_j = T - T- is the energy the tank may still give; the draw dt * sum(Gamma*_i p_i) over
    injecting axes never exceeds it, so the tank never falls below T- inside a tick (docs/paper.md,
    "Tank rules").
    """
    p_w = p.tolist()
    gamma_star = [alpha * g if pi > 0.0 else g for g, pi in zip(gamma.tolist(), p_w, strict=True)]
    # the sum over the injecting axes, in index order as np.sum(where=inject) adds (a 3-vector)
    draw_j = dt * float(sum(g * pi for g, pi in zip(gamma_star, p_w, strict=True) if pi > 0.0))
    room_j = max(room_j, 0.0)  # a tank below T- gives nothing, and braking axes stay as they are
    if draw_j > room_j:
        scale = room_j / draw_j
        gamma_star = [g * scale if pi > 0.0 else g for g, pi in zip(gamma_star, p_w, strict=True)]
    return np.array(gamma_star)
