"""Live parameters (common/params.py): checked as --set checks, refused when not live, ramped at ticks."""

import pytest

from upaa.common.config import ConfigError, load_config
from upaa.common.params import BOUND_S, LiveParams, owners

CFG = load_config(overrides=['robot.env="pointmass"'])
TICKS = round(0.5 / CFG.robot.dt_s)  # live.ramp_s = 0.5 s


def message(fn) -> str:
    with pytest.raises(ConfigError) as exc:
        fn()
    return str(exc.value)


def test_values_are_checked_with_the_messages_of_set():
    live = LiveParams(CFG, "controller")
    said = message(lambda: load_config(overrides=["controller.delta=1000"]))
    assert (
        message(lambda: live.submit("controller.delta", "1000"))
        == said
        == ("controller.delta must be in [0.0, 100.0], got 1000")
    )
    assert message(lambda: owners("controller.nope")) == message(
        lambda: load_config(overrides=["controller.nope=1"])
    )
    assert "p_plus_initial" in message(
        lambda: LiveParams(CFG, "supervisor").submit("controller.p_max", "0.2")
    )


def test_a_key_that_cannot_change_live_is_refused_with_the_reason():
    assert message(lambda: owners("robot.dt_s")).startswith(
        "robot.dt_s cannot change live: it is fixed at start-up"
    )
    assert "belongs to supervisor, estimator" in message(
        lambda: LiveParams(CFG, "controller").submit("controller.p_max", "2")
    )


def test_a_gain_ramps_linearly_from_the_tick_it_is_taken_at():
    live = LiveParams(CFG, "controller")
    assert live.step(10) is None  # nothing asked: nothing changes
    live.submit("task.speed", "0.2")
    speeds = [live.step(k).task.speed for k in range(100, 100 + TICKS)]
    assert speeds[0] == pytest.approx(0.1 + 0.1 / TICKS) and speeds[-1] == 0.2
    assert (
        live.step(100 + TICKS) is None and live.taken[0][:2] == (100, "task.speed") and live.param_tick == 100
    )


def test_p_max_below_p_plus_falls_from_the_p_plus_that_binds_within_bound_s():
    live = LiveParams(CFG, "supervisor")
    live.submit("controller.p_max", "1.0", ramp_s=30.0)  # a long ramp: a bound takes BOUND_S at most
    p_plus = [0.4, 3.0, 0.4]
    first = live.step(7, p_plus).controller.p_max
    assert 2.99 < first < 3.0  # from 3 W (the p_plus now), not from the old p_max of 5 W
    n = round(BOUND_S / CFG.robot.dt_s)
    assert live.step(7 + n - 1, p_plus).controller.p_max == 1.0 and live.taken[0].ramp_s == BOUND_S


def test_limits_change_at_once_and_param_at_is_taken_at_its_tick():
    cfg = load_config(overrides=['scenario.params_at=["40:supervisor.tcp_speed_max=0.3"]'])
    live = LiveParams(cfg, "supervisor")
    assert live.step(39) is None and live.step(40).supervisor.tcp_speed_max == 0.3
    assert LiveParams(cfg, "controller").step(40) is None  # not the controller's key
