"""The configuration: each value checked at load time, the cross-field rules, the merge order, the presets."""

import os
import subprocess
import sys

import pytest

from upaa.common.config import CONTROLLER_PRESETS, Config, ConfigError, load_config

NO_ENV: dict[str, str] = {}  # the test process's own UPAA__* variables must not leak in


def load(*sets, environ=NO_ENV, **kw) -> Config:
    return load_config(overrides=sets, environ=environ, **kw)


def refused(*sets, **kw) -> str:
    with pytest.raises(ConfigError) as err:
        load(*sets, **kw)
    return str(err.value)


# -- one value at a time ----------------------------------------------------------------------------


@pytest.mark.parametrize(("key", "lo", "hi"), [("task.speed", 0.0, 1.0), ("robot.dt_s", 1e-4, 0.02)])
def test_a_value_just_outside_its_range_is_refused_with_the_key_and_range(key, lo, hi):
    section, name = key.split(".")
    assert getattr(getattr(load(f"{key}={lo}"), section), name) == lo  # the bounds themselves are valid
    assert getattr(getattr(load(f"{key}={hi}"), section), name) == hi
    for bad in (lo - 1e-9, hi * (1 + 1e-9)):
        assert refused(f"{key}={bad!r}") == f"{key} must be in [{lo}, {hi}], got {bad!r}"


def test_the_readme_example_message():
    assert refused("task.speed=9") == "task.speed must be in [0.0, 1.0], got 9"


def test_a_vector_entry_out_of_range_names_its_index():
    assert (
        refused("controller.kp0=[20, -1, 20, 1, 1, 1]")
        == "controller.kp0[1] must be in [0.0, 100000.0], got -1"
    )


def test_an_unknown_key_and_an_unknown_section_are_refused():
    msg = refused("task.sped=0.2")
    assert msg.startswith("unknown key task.sped; valid keys:") and "'speed'" in msg
    msg = refused("tsak.speed=0.2")
    assert msg.startswith("unknown section 'tsak'; valid sections:") and "'task'" in msg
    assert load("task.speed=0.2").task.speed == 0.2  # the control: the right spelling loads


@pytest.mark.parametrize(("setting", "message"), [
    ('task.speed="fast"', "task.speed must be a number in [0.0, 1.0], got 'fast'"),
    ("task.speed=true", "task.speed must be a number in [0.0, 1.0], got True"),
    ("task.speed=nan", "task.speed must be in [0.0, 1.0], got nan"),
    ("ft.tare_ticks=2.5", "ft.tare_ticks must be a whole number in [1, 10000], got 2.5"),
    ("task.back_and_forth=1", "task.back_and_forth must be true or false, got 1"),
    ("robot.id=5", "robot.id must be a string, got 5"),
    ('controller.damping="soft"', "controller.damping must be one of ['paper', 'critical'], got 'soft'"),
    ("controller.kp0=[20, 20]", "controller.kp0 must be a number or a list of 6 numbers, got [20, 20]"),
    ("supervisor.workspace_max=[1, 2]", "supervisor.workspace_max must be a number or a list of 3 numbers, "
                                        "got [1, 2]"),
])  # fmt: skip
def test_a_value_of_the_wrong_type_is_refused(setting, message):
    assert refused(setting) == message


def test_the_right_types_load():
    cfg = load("ft.tare_ticks=20.0", "task.back_and_forth=true", 'robot.id="r7"', "controller.kp0=30")
    assert cfg.ft.tare_ticks == 20 and isinstance(cfg.ft.tare_ticks, int)
    assert cfg.task.back_and_forth is True and cfg.robot.id == "r7"
    assert cfg.controller.kp0 == (30.0,) * 6  # a number fills the whole vector


@pytest.mark.parametrize(("item", "message"), [
    ("task.speed", "--set takes KEY=VALUE, got 'task.speed'"),
    ("speed=0.2", "key 'speed' must have the form SECTION.NAME"),
    ("task.speed.x=0.2", "key 'task.speed.x' must have the form SECTION.NAME"),
])  # fmt: skip
def test_a_malformed_set_is_refused(item, message):
    assert refused(item) == message


def test_a_missing_or_broken_file_is_refused(tmp_path):
    assert refused(path=tmp_path / "none.toml") == f"config file {tmp_path / 'none.toml'} does not exist"
    bad = tmp_path / "bad.toml"
    bad.write_text("[task\nspeed = 0.2\n")
    assert refused(path=bad).startswith(f"config file {bad} is not valid TOML")


# -- cross-field rules ------------------------------------------------------------------------------


def test_p_plus_initial_must_lie_in_p_min_p_max():
    assert load("controller.p_plus_initial=0.1").controller.p_plus_initial == 0.1  # = p_min
    assert load("controller.p_plus_initial=5.0").controller.p_plus_initial == 5.0  # = p_max
    for bad in ("0.09", "5.01"):
        msg = refused(f"controller.p_plus_initial={bad}")
        assert msg == (
            "controller.p_plus_initial must satisfy p_min <= p_plus_initial <= p_max, "
            f"got 0.1 <= {bad} <= 5.0"
        )
    assert refused("controller.p_min=6", "controller.p_plus_initial=6").startswith(
        "controller.p_plus_initial"
    )


