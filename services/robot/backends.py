"""The robot cores the robot service steps, by robot.env: the stand-in over a plant, or a real UR10e.

Both keep one contract, tick(cmd, enabled, veto) -> RobotState (services/robot/contract.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from upaa.common.config import Config


class Robot(NamedTuple):
    """What the robot service steps: core.reset() and core.tick(cmd, enabled, veto) -> RobotState,
    core.protective and core.unlock_protective_stop(), core.counters (a dataclass of counts)."""

    core: Any  # upaa.services.robot.core.RtdeCore or upaa.services.robot.ur.UrAdapter
    n_joints: int
    truth: Callable[[], np.ndarray] | None  # the ground-truth box position; None on a real robot
    simulated: bool  # a stand-in: it may serve RTDE itself (robot.rtde_port) and emulate the CAN F/T
    close: Callable[[], None]


def _simulated(cfg: Config) -> Robot:
    from upaa.services.robot.core import RtdeCore
    from upaa.services.robot.sim import make_plant

    core = RtdeCore(make_plant(cfg), cfg)
    return Robot(core, core.n, lambda: core.reading.box_pos, True, lambda: None)


def _ur(cfg: Config) -> Robot:
    """The real UR10e at robot.ur_host; raises UrConnectionError quickly if it is unreachable."""
    from upaa.services.robot.ur import N_JOINTS, connect

    adapter = connect(cfg)
    return Robot(adapter, N_JOINTS, None, False, adapter.close)


ROBOTS: dict[str, Callable[[Config], Robot]] = {"pointmass": _simulated, "mujoco": _simulated, "ur": _ur}


def make_robot(cfg: Config) -> Robot:
    try:
        factory = ROBOTS[cfg.robot.env]
    except KeyError:
        raise ValueError(f"robot.env must be one of {sorted(ROBOTS)}, got {cfg.robot.env!r}") from None
    return factory(cfg)
