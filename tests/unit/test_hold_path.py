"""After a HOLD the push goes on along its planned path: x_d restarts at the measured pose (bumpless), its
task clock stepped back by the lead it had, so the push still ends where it was planned to."""

from __future__ import annotations

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.services.runs.inprocess import run_inprocess

SETS = ['robot.env="pointmass"', "task.distance=0.3"]
HOLD = 'scenario.faults=["supervisor.stale_state@1+0.1"]'  # one hold of about 200 ms (docs/faults.md)


@pytest.fixture(scope="module")
def runs():
    plain, held = (run_inprocess(load_config(overrides=sets)) for sets in (SETS, [*SETS, HOLD]))
    assert plain.summary["holds"] == 0 and held.summary["holds"] == 1 and not held.summary["vetoed"]
    return plain, held, load_config(overrides=SETS).task.axis


def test_the_push_resumes_bumpless_at_the_measured_pose(runs):
    _, held, axis = runs
    d = held.series
    running = d["running"].astype(bool)
    resumed = int(np.flatnonzero(running[1:] & ~running[:-1])[-1]) + 1  # the first RUNNING after the hold
    before = int(np.flatnonzero(running[:resumed] & ~np.roll(running, -1)[:resumed])[-1])  # the last before
    assert d["x_err"][before, axis] > 0.05  # the lead the push had built over the box
    assert d["x_err"][resumed, axis] == pytest.approx(0.0, abs=1e-12)  # x_d = x = the measured pose
    assert d["xdot"][resumed, axis] == 0.0  # from rest


def test_the_push_ends_where_it_was_planned_and_keeps_most_of_its_travel(runs):
    plain, held, axis = runs
    task, dt = load_config(overrides=SETS).task, 0.002
    end_plain, end_held = plain.series["x_d"][-1, axis], held.series["x_d"][-1, axis]
    # the same path to the same end; the last tick's x_d is within a tick of the end, as the stepped-back
    # clock is off the tick grid
    assert end_held == pytest.approx(end_plain, abs=task.speed * dt)
    assert len(held.series["t"]) > len(plain.series["t"])  # the held push takes longer to get there
    # Before the clock stepped back, x_d restarted with the end moved by the lead (0.085 m here): the box
    # travelled 0.068 m against 0.129 m. Now the hold costs only the time the box stood still (0.108 m).
    assert held.summary["box_travel_m"] >= 0.8 * plain.summary["box_travel_m"], (
        held.summary["box_travel_m"],
        plain.summary["box_travel_m"],
    )
