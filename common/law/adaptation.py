"""Stiffness and feedforward adaptation: ref. [19]'s eq. (6) and the saturation-aware eq. (23)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

ADAPTATION_LAWS = ("none", "eq6", "eq23")


class AdaptationGains(NamedTuple):
    """Table I's per-axis gains and the bounds that keep every adapted state finite."""

    beta_p: np.ndarray
    gamma_p: np.ndarray
    beta_f: np.ndarray
    gamma_f: np.ndarray
    kp0: np.ndarray
    kp_max: np.ndarray
    w_ff_max_n: np.ndarray


class Adapted(NamedTuple):
    kp: np.ndarray  # [N/m]
    w_ff: np.ndarray  # [N]


def adapt(
    law: str,
    kp: np.ndarray,
    w_ff: np.ndarray,
    eps: np.ndarray,
    gamma_star: np.ndarray,
    g: AdaptationGains,
    dt: float,
) -> Adapted:
    """One explicit-Euler step of the chosen law, clamped to the bounds (so nothing winds up).

    eq6:  Kp_dot = beta_p|eps| - gamma_p,          w_ff_dot = beta_f eps - gamma_f w_ff
    eq23: Kp_dot = Gamma* beta_p|eps| - gamma_p,   w_ff_dot = Gamma* beta_f eps - gamma_f w_ff
    Gamma* = alpha*Gamma, so an empty tank stops the learning too (docs/paper.md, eq. 23).
    """
    if law == "none":
        return Adapted(kp, w_ff)
    if law == "eq6":
        learn = 1.0
    elif law == "eq23":
        learn = gamma_star
    else:
        raise ValueError(f"adaptation law must be one of {ADAPTATION_LAWS}, got {law!r}")
    kp_dot = learn * g.beta_p * np.abs(eps) - g.gamma_p  # (6a) / (23a)
    w_ff_dot = learn * g.beta_f * eps - g.gamma_f * w_ff  # (6b) / (23b)
    kp_next = np.minimum(np.maximum(kp + dt * kp_dot, g.kp0), g.kp_max)  # np.clip without its wrappers
    w_ff_next = np.minimum(np.maximum(w_ff + dt * w_ff_dot, -g.w_ff_max_n), g.w_ff_max_n)
    return Adapted(kp_next, w_ff_next)
