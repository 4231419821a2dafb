"""The controller's non-finite fallbacks: no non-finite speedj goes out, no non-finite F/T comes in."""

import math

import numpy as np

from upaa.common.config import load_config
from upaa.common.tick import initial_limits
from upaa.common.wire.messages import Lifecycle, RobotState
from upaa.services.controller.core import ControllerCore
from upaa.services.controller.ft_source import RtdeFtSource

CFG = load_config(overrides=['robot.env="pointmass"'])


def state(force_y: float) -> RobotState:
    force = np.array([0.0, force_y, 0.0, 0.0, 0.0, 0.0])
    return RobotState(0.0, 0, np.zeros(3), np.zeros(3), np.zeros(6), np.zeros(6), force)


def running_core() -> ControllerCore:
    core = ControllerCore.for_robot(CFG)  # the point mass's Cartesian kinematics and its IK
    idle = initial_limits(CFG)
    for _ in range(CFG.ft.tare_ticks):
        core.step(state(0.0), idle)  # the tare window
    return core


def test_a_non_finite_command_becomes_a_stop():
    limits = initial_limits(CFG)._replace(seq=0, lifecycle=Lifecycle.RUNNING)
    good = running_core().step(state(-20.0), limits)
    assert np.all(np.isfinite(good.speedj.qd)) and np.any(good.speedj.qd != 0.0)  # the control: it moves
    bad = running_core().step(state(math.nan), limits)
    assert not np.all(np.isfinite(bad.telemetry.w_ext))  # the NaN reached the law
    assert np.all(bad.speedj.qd == 0.0)  # but never the robot


def test_the_rtde_ft_source_drops_a_non_finite_wrench():
    src = RtdeFtSource(CFG.ft.timeout_ms)
    src.request(state(-20.0))
    assert src.read(0.0)[1] == -20.0  # the control
    src.request(state(math.inf))
    assert src.read(0.002) is None
