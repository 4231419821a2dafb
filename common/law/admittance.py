"""The admittance of eq. (2) with its errors (4)-(5) and damping (7), stepped by semi-implicit Euler."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

DAMPING_VARIANTS = ("paper", "critical")


class AdmittanceState(NamedTuple):
    x: np.ndarray  # pose [m]
    xdot: np.ndarray  # velocity [m/s]


# Per-axis loops over vectors in, arrays out: plain Python that numba also compiles (common/law/floats.py
# says why, common/law/compiled.py how).


@register_jitable
def pose_error(x_d, x) -> np.ndarray:
    """x_err = x_d - x, eq. (4) [m]."""
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = x_d[i] - x[i]
    return out


@register_jitable
def sliding_error(x_err, xdot_err, delta: float) -> np.ndarray:
    """eps = xdot_err + delta * x_err, eq. (5) [m/s]."""
    out = np.empty(len(x_err))
    for i in range(len(x_err)):
        out[i] = xdot_err[i] + delta * x_err[i]
    return out


@register_jitable
def damping_kd(kp, mass_kg, variant: str) -> np.ndarray:
    """Kd [N s/m], eq. (7): "paper" is 2*sqrt(Kp) as printed; "critical" is 2*sqrt(Kp*M).

    With M = 7 kg the paper's form is a damping ratio of 1/sqrt(7) = 0.38 (docs/paper.md). Kp is never
    negative (controller.kp0 >= 0 bounds it below, eq. 23's clamp).
    """
    if variant != "paper" and variant != "critical":
        raise ValueError("damping variant must be one of ('paper', 'critical')")
    out = np.empty(len(kp))
    for i in range(len(kp)):
        out[i] = 2.0 * math.sqrt(kp[i]) if variant == "paper" else 2.0 * math.sqrt(kp[i] * mass_kg[i])
    return out


@register_jitable
def euler_step(s: AdmittanceState, w_c_star, w_ext, mass_kg, dt: float) -> AdmittanceState:
    """Eq. (2): xdot(k+1) = xdot(k) + dt/M (w_c* + w_ext); x(k+1) = x(k) + dt xdot(k+1).

    The kinetic energy then changes by exactly dt xdot(k).F + dt^2 |F|^2 / (2M) per axis
    (F = w_c* + w_ext): the second term is the discrete residual the passivity test allows.
    """
    n = len(s.x)
    x, xdot = np.empty(n), np.empty(n)
    for i in range(n):
        xdot[i] = s.xdot[i] + (dt / mass_kg[i]) * (w_c_star[i] + w_ext[i])
        x[i] = s.x[i] + dt * xdot[i]
    return AdmittanceState(x, xdot)


def kinetic_energy(xdot: np.ndarray, mass_kg: np.ndarray) -> float:
    """H_cl = xdot^T M xdot / 2, eq. (9) [J]."""
    return 0.5 * float(xdot @ (mass_kg * xdot))
