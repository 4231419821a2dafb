"""The admittance dynamics M x_ddot = w_c* + w_ext, eq. (2), integrated by semi-implicit Euler."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class AdmittanceState(NamedTuple):
    x: np.ndarray  # pose [m]
    xdot: np.ndarray  # velocity [m/s]


def integrate(
    s: AdmittanceState, w_c_star: np.ndarray, w_ext: np.ndarray, mass_kg: np.ndarray, dt: float
) -> AdmittanceState:
    """xdot(k+1) = xdot(k) + dt/M (w_c* + w_ext); x(k+1) = x(k) + dt xdot(k+1).

    The kinetic energy then changes by exactly dt xdot(k).F + dt^2 |F|^2 / (2M) per axis
    (F = w_c* + w_ext): the second term is the discrete residual the passivity test allows.
    """
    xdot = s.xdot + (dt / mass_kg) * (w_c_star + w_ext)
    return AdmittanceState(s.x + dt * xdot, xdot)


def kinetic_energy(xdot: np.ndarray, mass_kg: np.ndarray) -> float:
    """H_cl = xdot^T M xdot / 2, eq. (9) [J]."""
    return 0.5 * float(xdot @ (mass_kg * xdot))
