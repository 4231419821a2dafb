"""The robot backends by name (robot.env): simulated plants, and the robot cores the robot service runs.

- BACKENDS / make_backend: the simulated plants (pointmass, mujoco) with their kinematics;
- ROBOTS / make_robot: what `upaa run robot` (and `robot-ur`) steps each tick, behind one contract,
  tick(cmd, enabled, veto) -> RobotState: RtdeCore over a simulated plant, or UrAdapter over ur_rtde.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from common.config import Config


class Backend(NamedTuple):
    plant: object  # a services.robot.plant.Plant
    kinematics: object  # forward(q) -> (p, R), jacobian(q) -> (6, n)


def _pointmass(cfg: Config) -> Backend:
    from common.kinematics import CartesianKinematics
    from services.robot.plants.pointmass import PointmassPlant

    plant = PointmassPlant(cfg)
    return Backend(plant, CartesianKinematics(plant.qd_max))


def _mujoco(cfg: Config) -> Backend:
    from common.kinematics import Ur10eKinematics
    from services.robot.plants.mujoco_ur10e import MujocoUr10ePlant

    plant = MujocoUr10ePlant(cfg)
    return Backend(plant, Ur10eKinematics(plant.xml))  # one model: the same MJCF


def make_controller_kinematics(cfg: Config):
    """(kinematics, ik, n_joints) for the controller, built from the same model as the plant."""
    from common.ik import solve_cfg

    if cfg.robot.env == "pointmass":
        from common.kinematics import CartesianKinematics
        from services.robot.plants.pointmass import QD_MAX

        kin = CartesianKinematics(QD_MAX)
    else:
        from common.kinematics import Ur10eKinematics
        from services.robot.plants import ur10e_model

        kin = Ur10eKinematics(ur10e_model.mjcf(cfg))
    gains = cfg.controller

    def ik(q, v_des, p_des, r_des):
        return solve_cfg(kin, q, v_des, p_des, r_des, gains).qd

    return kin, ik, kin.n


BACKENDS: dict[str, Callable[[Config], Backend]] = {"pointmass": _pointmass, "mujoco": _mujoco}


def make_backend(cfg: Config) -> Backend:
    if cfg.robot.env in ROBOTS and cfg.robot.env not in BACKENDS:
        raise ValueError(
            f"robot.env={cfg.robot.env!r} is a real robot with no simulated plant: use `upaa run robot-ur`, "
            f"or one of {sorted(BACKENDS)} to simulate"
        )
    try:
        return BACKENDS[cfg.robot.env](cfg)
    except KeyError:
        raise ValueError(f"robot.env must be one of {sorted(BACKENDS)}, got {cfg.robot.env!r}") from None


class Robot(NamedTuple):
    """What the robot service steps: core.reset() and core.tick(cmd, enabled, veto) -> RobotState,
    core.protective and core.unlock_protective_stop(), core.counters (a dataclass of counts)."""

    core: Any  # services.robot.rtde.RtdeCore or services.robot.ur_adapter.UrAdapter
    n_joints: int
    truth: Callable[[], np.ndarray] | None  # the ground-truth box position; None on a real robot
    simulated: bool  # a stand-in: it may serve RTDE itself (robot.rtde_port) and emulate the CAN F/T
    close: Callable[[], None]


def _simulated(cfg: Config) -> Robot:
    from services.robot.rtde import RtdeCore

    core = RtdeCore(make_backend(cfg).plant, cfg)
    return Robot(core, core.n, lambda: core.reading.box_pos, True, lambda: None)


def _ur(cfg: Config) -> Robot:
    """The real UR10e at robot.ur_host; raises UrConnectionError quickly if it is unreachable."""
    from services.robot.ur_adapter import N_JOINTS, connect

    adapter = connect(cfg)
    return Robot(adapter, N_JOINTS, None, False, adapter.close)


ROBOTS: dict[str, Callable[[Config], Robot]] = {"pointmass": _simulated, "mujoco": _simulated, "ur": _ur}


def make_robot(cfg: Config) -> Robot:
    try:
        factory = ROBOTS[cfg.robot.env]
    except KeyError:
        raise ValueError(f"robot.env must be one of {sorted(ROBOTS)}, got {cfg.robot.env!r}") from None
    return factory(cfg)
