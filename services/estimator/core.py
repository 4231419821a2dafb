"""The estimator's step function: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

import numpy as np

from common.config import Config
from common.power_bound import PowerBoundGains, p_plus_step
from common.types import PPlus, Telemetry

M_AXES = 3


def power_bound_gains(cfg: Config) -> PowerBoundGains:
    c = cfg.controller
    return PowerBoundGains(
        beta_c=np.asarray(c.beta_c[:M_AXES], dtype=float),
        gamma_c=np.asarray(c.gamma_c[:M_AXES], dtype=float),
        p_min=c.p_min,
        p_max=c.p_max,
        p_band_w=c.p_band_w,
        law=c.p_plus_law,
    )


class EstimatorCore:
    """Learns the smallest power bound the task needs; holds p_plus_initial when disabled."""

    def __init__(self, cfg: Config) -> None:
        self.enabled = cfg.controller.adapt_p_plus
        self.gains = power_bound_gains(cfg)
        self.dt = cfg.robot.dt_s
        self.p_plus = np.full(M_AXES, cfg.controller.p_plus_initial)

    def step(self, tel: Telemetry) -> PPlus:
        if self.enabled and tel.running:  # adaptation stands still unless running (ERRATA.md)
            self.p_plus = p_plus_step(self.p_plus, tel.gamma, tel.eps, tel.p, self.gains, self.dt)
        return PPlus(seq=tel.seq, p_plus_w=self.p_plus)
