"""Time-varying scenarios, one law for both plants: the friction under the box along the push, its mass."""

from __future__ import annotations

from collections.abc import Sequence

from upaa.common.config import FrictionPatch, MassStep, ScenarioConfig


def friction_under(travel_m: float, s: ScenarioConfig) -> float:
    """The box's mean mu at box-centre travel travel_m: each patch weighs by the share of the footprint
    [travel - size/2, travel + size/2] it covers (a uniform box on a flat table presses evenly)."""
    half = 0.5 * s.box_size_m
    lo, hi = travel_m - half, travel_m + half
    mu = s.box_friction
    for p in s.friction_patches:
        share = max(0.0, min(hi, p.end_m) - max(lo, p.start_m)) / s.box_size_m
        mu += share * (p.mu - s.box_friction)
    return mu


def mass_at(t_s: float, s: ScenarioConfig) -> float:
    """The box mass at sim time t_s: box_mass plus every step taken by then [kg]."""
    return s.box_mass + sum(m.added_kg for m in s.mass_steps if m.time_s <= t_s)


def patch_edges(patches: Sequence[FrictionPatch], base_mu: float) -> list[tuple[float, float, float]]:
    """(travel_m, mu before, mu after) at each patch edge, in order along the push."""
    edges = []
    for p in patches:
        edges += [(p.start_m, base_mu, p.mu), (p.end_m, p.mu, base_mu)]
    return edges


def mass_edges(steps: Sequence[MassStep], box_mass: float) -> list[tuple[float, float, float]]:
    """(time_s, mass before, mass after) at each step [kg]."""
    edges, mass = [], box_mass
    for m in steps:
        edges.append((m.time_s, mass, mass + m.added_kg))
        mass += m.added_kg
    return edges
