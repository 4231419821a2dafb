"""Per-axis power valves, eq. (19), and the gain Gamma* = alpha*Gamma actually applied."""

from __future__ import annotations

from collections.abc import Sequence

# The law's functions take and return per-axis floats (common/law/floats.py says why): the same IEEE
# operations as numpy's on 3-vectors, without its per-call cost.


def requested_power(xdot: Sequence[float], w_bar: Sequence[float]) -> list[float]:
    """p_i = xdot_i * w_bar_i [W]: positive where the active wrench injects power."""
    return [v * w for v, w in zip(xdot, w_bar, strict=True)]


def valve_gain(p: Sequence[float], p_plus: Sequence[float]) -> list[float]:
    """gamma_i = p_plus_i / p_i if p_i > p_plus_i else 1, eq. (19); braking (p_i <= 0) stays 1."""
    return [pp / pi if pi > pp else 1.0 for pi, pp in zip(p, p_plus, strict=True)]


def applied_gain(
    gamma: Sequence[float], p: Sequence[float], alpha: float, room_j: float, dt: float
) -> list[float]:
    """Gamma*: alpha scales only the injecting axes, then the tick's draw is capped at room_j.

    room_j = T - T- is the energy the tank may still give; the draw dt * sum(Gamma*_i p_i) over
    injecting axes never exceeds it, so the tank never falls below T- inside a tick (docs/paper.md,
    "Tank rules").
    """
    gamma_star = [alpha * g if pi > 0.0 else g for g, pi in zip(gamma, p, strict=True)]
    # the sum over the injecting axes, in index order as np.sum(where=inject) adds (a 3-vector)
    draw_j = dt * float(sum(g * pi for g, pi in zip(gamma_star, p, strict=True) if pi > 0.0))
    room_j = max(room_j, 0.0)  # a tank below T- gives nothing, and braking axes stay as they are
    if draw_j > room_j:
        scale = room_j / draw_j
        gamma_star = [g * scale if pi > 0.0 else g for g, pi in zip(gamma_star, p, strict=True)]
    return gamma_star
