"""The control wrench of eq. (8), its active/dissipative split (13) and the saturated form (21)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from upaa.common.law.floats import dot

# Per-axis floats in, lists out, as common/law/floats.py says.


def active_wrench(
    kp: Sequence[float], x_err: Sequence[float], kd: Sequence[float], xdot_d: Sequence[float],
    w_ff: Sequence[float],
) -> list[float]:  # fmt: skip
    """w_bar = Kp x_err + Kd xdot_d + w_ff [N]: eq. (8) is w_bar - Kd xdot (docs/paper.md, eq. 8)."""
    return [k * e + d * v + f for k, e, d, v, f in zip(kp, x_err, kd, xdot_d, w_ff, strict=True)]


def clamp_norm(w: Sequence[float], limit_n: float) -> Sequence[float]:
    """Scale w so that |w| <= limit_n [N], keeping its direction (quasi-static force clamp); w itself
    when it is within the limit.

    Applied to w_bar before the valve, so the tank accounts exactly for what is applied; the
    dissipative -Kd xdot acts on top of it and only ever opposes the motion.
    """
    norm = math.sqrt(dot(w, w))
    if norm > limit_n:
        scale = limit_n / norm
        return [v * scale for v in w]
    return w


def dissipated_power(xdot: Sequence[float], kd: Sequence[float]) -> float:
    """d = xdot^T Kd xdot >= 0 [W], eq. (13)."""
    return dot(xdot, [k * v for k, v in zip(kd, xdot, strict=True)])


def saturated_wrench(
    gamma_star: Sequence[float], w_bar: Sequence[float], kd: Sequence[float], xdot: Sequence[float]
) -> list[float]:
    """w_c* = Gamma* w_bar - Kd xdot [N], eq. (21)."""
    return [g * w - k * v for g, w, k, v in zip(gamma_star, w_bar, kd, xdot, strict=True)]
