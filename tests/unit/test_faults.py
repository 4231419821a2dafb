"""Fault injection: the NAME@START[+DURATION] syntax, --fault, and every fault in process (docs/faults.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from upaa.common import faults
from upaa.common.config import ConfigError, dump_toml, load_config, with_faults
from upaa.services.cli import main
from upaa.services.runs.inprocess import run_inprocess

BASE = ['robot.env="pointmass"', "task.distance=0.3"]
DT = 0.002
STOPPED = 1e-3  # [m/s]: "stopped" is a TCP speed below 1 mm/s, as in the kill test
STOP_TICKS = 50  # the kill switch's budget, 100 ms at 500 Hz
# A veto must follow its fault within VETO_TICKS: the slowest are an overspeed ramping to tcp_speed_max
# at speedj_accel (0.5 / 20 = 25 ms) and the 50 ms filter of the measured power; 100 ms covers both.
VETO_TICKS = 50
START_S = 1.0  # well after the tare window (RUNNING from tick 52)
EXTRA = {"controller.ignore_alpha": ["tank.initial_j=1.0"]}  # a tank too small for the task


def run(*sets: str, **kw):
    return run_inprocess(load_config(overrides=[*BASE, *sets], controller="upaa"), **kw)


def with_fault(spec: str, *sets: str, **kw):
    return run(*sets, f'scenario.faults=["{spec}"]', **kw)


def first_tick(start_s: float) -> int:
    """The first tick k with k * dt >= start_s, as the cores compute it."""
    return next(k for k in range(10**6) if k * DT >= start_s)


def test_the_syntax_persists_or_clears():
    assert faults.parse("robot.overspeed@1.5") == ("robot.overspeed", faults.Window(1.5, math.inf))
    name, window = faults.parse("ft.bias@0+2")
    assert name == "ft.bias" and window == faults.Window(0.0, 2.0)
    assert window.covers(0.0) and window.covers(1.998) and not window.covers(2.0)
    sched = faults.schedule(["ft.bias@0+1", "ft.bias@3", "robot.overspeed@0"], "ft.bias")
    assert [faults.active(sched, t) for t in (0.5, 1.5, 3.0, 99.0)] == [True, False, True, True]
    assert faults.schedule(["ft.bias@0"], "robot.overspeed") is None
    assert not faults.active(None, 0.0)
    # since: seconds into the window that covers t (supervisor.stale_state's age), None outside one
    assert [faults.since(sched, t) for t in (0.25, 1.5, 3.5)] == [0.25, None, 0.5]
    assert faults.since(None, 0.0) is None


@pytest.mark.parametrize(
    ("spec", "message"),
    [("robot.speedy@1", "unknown fault 'robot.speedy'; valid faults: controller.exceed_valve"),
     ("robot.overspeed", "must be NAME@START"), ("robot.overspeed@-1", "START must be seconds >= 0"),
     ("robot.overspeed@x", "START must be seconds >= 0"), ("robot.overspeed@1+nan", "DURATION")],
)  # fmt: skip
def test_a_bad_fault_is_a_configuration_error_naming_the_valid_ones(spec, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[f'scenario.faults=["{spec}"]'])
    assert main(["sim", "--fault", spec, "--quiet"]) == 2


def test_fault_list_prints_every_fault_and_exits_0(capsys):
    assert main(["sim", "--fault", "list"]) == 0
    assert main(["up", "--fault", "list"]) == 0
    out = capsys.readouterr().out
    for fault in faults.CATALOGUE:
        assert out.count(fault.name) == 2 and fault.expected in out


def test_faults_travel_in_the_configuration():
    plain = load_config(overrides=BASE)
    cfg = with_faults(load_config(overrides=[*BASE, 'scenario.faults=["ft.bias@0"]']), ["robot.overspeed@1"])
    assert cfg.scenario.faults == ("ft.bias@0", "robot.overspeed@1")  # --fault appends
    assert cfg.hash() != plain.hash()  # so peers with other faults never run together
    again = load_config(overrides=[f"scenario.faults={list(cfg.scenario.faults)}".replace("'", '"')])
    assert again.scenario.faults == cfg.scenario.faults
    assert 'faults = ["ft.bias@0", "robot.overspeed@1"]' in dump_toml(cfg)  # what the children read
    with pytest.raises(ConfigError, match="ft.silent needs the CAN F/T sensor"):
        load_config(overrides=['scenario.faults=["ft.silent@1"]'])
    with pytest.raises(ConfigError, match="only `upaa up` runs"):
        run('ft.source="can"', 'scenario.faults=["ft.silent@1"]')


def test_without_a_fault_the_same_push_does_not_veto():
    """The positive control of the table below: its vetoes come from the faults."""
    s = run().summary
    assert not s["vetoed"] and s["veto_reason"] == "" and s["veto_tick"] == -1 == s["veto_robot_tick"]
    assert s["running_ticks"] > first_tick(START_S) + VETO_TICKS  # the faults below start mid-push


VETOING = [f for f in faults.CATALOGUE if f.veto and f.name != "ft.silent"]


@pytest.mark.parametrize("fault", VETOING, ids=lambda f: f.name)
def test_each_vetoing_fault_latches_its_reason_and_the_tcp_stops_within_100_ms(fault):
    res = with_fault(f"{fault.name}@{START_S}", *EXTRA.get(fault.name, ()), after_veto_s=0.3)
    s, d = res.summary, res.series
    assert s["vetoed"] and s["veto_reason"] == fault.veto, s
    k0 = first_tick(START_S)
    assert k0 <= s["veto_tick"] <= k0 + VETO_TICKS, (s["veto_tick"], k0)
    assert s["veto_robot_tick"] == s["veto_tick"]  # in process one tick counter serves both
    speed = np.linalg.norm(d["tcp_speed"], axis=1)  # row k: state(k); limits(veto_tick) act from k + 1
    assert speed[s["veto_tick"] + STOP_TICKS] < STOPPED
    assert np.all(speed[s["veto_tick"] + STOP_TICKS :] < STOPPED)  # and it stays stopped


def test_ignore_alpha_holds_the_tank_at_its_floor_exactly_without_a_veto():
    t_min = load_config().tank.t_min_j
    honoured = run("tank.initial_j=1.0").summary
    ignored = with_fault("controller.ignore_alpha@0", "tank.initial_j=1.0")
    s, d = ignored.summary, ignored.series
    assert not s["vetoed"], s
    # the draw cap takes exactly the room left; 1e-12 J is float rounding of T - (T - T-)
    assert abs(s["tank_min_j"] - t_min) < 1e-12 and np.all(d["tank_energy_j"] >= t_min - 1e-12)
    assert d["alpha"].min() == 0.0  # the supervisor's alpha went to 0 and the controller ignored it
    assert honoured["tank_min_j"] - t_min > 0.1  # honoured, alpha only lets T approach T-


def test_out_of_range_p_plus_is_clamped_to_p_max_exactly():
    p_max = load_config().controller.p_max
    res = with_fault(f"estimator.out_of_range@{START_S}")
    s, d = res.summary, res.series
    assert not s["vetoed"], s
    k0 = first_tick(START_S)
    # p_plus(k0) reaches the supervisor at k0 + 1; series row k holds limits(k - 1)
    assert np.all(d["p_plus"][k0 + 2 :] == p_max)
    assert np.all(d["p_plus"][: k0 + 2] < p_max)  # before: the learned bound


def test_a_silent_estimator_is_held_half_a_second_then_decays_to_p_plus_initial():
    cfg = load_config()
    p0, hold_s, tau_s = (
        cfg.controller.p_plus_initial,
        cfg.supervisor.estimator_hold_s,
        cfg.supervisor.estimator_decay_s,
    )
    res = with_fault(f"estimator.silent@{START_S}", "task.distance=0.4")
    assert not res.summary["vetoed"], res.summary
    limits_p = res.series["p_plus"][1:, 1]  # limits(k).p_plus on the push axis
    k0 = first_tick(START_S)  # p_plus(k0) is not published: limits(k0 + 1) is the first without it
    held = limits_p[k0]
    assert abs(held - p0) > 0.05  # the learned bound differs from p_plus_initial: the decay shows
    hold = round(hold_s / DT)
    # held for hold_s, +- one tick: the silent time is summed in floats
    assert limits_p[k0 + 1 : k0 + hold] == pytest.approx(held, rel=1e-12, abs=0.0)
    for n in (hold + 1, hold + 500, hold + 1000):  # then p_plus_initial + e^(-t/tau) (held - p_plus_initial)
        expected = p0 + math.exp(-(n * DT - hold_s) / tau_s) * (held - p0)
        assert limits_p[k0 + n] == pytest.approx(expected, rel=1e-9), n


def test_a_bias_from_the_start_is_tared_out():
    noise = ["scenario.ft_noise_n=1.0"]  # the same seeded noise in both runs
    plain, biased = run(*noise), with_fault("ft.bias@0", *noise)
    a, b = plain.series, biased.series
    assert np.mean(b["force"][:, :3] - a["force"][:, :3]) == pytest.approx(faults.FT_BIAS_N)  # it was there
    run_a, run_b = a["running"] > 0, b["running"] > 0
    noise_std = float(np.std(a["w_ext"][run_a, 0]))  # filtered noise on an axis without contact
    gap = float(np.max(np.abs(a["w_ext"][run_a] - b["w_ext"][run_b])))
    assert gap < 0.01 * noise_std, (gap, noise_std)  # the tare removes it to float rounding
    assert not biased.summary["vetoed"]


@pytest.mark.parametrize(("fault_s", "refused"), [(1.0, True), (0.2, False)])
def test_a_reset_is_refused_while_the_fault_persists_and_granted_once_it_clears(fault_s, refused):
    """robot.nonfinite_state@1+fault_s; reset at 1.4 s (tick 700) and at 3.2 s (tick 1600)."""
    res = with_fault(f"robot.nonfinite_state@{START_S}+{fault_s}", "task.distance=2.0", after_veto_s=8.0,
                     resets=frozenset({700, 1600}))  # fmt: skip
    vetoed = res.series["vetoed"][1:] > 0.5  # limits(k).veto
    running = res.series["running"] > 0.5
    assert res.summary["veto_reason"] == "nonfinite_state" and res.summary["veto_tick"] == first_tick(START_S)
    assert vetoed[699] and vetoed[700] == refused
    clear_at = 1600 if refused else 700
    assert np.all(vetoed[res.summary["veto_tick"] : clear_at]) and not np.any(vetoed[clear_at:])
    # granted: ARMED until the robot unlocks its protective stop (5 s after it), then RUNNING again
    assert running[clear_at + 1 :].any()
    assert first_tick(START_S + 5.0) <= clear_at + 1 + int(np.argmax(running[clear_at + 1 :]))


LOST_S = 0.17  # the longest run of stale commands in a recorded `upaa up --secure` run (docs/faults.md)


def test_lost_commands_stop_the_arm_and_the_push_goes_on_without_a_lurch():
    """robot.lost_speedj for 170 ms: the watchdog stops the arm, the controller's admittance would run on
    1.7 cm ahead of it. Re-anchored (controller.max_track_err_m), the catch-up stays within
    ik_pos_gain x max_track_err_m of the push's own speed; without it (the control) the catch-up lurch
    trips the supervisor."""
    c = load_config().controller
    plain_run = run()
    plain = plain_run.series
    res = with_fault(f"robot.lost_speedj@{START_S}+{LOST_S}")
    s, d = res.summary, res.series
    assert not s["vetoed"], s
    k0, k1 = first_tick(START_S), first_tick(START_S + LOST_S)
    speed, plain_speed = (np.linalg.norm(x["tcp_speed"], axis=1) for x in (d, plain))
    assert plain_speed[k0] > 0.02 and speed[k0 + 25 : k1].max() < STOPPED  # moving, then stopped
    assert speed[k1:].max() <= plain_speed.max() + c.ik_pos_gain * c.max_track_err_m
    # the push lost at most the window at the push's speed, plus the tool's re-acceleration
    assert s["box_travel_m"] >= plain_run.summary["box_travel_m"] - 2 * LOST_S * plain_speed.max()
    control = with_fault(f"robot.lost_speedj@{START_S}+{LOST_S}", "controller.max_track_err_m=0.1")
    assert control.summary["vetoed"] and control.summary["veto_tick"] > k1, control.summary
    assert np.linalg.norm(control.series["tcp_speed"], axis=1).max() > 3 * plain_speed.max()
