"""The robot backends by name: each gives the plant and the kinematics the controller uses."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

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
    try:
        return BACKENDS[cfg.robot.env](cfg)
    except KeyError:
        raise ValueError(f"robot.env must be one of {sorted(BACKENDS)}, got {cfg.robot.env!r}") from None
