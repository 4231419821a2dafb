"""The energy tank of eqs. (14)-(20), integrated in T (never in x_t), with phi and alpha shaped."""

from __future__ import annotations

import math
from typing import NamedTuple

from numba.extending import register_jitable

from upaa.common.config import TankConfig


class TankFlows(NamedTuple):
    """The energy one tick moves through the tank port [J]."""

    drawn_j: float  # dt * sum over injecting axes of Gamma*_i p_i
    offered_j: float  # dt * phi * (eta d + braking power); what T+ does not accept is dropped


class TankStep(NamedTuple):
    tank_energy_j: float  # T after the tick
    accepted_j: float  # the part of offered_j that fitted under T+
    alpha: float
    phi: float


def cosine_band(u: float) -> float:
    """0 for u <= 0, 1 for u >= 1, and (1 - cos(pi u)) / 2 between: C1-continuous, monotone.

    phi and alpha move through such a band near their bound instead of switching (paper footnote 2).
    """
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * u))


def alpha_of(tank_energy_j: float, cfg: TankConfig) -> float:
    """alpha: 1 well above T-, 0 at T-, shaped over tank.alpha_band_j (Sec. V-A)."""
    return cosine_band((tank_energy_j - cfg.t_min_j) / cfg.alpha_band_j)


def phi_of(tank_energy_j: float, cfg: TankConfig) -> float:
    """phi: 1 well below T+, 0 at T+, shaped over tank.phi_band_j (Sec. IV-B)."""
    return cosine_band((cfg.t_max_j - tank_energy_j) / cfg.phi_band_j)


@register_jitable
def tick_flows(xdot, w_bar, gamma_star, d_w: float, phi: float, eta: float, dt: float) -> TankFlows:
    """Energies of T_dot = phi*eta*d - xdot^T Gamma* w_bar (eq. 17 with eq. 20) over one tick.

    The braking axes (p_i < 0, Gamma* = 1 there) give energy back; phi gates it like the stored
    dissipation, so the tank can never be pushed past T+ (docs/paper.md, "The tank").
    """
    drawn_w, braking_w = 0.0, 0.0  # summed in index order, as np.sum(where=...) adds them
    for i in range(len(xdot)):
        applied_w = xdot[i] * gamma_star[i] * w_bar[i]
        if applied_w > 0.0:
            drawn_w += applied_w
        if applied_w < 0.0:
            braking_w += applied_w
    return TankFlows(dt * drawn_w, dt * phi * (eta * d_w - braking_w))


def apply_flows(tank_energy_j: float, flows: TankFlows, cfg: TankConfig) -> TankStep:
    """T(k+1) = T(k) - drawn + accepted, with T kept in [T-, T+]; returns the new alpha, phi."""
    after_draw = max(tank_energy_j - flows.drawn_j, cfg.t_min_j)
    accepted = min(flows.offered_j, max(cfg.t_max_j - after_draw, 0.0))
    t_next = after_draw + accepted
    return TankStep(t_next, accepted, alpha_of(t_next, cfg), phi_of(t_next, cfg))
