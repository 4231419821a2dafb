"""The simulated robot behind the stand-in: plants by robot.env, the scene, the person, the viewer."""

from __future__ import annotations

from upaa.common.config import Config
from upaa.services.robot.sim.plant import Plant

PLANTS = ("pointmass", "mujoco")  # robot.env values with a simulated plant


def make_plant(cfg: Config) -> Plant:
    """The plant robot.env names; MuJoCo is imported only for "mujoco"."""
    if cfg.robot.env == "pointmass":
        from upaa.services.robot.sim.pointmass import PointmassPlant

        return PointmassPlant(cfg)
    if cfg.robot.env == "mujoco":
        from upaa.services.robot.sim.mujoco_plant import MujocoUr10ePlant

        return MujocoUr10ePlant(cfg)
    raise ValueError(
        f"robot.env={cfg.robot.env!r} has no simulated plant (one of {list(PLANTS)} simulates; "
        "a real UR runs with `upaa run robot-ur`)"
    )
