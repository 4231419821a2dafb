"""Damped least-squares differential IK: a TCP velocity and pose target to joint velocities."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np
import pinocchio as pin
from numba import njit, types

from upaa.common.config import ControllerConfig
from upaa.common.jit import sources_digest
from upaa.common.model import blas
from upaa.common.model.kinematics import KinState

_DEFAULT = ControllerConfig()  # the [controller] ik_* defaults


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
    # R_des R^T by ndarray.dot: the same BLAS call as @, at half its per-call cost
    rot_err = pin.log3(np.asarray(R_des, dtype=float).dot(st.R.T))
    qd, pos_err, scale, info = _qd(
        np.ascontiguousarray(st.J), v_des, p_des, st.p, rot_err, pos_gain, rot_gain, damping * damping, qd_max
    )
    if info != 0:  # LAPACK found an exactly singular factor: np.linalg.solve's error
        raise np.linalg.LinAlgError("Singular matrix")
    return IkResult(qd, pos_err, rot_err, scale)


# The rest of the IK, compiled (numba; one explicit signature of exact types, so a call takes numba's fast
# path, loaded from its cache at import): numpy's BLAS and LAPACK calls with numpy's arguments (blas.py),
# the per-element steps in the same IEEE operations and order as the numpy forms they replaced.
_VEC = types.float64[::1]
_SIGNATURE = types.Tuple((_VEC, _VEC, types.float64, types.int64))(
    types.float64[:, ::1], _VEC, _VEC, _VEC, _VEC, types.float64, types.float64, types.float64, _VEC
)


def _compile(blas_digest: str):
    @njit(_SIGNATURE, cache=True)
    def qd(J, v_des, p_des, p, rot_err, pos_gain, rot_gain, damping_sq, qd_max):
        """J^T (J J^T + lambda^2 I)^-1 [v_des + kp (p_des - p); kr rot_err], limited, for a C-contiguous
        (6, n) J: returns qd, p_des - p, the scale and LAPACK's info (0: solved)."""
        _ = blas_digest  # in the closure, so in numba's cache key: a change of blas.py recompiles
        n = J.shape[1]
        A = np.zeros((6, 6))
        # J.dot(J.T), as numpy's dot does it for a C-contiguous J: syrk's upper triangle, mirrored
        blas.dsyrk(blas.ROW_MAJOR, blas.UPPER, blas.NO_TRANS, 6, n, 1.0, J.ctypes, n, 0.0, A.ctypes, 6)
        for i in range(6):
            for j in range(i + 1, 6):
                A[j, i] = A[i, j]
        # + lambda^2 I, as numpy adds the diagonal matrix (off the diagonal + 0.0: a -0.0 becomes 0.0)
        for i in range(6):
            for j in range(6):
                A[i, j] = A[i, j] + (damping_sq if i == j else 0.0)
        pos_err = np.empty(3)
        x = np.empty(6)  # the twist, then (LAPACK's B) the solution
        for i in range(3):
            pos_err[i] = p_des[i] - p[i]
            x[i] = v_des[i] + pos_gain * pos_err[i]
            x[3 + i] = rot_gain * rot_err[i]
        # np.linalg.solve: dgesv on its own copy of A (A is symmetric: its rows are LAPACK's columns)
        ints = np.array((6, 1, 6, 6, 0))  # n, nrhs, lda, ldb, info
        ipiv = np.empty(6, dtype=np.int64)
        blas.dgesv(ints[0:].ctypes, ints[1:].ctypes, A.ctypes, ints[2:].ctypes, ipiv.ctypes, x.ctypes,
                   ints[3:].ctypes, ints[4:].ctypes)  # fmt: skip
        # J.T.dot(x): numpy sees J.T as Fortran-ordered (n, 6), so a column-major gemv
        y = np.zeros(n)
        blas.dgemv(blas.COL_MAJOR, blas.NO_TRANS, n, 6, 1.0, J.ctypes, n, x.ctypes, 1, 0.0, y.ctypes, 1)
        out, scale = _limited(y, qd_max)
        return out, pos_err, scale, ints[4]

    return qd


@njit(types.Tuple((_VEC, types.float64))(_VEC, _VEC), cache=True)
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


_qd = _compile(sources_digest(blas))


def solver(kin: Kinematics, controller: ControllerConfig) -> Callable[..., np.ndarray]:
    """solve_at() with a controller configuration's ik_* gains, as the controller calls it:
    (kinematic state at q, v_des, p_des, R_des) -> qd."""
    c, qd_max = controller, kin.qd_max

    def qd(st: KinState, v_des: np.ndarray, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        return solve_at(st, qd_max, v_des, p_des, R_des, c.ik_damping, c.ik_pos_gain, c.ik_rot_gain).qd

    return qd
