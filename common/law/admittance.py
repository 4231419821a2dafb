"""The admittance of eq. (2) with its errors (4)-(5) and damping (7), stepped by semi-implicit Euler."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

DAMPING_VARIANTS = ("paper", "critical")


class AdmittanceState(NamedTuple):
    x: np.ndarray  # pose [m]
    xdot: np.ndarray  # velocity [m/s]


def pose_error(x_d: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x_err = x_d - x, eq. (4) [m]."""
    return x_d - x


def sliding_error(x_err: np.ndarray, xdot_err: np.ndarray, delta: float) -> np.ndarray:
    """eps = xdot_err + delta * x_err, eq. (5) [m/s]."""
    return xdot_err + delta * x_err


def damping_kd(kp: np.ndarray, mass_kg: np.ndarray, variant: str) -> np.ndarray:
    """Kd [N s/m], eq. (7): "paper" is 2*sqrt(Kp) as printed; "critical" is 2*sqrt(Kp*M).

    With M = 7 kg the paper's form is a damping ratio of 1/sqrt(7) = 0.38 (docs/paper.md).
    """
    if variant == "paper":
        return 2.0 * np.sqrt(kp)
    if variant == "critical":
        return 2.0 * np.sqrt(kp * mass_kg)
    raise ValueError(f"damping variant must be one of {DAMPING_VARIANTS}, got {variant!r}")


def euler_step(
    s: AdmittanceState, w_c_star: np.ndarray, w_ext: np.ndarray, mass_kg: np.ndarray, dt: float
) -> AdmittanceState:
    """Eq. (2): xdot(k+1) = xdot(k) + dt/M (w_c* + w_ext); x(k+1) = x(k) + dt xdot(k+1).

    The kinetic energy then changes by exactly dt xdot(k).F + dt^2 |F|^2 / (2M) per axis
    (F = w_c* + w_ext): the second term is the discrete residual the passivity test allows.
    """
    xdot = s.xdot + (dt / mass_kg) * (w_c_star + w_ext)
    return AdmittanceState(s.x + dt * xdot, xdot)


def kinetic_energy(xdot: np.ndarray, mass_kg: np.ndarray) -> float:
    """H_cl = xdot^T M xdot / 2, eq. (9) [J]."""
    return 0.5 * float(xdot @ (mass_kg * xdot))
