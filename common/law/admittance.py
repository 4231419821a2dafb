"""The admittance of eq. (2) with its errors (4)-(5) and damping (7), stepped by semi-implicit Euler."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

DAMPING_VARIANTS = ("paper", "critical")


class AdmittanceState(NamedTuple):
    x: np.ndarray  # pose [m]
    xdot: np.ndarray  # velocity [m/s]


# The errors and the damping take and return per-axis floats, as common/law/floats.py says; the state is
# kept in arrays, which the telemetry and the IK take.


def pose_error(x_d: Sequence[float], x: Sequence[float]) -> list[float]:
    """x_err = x_d - x, eq. (4) [m]."""
    return [a - b for a, b in zip(x_d, x, strict=True)]


def sliding_error(x_err: Sequence[float], xdot_err: Sequence[float], delta: float) -> list[float]:
    """eps = xdot_err + delta * x_err, eq. (5) [m/s]."""
    return [v + delta * e for e, v in zip(x_err, xdot_err, strict=True)]


def damping_kd(kp: Sequence[float], mass_kg: Sequence[float], variant: str) -> list[float]:
    """Kd [N s/m], eq. (7): "paper" is 2*sqrt(Kp) as printed; "critical" is 2*sqrt(Kp*M).

    With M = 7 kg the paper's form is a damping ratio of 1/sqrt(7) = 0.38 (docs/paper.md). Kp is never
    negative (controller.kp0 >= 0 bounds it below, eq. 23's clamp).
    """
    if variant == "paper":
        return [2.0 * math.sqrt(k) for k in kp]
    if variant == "critical":
        return [2.0 * math.sqrt(k * m) for k, m in zip(kp, mass_kg, strict=True)]
    raise ValueError(f"damping variant must be one of {DAMPING_VARIANTS}, got {variant!r}")


def euler_step(
    s: AdmittanceState, w_c_star: Sequence[float], w_ext: Sequence[float], mass_kg: Sequence[float], dt: float
) -> AdmittanceState:
    """Eq. (2): xdot(k+1) = xdot(k) + dt/M (w_c* + w_ext); x(k+1) = x(k) + dt xdot(k+1).

    The kinetic energy then changes by exactly dt xdot(k).F + dt^2 |F|^2 / (2M) per axis
    (F = w_c* + w_ext): the second term is the discrete residual the passivity test allows.
    """
    xdot = [
        v + (dt / m) * (wc + we)
        for v, m, wc, we in zip(s.xdot.tolist(), mass_kg, w_c_star, w_ext, strict=True)
    ]
    return AdmittanceState(
        np.array([x + dt * v for x, v in zip(s.x.tolist(), xdot, strict=True)]), np.array(xdot)
    )


def kinetic_energy(xdot: np.ndarray, mass_kg: np.ndarray) -> float:
    """H_cl = xdot^T M xdot / 2, eq. (9) [J]."""
    return 0.5 * float(xdot @ (mass_kg * xdot))
