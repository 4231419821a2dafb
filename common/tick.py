"""What one tick shares across the cores: the admittance axes and the limits before the supervisor's first."""

from __future__ import annotations

import numpy as np

from upaa.common.config import Config
from upaa.common.law import tank
from upaa.common.wire.messages import Lifecycle, Limits

M_AXES = 3  # the admittance runs on x, y, z; the IK holds the orientation (docs/paper.md, "Axes")


def axes(values: tuple) -> np.ndarray:
    """The admittance axes' entries of a six-axis configuration vector (Table I lists x..rz)."""
    return np.asarray(values[:M_AXES], dtype=float)


def initial_limits(cfg: Config) -> Limits:
    """limits(-1): what the controller uses before the supervisor's first limits, in every mode."""
    t0_j = cfg.tank.initial_j
    return Limits(
        seq=-1,
        p_plus_w=np.full(M_AXES, cfg.controller.p_plus_initial),
        alpha=tank.alpha_of(t0_j, cfg.tank),
        phi=tank.phi_of(t0_j, cfg.tank),
        tank_energy_j=t0_j,
        lifecycle=Lifecycle.INIT,
    )
