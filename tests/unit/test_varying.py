"""Time-varying scenarios: config, the shared law, both plants, the closed loop and the summary."""

import json

import numpy as np
import pytest

from upaa.common.config import Config, ConfigError, FrictionPatch, MassStep, load_config
from upaa.services.cli import main
from upaa.services.robot.sim.pointmass import PointmassPlant
from upaa.services.robot.sim.varying import friction_under, mass_at
from upaa.services.runs.inprocess import run_inprocess

G = 9.81
DT = 0.002
PATCH = "scenario.friction_patches=[[0.6, 1.2, 0.6]]"


def cfg_of(*sets, file=None):
    return load_config(file, ['robot.env="pointmass"', *sets], environ={})


# -- config: --set and TOML forms, validation that names the key and its range -----------------------


def test_patches_and_steps_from_set_and_from_toml(tmp_path):
    by_set = cfg_of(PATCH, "scenario.mass_steps=[[3, 2], [5, -1.5]]")
    assert by_set.scenario.friction_patches == (FrictionPatch(0.6, 1.2, 0.6),)
    assert by_set.scenario.mass_steps == (MassStep(3.0, 2.0), MassStep(5.0, -1.5))
    path = tmp_path / "v.toml"
    path.write_text("[scenario]\nfriction_patches = [[0.6, 1.2, 0.6]]\nmass_steps = [[3, 2], [5, -1.5]]\n")
    assert cfg_of(file=path).hash() == by_set.hash() != Config().hash()
    assert Config().scenario.friction_patches == () and Config().scenario.mass_steps == ()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (PATCH.replace("1.2", "1.6"), "patches[0] must satisfy 0 <= start_m < end_m <= task.distance = 1.57"),
        (PATCH.replace("[0.6, 1.2", "[1.2, 0.6"), "start_m < end_m"),
        (PATCH.replace("0.6]]", "1.6]]"), "scenario.friction_patches[0].mu must be in [0.0, 1.5], got 1.6"),
        ("scenario.friction_patches=[[0.2, 0.8, 0.6], [0.5, 1.0, 0.1]]", "friction_patches[1] overlaps"),
        ("scenario.friction_patches=[0.2, 0.8, 0.6]", "must be a list of [start_m, end_m, mu] rows"),
        ("scenario.friction_patches=[[0.2, 0.8]]", "must be a list of [start_m, end_m, mu] rows"),
        ("scenario.mass_steps=[[3, 49]]", "scenario.mass_steps[0] takes the box mass to 51 kg"),
        ("scenario.mass_steps=[[3, -2]]", "must stay in [0.05, 50.0]"),
        ("scenario.mass_steps=[[5, 1], [3, 1]]", "scenario.mass_steps[1].time_s must come after"),
        ("scenario.mass_steps=[[-1, 1]]", "scenario.mass_steps[0].time_s must be in [0.0, 3600.0], got -1"),
    ],
)  # fmt: skip
def test_a_bad_patch_or_step_is_refused_by_name(value, message):
    with pytest.raises(ConfigError) as err:
        cfg_of(value)
    assert message in str(err.value)


# -- the shared law ---------------------------------------------------------------------------------


def test_friction_under_the_footprint_and_the_mass_over_time():
    s = cfg_of(PATCH, "scenario.mass_steps=[[3, 2], [5, -1.5]]").scenario  # 0.2 m box, mu 0.3
    assert friction_under(0.3, s) == pytest.approx(0.3)  # footprint [0.2, 0.4]: off the patch
    assert friction_under(0.6, s) == pytest.approx(0.45)  # half on it
    assert friction_under(0.9, s) == pytest.approx(0.6)  # all on it
    assert friction_under(1.25, s) == pytest.approx(0.3 + 0.25 * 0.3)  # a quarter still on it
    assert [mass_at(t, s) for t in (0.0, 2.999, 3.0, 4.0, 5.0)] == pytest.approx([2, 2, 4, 4, 2.5])


# -- the point mass: the box pushed at a constant speed reads mu(x) m(t) g --------------------------


