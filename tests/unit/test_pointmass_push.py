"""The paper's comparison (Sec. VI-A) and the p_plus convergence on the point-mass environment."""

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.services.runs.inprocess import run_inprocess

G = 9.81
# 60 s at 0.1 m/s; the 5 kg, mu 0.6 push draws about 3.5 W, 210 J: size the tank for it
LONG = [
    "task.distance=6.0",
    "tank.initial_j=400",
    "tank.t_max_j=500",
    "supervisor.workspace_max=[1.6, 10.0, 1.5]",
]


def run(controller, *sets):
    return run_inprocess(load_config(overrides=['robot.env="pointmass"', *sets], controller=controller))


@pytest.fixture(scope="module")
def paper_runs():
    return {name: run(name).summary for name in ("standard", "vaa", "upaa")}


def test_upaa_has_the_lowest_adaptive_error(paper_runs):
    eps = {name: s["median_abs_eps"] for name, s in paper_runs.items()}
    assert eps["upaa"] < 0.5 * eps["vaa"] and eps["upaa"] < 0.5 * eps["standard"], eps


def test_vaa_builds_up_power_stiffness_and_force(paper_runs):
    vaa, upaa = paper_runs["vaa"], paper_runs["upaa"]
    assert vaa["peak_requested_power_w"] > 2.0 * upaa["peak_requested_power_w"]
    assert vaa["peak_requested_power_w"] > 4.0  # the paper reports about 5 W
    assert vaa["max_kp"] > 5.0 * upaa["max_kp"]
    assert vaa["max_w_ff_n"] > 5.0 * upaa["max_w_ff_n"]


def test_upaa_ends_with_the_valve_open_and_the_push_done(paper_runs):
    upaa = paper_runs["upaa"]
    assert upaa["mean_gamma_last_2s"] > 0.9
    assert upaa["box_travel_m"] > 1.5
    assert not any(s["vetoed"] for s in paper_runs.values())
    # the fixed 0.4 W bound is below the 0.589 W the friction alone needs: the baselines lag
    for name in ("standard", "vaa"):
        assert paper_runs[name]["mean_applied_power_last_2s_w"] <= 0.4 + 1e-9


@pytest.mark.parametrize(("mass", "mu"), [(1.0, 0.2), (2.0, 0.3), (5.0, 0.6)])
def test_headroom_p_plus_converges_to_the_power_the_task_needs(mass, mu):
    res = run("upaa", f"scenario.box_mass={mass}", f"scenario.box_friction={mu}", *LONG)
    s, data = res.summary, res.series
    assert s["sim_time_s"] >= 60.0 and not s["vetoed"]
    p_plus, applied = s["mean_p_plus_last_2s_w"], s["mean_applied_power_last_2s_w"]
    assert abs(p_plus - applied) <= 0.2 * applied
    assert s["mean_gamma_last_2s"] >= 0.9
    last = data["t"] >= data["t"][-1] - 2.0
    v = 0.1
    kd = float(np.mean(data["kd"][last, 1]))
    need = mu * mass * G * v + kd * v**2  # friction plus the damping share
    assert abs(need - p_plus) <= 0.2 * p_plus, (need, p_plus)


def test_literal_law_stays_partly_saturated():
    """docs/paper.md: under Table I, eq. (22) as printed settles only where (1 - gamma)|eps| = 0.825."""
    s = run("upaa", 'controller.p_plus_law="literal"', *LONG).summary
    assert s["mean_gamma_last_2s"] < 0.5
    assert s["median_abs_eps"] > 0.5
