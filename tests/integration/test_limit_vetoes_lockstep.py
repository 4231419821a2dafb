"""contact_force from a wall, distributed in lockstep (`upaa up --mode lockstep --env pointmass`)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.integration.realtime import STOPPED, speed
from upaa.common.config import load_config
from upaa.common.wire.messages import SAFETY_MODE_PROTECTIVE_STOP
from upaa.services.runs.distributed import System
from upaa.services.runs.inprocess import run_inprocess

pytestmark = pytest.mark.integration
# A box no push can move at the shipped limits (tests/unit/test_limit_vetoes.py), from contact at rest.
WALL = ['robot.env="pointmass"', "scenario.box_mass=50", "scenario.box_friction=1.5", "task.distance=0.3"]
# The stop budget of the kill-switch tests (tests/integration/test_system.py), 50 ms, in 2 ms ticks.
STOP_TICKS = 25


def test_a_wall_trips_contact_force_in_lockstep_and_the_robot_stops():
    cfg = load_config(overrides=WALL)
    local = run_inprocess(cfg)
    with System(cfg, "lockstep") as system:  # what `upaa up --mode lockstep` runs
        end = system.wait_for_end(timeout_s=120)
        veto = system.collector.veto()
        assert veto is not None, "no veto"
        deadline = time.monotonic() + 30  # the robot goes on ticking after the veto, stopped
        while max(system.collector.state) < veto.seq + STOP_TICKS and time.monotonic() < deadline:
            time.sleep(0.05)
        result = system.result(end)
        states = system.collector.state.copy()
    limit = cfg.supervisor.contact_force_max_n
    force = {k: float(np.linalg.norm(st.actual_TCP_force[:3])) for k, st in states.items()}
    crossing = min(k for k, f in force.items() if f > limit)
    assert all(k in force for k in range(crossing + 1))  # lockstep: every state from state(0)
    assert (result.summary["veto_reason"], veto.veto_reason) == ("contact_force", "contact_force")
    assert crossing <= result.summary["veto_tick"] == veto.seq <= crossing + 1  # within a tick
    assert (local.summary["veto_reason"], local.summary["veto_tick"]) == ("contact_force", veto.seq)
    assert speed(states[veto.seq]) > 5 * STOPPED  # moving into the wall (8.8 mm/s) when the veto latched
    after = [k for k in range(veto.seq + 1, veto.seq + STOP_TICKS + 1) if speed(states[k]) < STOPPED]
    assert after, f"still moving {STOP_TICKS} ticks after the veto"
    assert all(speed(states[k]) < STOPPED for k in range(after[0], veto.seq + STOP_TICKS + 1))
    assert states[veto.seq + STOP_TICKS].safety_mode == SAFETY_MODE_PROTECTIVE_STOP
