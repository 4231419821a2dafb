"""Tracking errors and the sliding variable eps of eqs. (4)-(5)."""

from __future__ import annotations

import numpy as np


def pose_error(x_d: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x_err = x_d - x, eq. (4) [m]."""
    return x_d - x


def sliding_error(x_err: np.ndarray, xdot_err: np.ndarray, delta: float) -> np.ndarray:
    """eps = xdot_err + delta * x_err, eq. (5) [m/s]."""
    return xdot_err + delta * x_err
