"""Stiffness and feedforward adaptation: ref. [19]'s eq. (6) and the saturation-aware eq. (23)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from upaa.common.law.floats import maximum, minimum

ADAPTATION_LAWS = ("none", "eq6", "eq23")


class AdaptationGains(NamedTuple):
    """Table I's per-axis gains and the bounds that keep every adapted state finite (floats per axis)."""

    beta_p: Sequence[float]
    gamma_p: Sequence[float]
    beta_f: Sequence[float]
    gamma_f: Sequence[float]
    kp0: Sequence[float]
    kp_max: Sequence[float]
    w_ff_max_n: Sequence[float]


class Adapted(NamedTuple):
    kp: np.ndarray  # [N/m]
    w_ff: np.ndarray  # [N]


def adapt(
    law: str,
    kp: np.ndarray,
    w_ff: np.ndarray,
    eps: Sequence[float],
    gamma_star: Sequence[float],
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
        learn = [1.0] * len(eps)
    elif law == "eq23":
        learn = gamma_star
    else:
        raise ValueError(f"adaptation law must be one of {ADAPTATION_LAWS}, got {law!r}")
    # per axis in plain floats, in numpy's order of operations (the same bits, without its per-call cost)
    kp_next, w_ff_next = [], []
    for a in zip(learn, eps, kp.tolist(), w_ff.tolist(), *g, strict=True):
        ln, e, k, w, beta_p, gamma_p, beta_f, gamma_f, kp0, kp_max, w_max = a
        kp_dot = ln * beta_p * abs(e) - gamma_p  # (6a) / (23a)
        w_ff_dot = ln * beta_f * e - gamma_f * w  # (6b) / (23b)
        kp_next.append(minimum(maximum(k + dt * kp_dot, kp0), kp_max))
        w_ff_next.append(minimum(maximum(w + dt * w_ff_dot, -w_max), w_max))
    return Adapted(np.array(kp_next), np.array(w_ff_next))
