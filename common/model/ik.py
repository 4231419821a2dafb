"""Damped least-squares differential IK: a TCP velocity and pose target to joint velocities."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np
import pinocchio as pin
from numba import njit, types

from upaa.common.config import ControllerConfig
from upaa.common.model.kinematics import KinState

_DEFAULT = ControllerConfig()  # the [controller] ik_* defaults

try:  # np.linalg.solve's LAPACK gufunc without its Python checks: the same bits (docs/performance.md)
    from numpy.linalg import _umath_linalg

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        x = _umath_linalg.solve1(a, b, signature="dd->d")
        # anything but a finite answer takes np.linalg.solve's own path (it raises on a singular matrix);
        # the sum is finite only if every entry is (one that overflows takes that path too: the same bits)
        return x if math.isfinite(sum(x.tolist())) else np.linalg.solve(a, b)
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout
    _solve = np.linalg.solve


class Kinematics(Protocol):
    n: int
    qd_max: np.ndarray

    def evaluate(self, q: np.ndarray) -> KinState: ...


class IkResult(NamedTuple):
    qd: np.ndarray  # (n,) joint velocity command [rad/s], within qd_max
    pos_err: np.ndarray  # (3,) p_des - p [m]
    rot_err: np.ndarray  # (3,) log3(R_des R^T), base frame [rad]
    scale: float  # uniform factor applied to respect qd_max (1 = not limited)


def solve(
    kin: Kinematics,
    q: np.ndarray,
    v_des: np.ndarray,
    p_des: np.ndarray,
    R_des: np.ndarray,
    damping: float = _DEFAULT.ik_damping,
    pos_gain: float = _DEFAULT.ik_pos_gain,
    rot_gain: float = _DEFAULT.ik_rot_gain,
) -> IkResult:
    """qd = J^T (J J^T + lambda^2 I)^-1 [v_des + kp (p_des - p); kr log3(R_des R^T)], then scaled.

    damping, pos_gain, rot_gain are controller.ik_damping, ik_pos_gain, ik_rot_gain. The gains
    close the loop on the pose so integration drift and the damping bias cannot accumulate; the
    speed limit is met by scaling the whole vector, which keeps the TCP direction.
    """
    v_des, p_des = np.array(v_des, dtype=float), np.array(p_des, dtype=float)  # the IK's exact types
    return solve_at(kin.evaluate(q), kin.qd_max, v_des, p_des, R_des, damping, pos_gain, rot_gain)


def solve_at(
    st: KinState,
    qd_max: np.ndarray,
    v_des: np.ndarray,
    p_des: np.ndarray,
    R_des: np.ndarray,
    damping: float,
    pos_gain: float,
    rot_gain: float,
) -> IkResult:
    """solve() from a kinematic state already evaluated at q (the controller evaluates it once a tick)."""
    # R_des R^T, J J^T and J^T x by ndarray.dot: the same BLAS calls as @, at half its per-call cost
    rot_err = pin.log3(np.asarray(R_des, dtype=float).dot(st.R.T))
    J = st.J
    A = J.dot(J.T)
    twist, pos_err = _twist(v_des, p_des, st.p, rot_err, pos_gain, rot_gain, A, damping * damping)
    qd, scale = _limited(J.T.dot(_solve(A, twist)), qd_max)
    return IkResult(qd, pos_err, rot_err, scale)


# The IK's per-element steps, compiled (numba; one explicit signature of exact types, so a call takes
# numba's fast path, loaded from its cache at import): the same IEEE operations in the same order as the
# numpy forms they replaced, without their per-call cost.
_VEC = types.float64[::1]
_MAT = types.float64[:, ::1]


@njit(types.Tuple((types.float64[::1], types.float64[::1]))(
    _VEC, _VEC, _VEC, _VEC, types.float64, types.float64, _MAT, types.float64
), cache=True)  # fmt: skip
def _twist(v_des, p_des, p, rot_err, pos_gain, rot_gain, A, damping_sq):
    """[v_des + kp (p_des - p); kr rot_err], and A + lambda^2 I in place (off the diagonal, + 0.0 as
    numpy's add of the diagonal matrix does: a -0.0 becomes 0.0). Returns the twist and p_des - p."""
    pos_err = np.empty(3)
    twist = np.empty(6)
    for i in range(3):
        pos_err[i] = p_des[i] - p[i]
        twist[i] = v_des[i] + pos_gain * pos_err[i]
        twist[3 + i] = rot_gain * rot_err[i]
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            A[i, j] = A[i, j] + (damping_sq if i == j else 0.0)
    return twist, pos_err


@njit(types.Tuple((types.float64[::1], types.float64))(_VEC, _VEC), cache=True)
def _limited(qd, qd_max):
    """qd scaled as a whole so that every |qd_i| <= qd_max_i (the direction kept), and the scale; the
    largest ratio found as Python's max() finds it (a NaN is not scaled: the controller zeroes it)."""
    ratio = abs(qd[0]) / qd_max[0]
    for i in range(1, len(qd)):
        r = abs(qd[i]) / qd_max[i]
        if r > ratio:
            ratio = r
    out = np.empty(len(qd))
    scale = 1.0 / ratio if ratio > 1.0 else 1.0
    for i in range(len(qd)):
        out[i] = qd[i] * scale if ratio > 1.0 else qd[i]  # qd * 1.0 is qd, bit for bit
    return out, scale


def solver(kin: Kinematics, controller: ControllerConfig) -> Callable[..., np.ndarray]:
    """solve_at() with a controller configuration's ik_* gains, as the controller calls it:
    (kinematic state at q, v_des, p_des, R_des) -> qd."""
    c, qd_max = controller, kin.qd_max

    def qd(st: KinState, v_des: np.ndarray, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        return solve_at(st, qd_max, v_des, p_des, R_des, c.ik_damping, c.ik_pos_gain, c.ik_rot_gain).qd

    return qd
