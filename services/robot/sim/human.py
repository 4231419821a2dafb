"""The hrc scenario's person: a trapezoidal force profile against the push (pure, shared by plants)."""

from __future__ import annotations

from upaa.common.config import ScenarioConfig


def human_force(t: float, sc: ScenarioConfig) -> float:
    """Force magnitude [N] at time t [s]: 0 until human_start_s, a linear ramp to human_peak_n
    over human_ramp_s, a hold of human_hold_s, a linear release over human_release_s, then 0.
    Zero outside the hrc scenario. The plant applies it on the box against the push direction.
    """
    if sc.name != "hrc":
        return 0.0
    peak, s = sc.human_peak_n, t - sc.human_start_s
    if s < 0.0:
        return 0.0
    if s < sc.human_ramp_s:
        return peak * s / sc.human_ramp_s
    s -= sc.human_ramp_s
    if s < sc.human_hold_s:
        return peak
    s -= sc.human_hold_s
    if s < sc.human_release_s:
        return peak * (1.0 - s / sc.human_release_s)
    return 0.0
