"""The estimator's step function: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

import numpy as np

from upaa.common.config import Config
from upaa.common.law.power_bound import PowerBoundGains, p_plus_step
from upaa.common.tick import M_AXES, axes
from upaa.common.wire.messages import PPlus, Telemetry


def power_bound_gains(cfg: Config) -> PowerBoundGains:
    c = cfg.controller
    return PowerBoundGains(axes(c.beta_c), axes(c.gamma_c), c.p_min, c.p_max, c.p_band_w, c.p_plus_law)


class EstimatorCore:
    """Learns the smallest power bound the task needs; holds p_plus_initial when disabled."""

    def __init__(self, cfg: Config) -> None:
        self.enabled = cfg.controller.adapt_p_plus
        self.gains = power_bound_gains(cfg)
        self.dt = cfg.robot.dt_s
        self.p_plus = np.full(M_AXES, cfg.controller.p_plus_initial)

    def step(self, tel: Telemetry) -> PPlus:
        if self.enabled and tel.running:  # adaptation stands still unless running (docs/paper.md)
            self.p_plus = p_plus_step(self.p_plus, tel.gamma, tel.eps, tel.p, self.gains, self.dt)
        return PPlus(seq=tel.seq, p_plus_w=self.p_plus)
