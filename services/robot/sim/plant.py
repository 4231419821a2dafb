"""What a physical (or simulated) robot offers the RTDE core: joint-velocity in, sensors out."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np


class PlantReading(NamedTuple):
    """One sample of the plant after a step, all in the robot base frame."""

    q: np.ndarray  # (n,) joint positions [rad] (Cartesian plants: [m])
    qd: np.ndarray  # (n,) joint velocities [rad/s]
    tcp_pose: np.ndarray  # (6,) position [m] and rotation vector [rad]
    tcp_speed: np.ndarray  # (6,) linear [m/s] and angular [rad/s]
    tcp_force: np.ndarray  # (6,) wrench the world exerts on the tool [N, Nm], gravity-compensated
    box_pos: np.ndarray  # (3,) ground-truth box position [m] (simulation only)


class Plant(Protocol):
    """A robot the RTDE core can drive. `step` follows the joint-velocity profile it is given."""

    n_joints: int
    qd_max: np.ndarray  # (n,) joint speed limits [rad/s]

    def reset(self) -> PlantReading: ...

    def step(self, qd_target: np.ndarray, dt: float, t: float) -> PlantReading:
        """Advance by dt [s] (simulation time t at the start) tracking qd_target [rad/s]."""
        ...
