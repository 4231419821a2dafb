"""The supervisor's contact_force and workspace checks, tripped by scenarios in process, never by hand."""

from __future__ import annotations

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.services.runs.inprocess import run_inprocess

# A box no push can move at the shipped force limits: Coulomb mu m g = 1.5 * 50 kg * 9.81 = 736 N,
# five times controller.force_limit_n (140 N). Both are the largest values the config accepts.
WALL = ["scenario.box_mass=50", "scenario.box_friction=1.5"]
# How late the veto may come after the series crosses the limit. Row k of the series is state(k), which
# the supervisor checks in its tick k (docs/architecture.md, "One tick"): 0 today. One more tick would
# still be a correct check on a state one tick old; anything later is a check that missed a crossing.
LATE_TICKS = 1


def run(*sets: str):
    cfg = load_config(overrides=list(sets))
    return cfg, run_inprocess(cfg)


def first_tick(above: np.ndarray) -> int:
    """The first tick where above holds (in process, row k of the series is tick k)."""
    assert above.any(), "the series never crossed the limit"
    return int(np.argmax(above))


def contact_force_n(series: dict) -> np.ndarray:
    return np.linalg.norm(series["force"], axis=1)  # |F| of the sensor, as the supervisor takes it


def assert_vetoed_at_crossing(result, reason: str, crossing: int) -> None:
    s = result.summary
    assert s["veto_reason"] == reason, s["veto_reason"]
    assert crossing <= s["veto_tick"] <= crossing + LATE_TICKS, (s["veto_tick"], crossing)
    assert s["vetoed"]


@pytest.mark.parametrize(("env", "gap_m"), [("pointmass", 0.0), ("mujoco", 0.05)])
def test_pushing_into_a_wall_trips_contact_force(env, gap_m):
    """The wall's reaction outruns the controller's force clamp: an impact, not the steady push.

    Point mass, from contact at rest: rigid inelastic contact, so the wall's reaction on the first
    tick of motion is the impulse m dv / dt (50 kg * 8.8 mm/s / 2 ms = 221 N). From a gap, the same
    impact at 0.1 m/s puts so much F.v through the sensor that measured_power latches first.
    MuJoCo, closing a 5 cm gap at the task's 0.1 m/s: the soft contact's force rises over a few
    ticks, faster than the admittance yields (153.8 N against contact_force_max_n = 150 N).
    """
    cfg, result = run(f'robot.env="{env}"', *WALL, f"scenario.initial_gap_m={gap_m}", "task.distance=0.3")
    force = contact_force_n(result.series)
    limit = cfg.supervisor.contact_force_max_n
    crossing = first_tick(force > limit)
    assert_vetoed_at_crossing(result, "contact_force", crossing)
    assert result.series["running"][crossing] == 1.0  # the push was under way, not a start-up transient
    assert np.all(force[:crossing] <= limit)
    assert result.summary["box_travel_m"] < 1e-3  # a wall: the box did not give way


def test_pressing_into_a_wall_at_rest_stays_below_contact_force_in_mujoco():
    """The finding: a quasi-static press cannot trip contact_force at the shipped limits.

    From contact at rest, the controller's force clamp (controller.force_limit_n = 140 N) holds the
    press below contact_force_max_n (150 N): the peak is about 147 N. Positive control: the press
    did reach the clamp, so it was the clamp and not a weak push that kept the force down.
    """
    cfg, result = run('robot.env="mujoco"', *WALL, "task.distance=1.0")
    force = contact_force_n(result.series)
    assert force.max() >= cfg.controller.force_limit_n  # it pushed as hard as the controller may
    assert force.max() < cfg.supervisor.contact_force_max_n
    assert not result.summary["vetoed"] and result.summary["veto_reason"] == ""


def test_a_task_longer_than_the_workspace_trips_workspace():
    """A push along base X from x = 0.6 m with x_d running to 2.6 m, past workspace_max x = 1.6 m.

    Along X because the default push axis (Y, from -0.8 m to workspace_max y = 2.2 m) would need 3 m
    of travel, which the shipped 25 J tank cannot pay for (the push stalls at y = 2.13 m).
    """
    cfg, result = run('robot.env="pointmass"', "task.axis=0", "task.distance=2.0")
    x = result.series["tcp"][:, 0]
    x_max = cfg.supervisor.workspace_max[0]
    crossing = first_tick(x > x_max)
    assert_vetoed_at_crossing(result, "workspace", crossing)
    assert np.all(x[:crossing] <= x_max) and x[crossing] - x_max < 1e-3  # crossed, not jumped
    assert result.series["x_d"][crossing, 0] > x_max  # the task asked for it