def test_the_tank_needs_t_min_below_initial_at_most_t_max():
    assert load("tank.initial_j=40").tank.initial_j == 40.0  # T(0) = T+ is allowed
    assert load("tank.initial_j=0.51").tank.initial_j == 0.51
    for bad in ("0.5", "0.4", "40.01"):  # T(0) = T- would be an empty tank that can never inject
        assert refused(f"tank.initial_j={bad}") == (
            f"tank.initial_j must lie in (tank.t_min_j, tank.t_max_j] = (0.5, 40.0], got {float(bad)}"
        )
    assert refused("tank.t_min_j=40", "tank.initial_j=40") == (
        "tank.t_min_j must be below tank.t_max_j, got 40.0, 40.0"
    )


def test_kp0_must_not_exceed_kp_max_on_any_axis():
    assert load("controller.kp0=[20, 5000, 20, 1, 1, 1]").controller.kp0[1] == 5000.0  # equal is allowed
    assert refused("controller.kp0=[20, 5001, 20, 1, 1, 1]") == (
        "controller.kp0 must not exceed controller.kp_max on any axis, "
        "got kp0[1] = 5001.0 > kp_max[1] = 5000.0"
    )


def test_hold_max_ms_must_be_at_least_the_heartbeat_timeout():
    assert load("supervisor.hold_max_ms=20").supervisor.hold_max_ms == 20.0
    assert refused("supervisor.hold_max_ms=19") == (
        "supervisor.hold_max_ms must be at least supervisor.heartbeat_timeout_ms, got 19.0 < 20.0"
    )


def test_the_workspace_min_must_be_below_its_max_on_every_axis():
    assert load("supervisor.workspace_min=[-1, -1, 1.49]").supervisor.workspace_min[2] == 1.49
    assert refused("supervisor.workspace_min=[-1, -1, 1.5]") == (
        "supervisor.workspace_min must be below supervisor.workspace_max on every axis, got "
        "[-1.0, -1.0, 1.5] and [1.6, 2.2, 1.5]"
    )


# -- the merge order: defaults < file < environment < preset < --set ----------------------------------


@pytest.fixture
def speed_file(tmp_path):
    path = tmp_path / "upaa.toml"
    path.write_text('[task]\nspeed = 0.2\n\n[controller]\nadaptation = "none"\n')
    return path


def test_each_layer_overrides_the_one_below(speed_file):
    env = {"UPAA__TASK__SPEED": "0.3"}
    assert load().task.speed == Config().task.speed == 0.1  # the defaults
    assert load(path=speed_file).task.speed == 0.2  # the file over the defaults
    assert load(path=speed_file, environ=env).task.speed == 0.3  # the environment over the file
    assert load("task.speed=0.4", path=speed_file, environ=env).task.speed == 0.4  # --set over both
    assert load(environ=env).task.speed == 0.3 and load("task.speed=0.4", environ=env).task.speed == 0.4


def test_environment_values_are_parsed_and_checked():
    assert load(environ={"UPAA__TASK__BACK_AND_FORTH": "true"}).task.back_and_forth is True
    assert refused(environ={"UPAA__TASK__SPEED": "9"}) == "task.speed must be in [0.0, 1.0], got 9"
    assert load(environ={"OTHER__TASK__SPEED": "9"}).task.speed == 0.1  # only the UPAA__ prefix counts


def test_a_preset_applies_only_when_named_and_set_still_wins(speed_file):
    assert load(path=speed_file).controller.adaptation == "none"  # a file is complete: no preset
    assert load(path=speed_file, controller="vaa").controller.adaptation == "eq6"  # the preset over it
    via_env = load(path=speed_file, environ={"UPAA__CONTROLLER__KIND": "vaa"}).controller
    assert via_env.kind == "vaa" and via_env.adaptation == "eq6"
    via_set = load("controller.kind=vaa", path=speed_file).controller
    assert via_set.kind == "vaa" and via_set.adaptation == "eq6"
    assert load('controller.adaptation="none"', controller="upaa").controller.adaptation == "none"


@pytest.mark.parametrize(("name", "adaptation", "adapt_p_plus"), [
    ("standard", "none", False), ("vaa", "eq6", False), ("upaa", "eq23", True),
])  # fmt: skip
def test_the_presets(name, adaptation, adapt_p_plus):
    assert CONTROLLER_PRESETS[name] == {"adaptation": adaptation, "adapt_p_plus": adapt_p_plus}
    c = load(controller=name).controller
    assert (c.kind, c.adaptation, c.adapt_p_plus) == (name, adaptation, adapt_p_plus)
    base = load(controller="upaa" if name != "upaa" else "standard")
    assert base.controller.adaptation != adaptation  # the control: another preset sets it otherwise


def test_an_unknown_preset_is_refused():
    assert (
        refused(controller="pid") == "controller.kind must be one of ['standard', 'vaa', 'upaa'], got 'pid'"
    )


# -- the command line -------------------------------------------------------------------------------


@pytest.mark.parametrize(("setting", "message"), [
    ("bad.key=1", "upaa: configuration error: unknown section 'bad'"),
    ("task.speed=9", "upaa: configuration error: task.speed must be in [0.0, 1.0], got 9"),
])  # fmt: skip
def test_upaa_sim_with_a_bad_setting_exits_2_with_the_message(setting, message):
    env = {k: v for k, v in os.environ.items() if not k.startswith("UPAA__")}
    done = subprocess.run(
        [sys.executable, "-m", "upaa", "sim", "--set", setting],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 2, done
    assert message in done.stderr and done.stdout == ""
