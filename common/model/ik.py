"""Damped least-squares differential IK: a TCP velocity and pose target to joint velocities."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np
import pinocchio as pin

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
    pos_err = np.asarray(p_des, dtype=float) - st.p
    rot_err = pin.log3(np.asarray(R_des, dtype=float) @ st.R.T)
    # the twist in plain floats (the same IEEE operations as numpy's, without its per-call cost)
    (vx, vy, vz), (ex, ey, ez), (rx, ry, rz) = (
        np.asarray(v_des, dtype=float).tolist(),
        pos_err.tolist(),
        rot_err.tolist(),
    )
    twist = np.array(
        (
            vx + pos_gain * ex,
            vy + pos_gain * ey,
            vz + pos_gain * ez,
            rot_gain * rx,
            rot_gain * ry,
            rot_gain * rz,
        )
    )
    J = st.J
    A = J @ J.T
    A += _damping_diagonal(damping)  # + lambda^2 I; off the diagonal x + 0.0 is x (a -0.0 becomes 0.0)
    qd = J.T @ _solve(A, twist)
    ratio = max([abs(v) / m for v, m in zip(qd.tolist(), qd_max.tolist(), strict=True)])
    if ratio > 1.0:
        scale = 1.0 / ratio
        return IkResult(qd * scale, pos_err, rot_err, scale)
    return IkResult(qd, pos_err, rot_err, 1.0)  # qd * 1.0 is qd, bit for bit


@functools.lru_cache(maxsize=8)
def _damping_diagonal(damping: float) -> np.ndarray:
    """lambda^2 I (6x6), made once per damping value; read-only, since it is shared."""
    d = np.diag(np.full(6, damping * damping))
    d.flags.writeable = False
    return d


def solver(kin: Kinematics, controller: ControllerConfig) -> Callable[..., np.ndarray]:
    """solve_at() with a controller configuration's ik_* gains, as the controller calls it:
    (kinematic state at q, v_des, p_des, R_des) -> qd."""
    c, qd_max = controller, kin.qd_max

    def qd(st: KinState, v_des: np.ndarray, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        return solve_at(st, qd_max, v_des, p_des, R_des, c.ik_damping, c.ik_pos_gain, c.ik_rot_gain).qd

    return qd
