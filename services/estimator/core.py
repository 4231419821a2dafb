"""The estimator's step function: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

import numpy as np

from upaa.common import faults
from upaa.common.config import Config
from upaa.common.law.power_bound import PowerBoundGains, p_plus_step
from upaa.common.params import LiveParams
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
        self.fault_silent = faults.schedule(cfg.scenario.faults, "estimator.silent")
        self.fault_range = faults.schedule(cfg.scenario.faults, "estimator.out_of_range")
        self.out_of_range = np.full(M_AXES, faults.OUT_OF_RANGE_FACTOR * cfg.controller.p_max)
        self.params = LiveParams(cfg, "estimator")  # beta_c, gamma_c, p_min, p_max at tick boundaries

    def step(self, tel: Telemetry) -> PPlus | None:
        """p_plus(k); None when it publishes nothing (estimator.silent)."""
        changed = self.params.step(tel.seq, self.p_plus)
        if changed is not None:
            self.gains = power_bound_gains(changed)
            self.p_plus = np.clip(self.p_plus, self.gains.p_min, self.gains.p_max)
        if self.enabled and tel.running:  # adaptation stands still unless running (docs/paper.md)
            self.p_plus = p_plus_step(self.p_plus, tel.gamma, tel.eps, tel.p, self.gains, self.dt)
        t_s = tel.seq * self.dt  # tick time, the clock of the faults (docs/faults.md)
        if faults.active(self.fault_silent, t_s):
            return None
        return PPlus(
            seq=tel.seq, p_plus_w=self.out_of_range if faults.active(self.fault_range, t_s) else self.p_plus
        )