def test_pointmass_plant_reads_the_patch_and_the_step():
    """At a constant tool speed the contact force is the friction, mu m g, exactly (rigid contact)."""
    cfg = cfg_of(PATCH, "scenario.mass_steps=[[14, 2]]")
    plant = PointmassPlant(cfg)
    plant.reset()
    cmd = np.array([0.0, 0.1, 0.0])
    force = {}
    for k in range(int(16.0 / DT)):
        t = k * DT
        r = plant.step(cmd, DT, t)
        force[round(t, 3)] = -r.tcp_force[1]
    assert force[4.0] == pytest.approx(0.3 * 2 * G, rel=1e-6)  # before the patch
    assert force[9.0] == pytest.approx(0.6 * 2 * G, rel=1e-6)  # on it
    assert force[13.0] == pytest.approx(0.3 * 2 * G, rel=1e-6)  # past it
    assert force[15.0] == pytest.approx(0.3 * 4 * G, rel=1e-6)  # +2 kg


# -- the closed loop: the patch raises p_plus, its end lowers it again -------------------------------

# 30 s at 0.1 m/s: p_plus settles from its start-up overshoot in ~10 s, then the patch (12-18 s)
SHORT = [
    "task.distance=3.0",
    "tank.initial_j=100",
    "tank.t_max_j=200",
    "supervisor.workspace_max=[1.6, 4.0, 1.5]",
]
LOOP_PATCH = "scenario.friction_patches=[[1.2, 1.8, 0.6]]"


def window_mean(res, a, b):
    t, p_plus = res.series["t"], res.series["p_plus"][:, 1]
    return float(np.mean(p_plus[(t >= a) & (t < b)]))


@pytest.fixture(scope="module")
def loops():
    runs = {}
    for name, sets in (("patch", [LOOP_PATCH]), ("flat", [])):
        runs[name] = run_inprocess(
            load_config(overrides=['robot.env="pointmass"', *SHORT, *sets], controller="upaa")
        )
    return runs


def test_the_patch_raises_p_plus_and_its_end_lowers_it(loops):
    res = loops["patch"]
    s = res.summary
    assert not s["vetoed"] and s["sim_time_s"] >= 30.0
    kinds = [c["kind"] for c in s["changes"]]
    assert kinds == ["patch_start", "patch_end"], kinds
    on, off = (c["t_s"] for c in s["changes"])
    before, during, after = (
        window_mean(res, on - 2, on),
        window_mean(res, off - 2, off),
        window_mean(res, 28, 30),
    )
    # mu x2 doubles the friction power (0.59 -> 1.18 W at 0.1 m/s): p_plus must follow it up and down
    assert during > 1.5 * before, (before, during)
    assert after < 0.8 * during, (during, after)
    assert abs(after - before) < 0.2 * before, (before, after)  # back at the lower need
    # the control: without the patch p_plus stays where it was over the same windows
    flat = loops["flat"]
    assert flat.summary["changes"] == [] and flat.summary["p_plus_settle_s"] == []
    assert window_mean(flat, off - 2, off) == pytest.approx(window_mean(flat, on - 2, on), rel=0.05)


def test_sim_summary_reports_p_plus_settle_s_per_change(tmp_path, capsys):
    out = tmp_path / "s.json"
    argv = ["sim", "--env", "pointmass", "--quiet", "--summary", str(out), "--set", LOOP_PATCH,
            "--set", "scenario.mass_steps=[[24, 2]]", *(a for s in SHORT for a in ("--set", s))]  # fmt: skip
    assert main(argv) == 0
    s = json.loads(out.read_text())
    assert [c["kind"] for c in s["changes"]] == ["patch_start", "patch_end", "mass_step"]
    assert len(s["p_plus_settle_s"]) == 3
    assert s["p_plus_settle_s"] == [c["p_plus_settle_s"] for c in s["changes"]]
    settle = s["p_plus_settle_s"]
    assert all(x is not None and 0.0 <= x <= c["phase_s"] for x, c in zip(settle, s["changes"], strict=True))
    assert s["changes"][2]["t_s"] == 24.0 and s["changes"][2]["after"] == 4.0
    assert json.loads(capsys.readouterr().out)["p_plus_settle_s"] == settle
