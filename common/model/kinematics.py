"""TCP forward kinematics and Jacobians: the UR10e (pinocchio, from the arm's MJCF) and a point robot."""

from __future__ import annotations

import os
import tempfile
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from upaa.common.model import ur10e

POINT_QD_MAX = np.full(3, 1.0)  # the point robot's axis speed limits [m/s]


class Pose(NamedTuple):
    """TCP position [m] and rotation matrix, base frame."""

    p: np.ndarray  # (3,)
    R: np.ndarray  # (3, 3)


class KinState(NamedTuple):
    """FK and the LOCAL_WORLD_ALIGNED Jacobian from one pass."""

    p: np.ndarray  # (3,)
    R: np.ndarray  # (3, 3)
    J: np.ndarray  # (6, n): rows vx, vy, vz, wx, wy, wz


def model_from_mjcf(xml: str, joints: tuple[str, ...]) -> pin.Model:
    """Pinocchio reads MJCF only from a file: write a temporary one, keep just the named joints."""
    fd, path = tempfile.mkstemp(suffix=".xml")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(xml)
        model = pin.buildModelFromMJCF(path)
    finally:
        os.unlink(path)
    extra = [i for i in range(1, model.njoints) if model.names[i] not in joints]
    if extra:  # e.g. a free joint of a scene object
        model = pin.buildReducedModel(model, extra, pin.neutral(model))
    if tuple(model.names[1:]) != joints:
        raise ValueError(f"MJCF joints {tuple(model.names[1:])} differ from {joints}")
    return model


class Ur10eKinematics:
    """FK and Jacobian at the MJCF site `frame` ("tcp"), one pinocchio Data reused per call."""

    def __init__(self, xml: str | None = None, frame: str = "tcp") -> None:
        """xml: an MJCF holding the arm (default ur10e.arm_mjcf(); a scene's other joints are dropped)."""
        self.model = model_from_mjcf(xml or ur10e.arm_mjcf(), ur10e.JOINT_NAMES)
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(frame)
        if self.frame_id >= self.model.nframes:
            raise ValueError(f"frame {frame!r} is not in the MJCF")
        self.n = self.model.nv
        self.qd_max = np.asarray(ur10e.QD_MAX, dtype=float).copy()
        self._J = np.zeros((6, self.n))

    def forward(self, q: np.ndarray) -> Pose:
        pin.forwardKinematics(self.model, self.data, q)
        o = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        return Pose(o.translation.copy(), o.rotation.copy())

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED)

    def evaluate(self, q: np.ndarray) -> KinState:
        """FK and Jacobian with one kinematics pass (what a control tick needs)."""
        pin.computeJointJacobians(self.model, self.data, q)
        o = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        return KinState(o.translation.copy(), o.rotation.copy(), J)


class CartesianKinematics:
    """A 3-DoF Cartesian point robot: q is the TCP position, R = I, J = [I3; 0]."""

    def __init__(self, qd_max: np.ndarray = POINT_QD_MAX) -> None:
        self.n = 3
        self.qd_max = np.asarray(qd_max, dtype=float).copy()
        self._R = np.eye(3)
        self._J = np.vstack([np.eye(3), np.zeros((3, 3))])

    def forward(self, q: np.ndarray) -> Pose:
        return Pose(np.array(q, dtype=float), self._R.copy())

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        return self._J.copy()

    def evaluate(self, q: np.ndarray) -> KinState:
        return KinState(np.array(q, dtype=float), self._R.copy(), self._J.copy())


def for_env(env: str) -> Ur10eKinematics | CartesianKinematics:
    """The kinematics of robot.env's robot: the point robot for "pointmass", else the UR10e."""
    return CartesianKinematics() if env == "pointmass" else Ur10eKinematics()
