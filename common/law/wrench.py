"""The control wrench of eq. (8), its active/dissipative split (13) and the saturated form (21)."""

from __future__ import annotations

import numpy as np


def active_wrench(
    kp: np.ndarray, x_err: np.ndarray, kd: np.ndarray, xdot_d: np.ndarray, w_ff: np.ndarray
) -> np.ndarray:
    """w_bar = Kp x_err + Kd xdot_d + w_ff [N]: eq. (8) is w_bar - Kd xdot (docs/paper.md, eq. 8)."""
    return kp * x_err + kd * xdot_d + w_ff


def clamp_norm(w: np.ndarray, limit_n: float) -> np.ndarray:
    """Scale w so that |w| <= limit_n [N], keeping its direction (quasi-static force clamp).

    Applied to w_bar before the valve, so the tank accounts exactly for what is applied; the
    dissipative -Kd xdot acts on top of it and only ever opposes the motion.
    """
    norm = float(np.sqrt(w @ w))
    return w * (limit_n / norm) if norm > limit_n else w


def dissipated_power(xdot: np.ndarray, kd: np.ndarray) -> float:
    """d = xdot^T Kd xdot >= 0 [W], eq. (13)."""
    return float(xdot @ (kd * xdot))


def saturated_wrench(
    gamma_star: np.ndarray, w_bar: np.ndarray, kd: np.ndarray, xdot: np.ndarray
) -> np.ndarray:
    """w_c* = Gamma* w_bar - Kd xdot [N], eq. (21)."""
    return gamma_star * w_bar - kd * xdot
