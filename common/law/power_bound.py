"""The power-bound law, eq. (22), in its literal and its headroom variant (docs/paper.md)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from upaa.common.law.floats import clip

P_PLUS_LAWS = ("literal", "headroom")


class PowerBoundGains(NamedTuple):
    beta_c: np.ndarray
    gamma_c: np.ndarray  # [W/s]
    p_min: float  # [W]
    p_max: float  # [W]
    p_band_w: float  # [W], headroom variant only
    law: str


def forgetting(p_plus: float, p: float, gamma_c: float, g: PowerBoundGains) -> float:
    """The forgetting term of one axis [W/s]: gamma_c (literal), or gamma_c * clip((p_plus - p)/p_band, 0, 1).

    The headroom variant forgets only the headroom above the requested power, so p_plus can
    settle where the valve opens (gamma = 1); eq. (22) as printed keeps it saturated for good.
    """
    if g.law == "literal":
        return gamma_c
    if g.law == "headroom":
        return gamma_c * clip((p_plus - p) / g.p_band_w, 0.0, 1.0)
    raise ValueError(f"p_plus_law must be one of {P_PLUS_LAWS}, got {g.law!r}")


def p_plus_step(
    p_plus: np.ndarray, gamma: np.ndarray, eps: np.ndarray, p: np.ndarray, g: PowerBoundGains, dt: float
) -> np.ndarray:
    """p_plus_dot = (I - Gamma) beta_c |eps| - forgetting, eq. (22), clamped to [p_min, p_max].

    Gamma is the valve's gain only, never alpha: an empty tank must not drive p_plus to p_max.
    Per axis in plain floats, in numpy's order of operations (the same bits, without its per-call cost).
    """
    out = []
    for pp, gm, e, pw, beta_c, gamma_c in zip(
        p_plus.tolist(),
        gamma.tolist(),
        eps.tolist(),
        p.tolist(),
        g.beta_c.tolist(),
        g.gamma_c.tolist(),
        strict=True,
    ):
        p_plus_dot = (1.0 - gm) * beta_c * abs(e) - forgetting(pp, pw, gamma_c, g)
        out.append(clip(pp + dt * p_plus_dot, g.p_min, g.p_max))
    return np.array(out)
