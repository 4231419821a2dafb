"""The F/T sensor over CAN (emulated SLCAN adapter) in a distributed lockstep run."""

import pytest

from upaa.common.config import load_config
from upaa.services.runs.distributed import run_distributed

pytestmark = pytest.mark.integration

BASE = ['robot.env="pointmass"', "task.distance=0.3"]


def test_can_gives_the_same_push_as_rtde():
    rtde = run_distributed(load_config(overrides=BASE), "lockstep").summary
    can = run_distributed(load_config(overrides=[*BASE, 'ft.source="can"']), "lockstep").summary
    assert not can["vetoed"] and not rtde["vetoed"]
    # the only difference is the sensor's 1/64 N quantization
    assert can["median_abs_eps"] == pytest.approx(rtde["median_abs_eps"], rel=0.02)
    assert can["box_travel_m"] == pytest.approx(rtde["box_travel_m"], abs=0.01)


def test_pulling_the_sensor_makes_the_supervisor_veto():
    sets = [*BASE, 'ft.source="can"', 'scenario.faults=["ft.silent@1"]']
    s = run_distributed(load_config(overrides=sets), "lockstep").summary
    assert s["vetoed"] and s["veto_reason"] == "stale_ft", s
    assert s["sim_time_s"] < 1.5  # stopped soon after the pull, not at the end of the push
