"""RtdeCore: speedj ramps and limits, stops, the watchdog, the protective-stop latch, bad commands."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from upaa.common.config import Config
from upaa.common.wire import messages as T
from upaa.common.wire.messages import SpeedJ
from upaa.services.robot.core import RtdeCore
from upaa.services.robot.sim.mujoco_plant import MujocoUr10ePlant
from upaa.services.robot.sim.pointmass import PointmassPlant

DT = 0.002
STOP_DECEL = 15.0  # robot.protective_stop_decel default [rad/s^2]


def make_core(env: str = "pointmass", **robot) -> RtdeCore:
    cfg = Config()
    cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, **robot))
    cfg = dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, initial_gap_m=0.4))
    plant = PointmassPlant(cfg) if env == "pointmass" else MujocoUr10ePlant(cfg)
    core = RtdeCore(plant, cfg)
    core.reset()
    return core


def cmd(*qd: float, a: float = 20.0, t: float = 0.0, seq: int = 0) -> SpeedJ:
    """A speedj answering state(seq): give it the core's newest seq where it is to be acted on."""
    return SpeedJ(seq, np.array(qd, dtype=float), a, t)


def run(core: RtdeCore, c: SpeedJ | None, ticks: int, enabled: bool = True) -> np.ndarray:
    """Tick `ticks` times (c sent again each tick, answering the newest state as a controller does);
    the joint velocities after each tick."""
    return np.array([core.tick(fresh(core, c), enabled, False).actual_qd for _ in range(ticks)])


def fresh(core, c: SpeedJ | None) -> SpeedJ | None:
    """c as the answer to the core's newest state (a command for an old state is stale: contract.py)."""
    return None if c is None else c._replace(seq=core.seq)


def cruise(core: RtdeCore, *qd: float) -> None:
    """Reach qd at the maximal acceleration and settle."""
    run(core, cmd(*qd, a=40.0), 50)
    assert np.allclose(core.qd_cmd, qd)


def ramp_to_zero(qd: np.ndarray, decel: float, ticks: int) -> np.ndarray:
    """The expected profile from qd to zero, the leading axis at decel, the others in proportion."""
    lead = np.max(np.abs(qd))
    scale = np.clip(1.0 - decel * DT * np.arange(1, ticks + 1) / lead, 0.0, None)
    return scale[:, None] * qd


# -- speedj semantics ---------------------------------------------------------------------------
def test_speedj_ramps_the_leading_axis_at_a_then_holds_qd():
    core = make_core()
    target, a = np.array([0.5, -0.25, 0.1]), 20.0
    qd = run(core, cmd(*target, a=a), 40)
    k = np.arange(1, 41)
    expected = np.minimum(k * a * DT / 0.5, 1.0)[:, None] * target  # 0.04 rad/s per tick, 13 ticks
    assert np.allclose(qd, expected, atol=1e-12)
    assert np.allclose(np.diff(qd[:12, 0]), a * DT)  # linear in time on the leading axis
    assert np.allclose(qd[:12, 1:] / qd[:12, :1], target[1:] / target[0])  # the others in proportion
    assert np.allclose(qd[13:], target)  # then held
    assert core.counters.accepted == 40 and core.counters.rejected == 0


def test_a_new_speedj_ramps_from_the_current_speed():
    core = make_core()
    cruise(core, 0.5, 0.0, 0.0)
    qd = run(core, cmd(0.3, 0.2, 0.0, a=10.0), 12)
    delta = np.array([-0.2, 0.2, 0.0])
    assert np.allclose(qd[:9], [0.5, 0.0, 0.0] + np.arange(1, 10)[:, None] * (10.0 * DT / 0.2) * delta)
    assert np.allclose(qd[10:], [0.3, 0.2, 0.0])


def test_speedj_on_mujoco_ramps_and_the_joints_follow():
    core = make_core("mujoco")
    target, a = np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.1]), 20.0
    profile, actual = [], []
    for _ in range(100):
        actual.append(core.tick(cmd(*target, a=a, seq=core.seq), True, False).actual_qd)
        profile.append(core.qd_cmd.copy())
    k = np.arange(1, 101)
    expected = np.minimum(k * a * DT / 0.3, 1.0)[:, None] * target  # leading axis: wrist_1
    assert np.allclose(profile, expected, atol=1e-12)
    assert np.abs(np.array(actual[60:]) - target).max() < 1e-3  # the servo follows (80 ms settle)


def test_the_joint_speed_limit_is_enforced():
    core = make_core()
    cruise(core, 0.2, 0.0, 0.0)
    assert core.speedj(cmd(1.0, -1.0, 0.0, seq=core.seq))  # exactly at qd_max (1 m/s on the point mass)
    assert not core.speedj(cmd(1.01, 0.0, 0.0, seq=core.seq))
    assert core.counters.rejected == 1 and "speed limit" in core.counters.last_error
    assert np.allclose(core.qd_target, [1.0, -1.0, 0.0])  # the last valid command stands


def test_the_joint_speed_limits_on_mujoco_are_the_ur10e_ones():
    core = make_core("mujoco")
    limit = np.deg2rad([120, 120, 180, 180, 180, 180])
    assert core.speedj(cmd(*limit, seq=core.seq))
    for j in range(6):
        over = limit.copy()
        over[j] *= 1.01
        assert not core.speedj(cmd(*over, seq=core.seq))
    assert core.counters.rejected == 6 and core.counters.accepted == 1


def test_an_acceleration_above_accel_max_is_rejected_not_clamped():
    core = make_core(accel_max=10.0)
    assert not core.speedj(cmd(0.5, 0.0, 0.0, a=10.5, seq=core.seq))
    assert core.counters.rejected == 1 and "speedj a" in core.counters.last_error
    assert np.allclose(run(core, None, 5), 0.0)  # nothing was started
    qd = run(core, cmd(0.5, 0.0, 0.0, a=10.0), 5)  # at the limit: accepted, ramps at 10
    assert np.allclose(qd[:, 0], 10.0 * DT * np.arange(1, 6))


def test_speedj_t_expires_into_a_stop_at_the_fixed_deceleration():
    core = make_core()
    core.tick(cmd(0.3, 0.15, 0.0, a=40.0, t=0.01, seq=core.seq), True, False)  # 5 ticks, then stop
    qd = run(core, None, 30)
    # ticks 0..4 carry the command (0.08 rad/s per tick up to 0.3), tick 5 starts the stop
    assert np.allclose(qd[:4, 0], np.minimum(0.08 * np.arange(2, 6), 0.3))
    assert np.allclose(qd[4:], ramp_to_zero(np.array([0.3, 0.15, 0.0]), STOP_DECEL, 26))
    assert core.counters.watchdog_stops == 0  # an expired t is a normal end, not a watchdog trip


def test_speed_stop_ramps_to_zero_at_a():
    core = make_core()
    cruise(core, 0.5, -0.3, 0.0)
    core.speed_stop(5.0)
    qd = run(core, None, 60)
    assert np.allclose(qd, ramp_to_zero(np.array([0.5, -0.3, 0.0]), 5.0, 60))
    assert np.allclose(qd[-1], 0.0) and core.counters.watchdog_stops == 0


# -- the watchdog -------------------------------------------------------------------------------
@pytest.mark.parametrize("watchdog_ms", [20.0, 50.0])
def test_the_watchdog_stops_after_watchdog_ms_without_a_command(watchdog_ms):
    core = make_core(watchdog_ms=watchdog_ms)
    cruise(core, 0.6, 0.0, -0.3)
    n = round(watchdog_ms * 1e-3 / DT)  # 20 ms = 10 ticks
    qd = run(core, None, n + 50)
    assert np.allclose(qd[: n - 1], [0.6, 0.0, -0.3])  # held while the gap is under watchdog_ms
    assert np.allclose(qd[n - 1 :], ramp_to_zero(np.array([0.6, 0.0, -0.3]), STOP_DECEL, 51))
    assert core.counters.watchdog_stops == 1
    run(core, None, 20)
    assert core.counters.watchdog_stops == 1  # counted once per stop


def test_a_command_for_a_state_a_watchdog_period_old_is_stale_and_the_watchdog_stops():
    """A backlog on a loaded host delivers speedj in time for the watchdog but computed from an old
    pose: such commands must not keep the robot moving (contract.py)."""
    core = make_core()  # robot.watchdog_ms = 20: 10 ticks
    cruise(core, 0.6, 0.0, -0.3)
    assert core.speedj(cmd(0.6, 0.0, -0.3, seq=core.seq - 9))  # control: 9 ticks old is still fresh
    accepted = core.counters.accepted
    old = [core.tick(cmd(0.6, 0.0, -0.3, seq=core.seq - 10), True, False).actual_qd for _ in range(60)]
    assert core.counters.accepted == accepted and core.counters.stale == 60 and core.counters.rejected == 0
    assert core.counters.watchdog_stops == 1  # no fresh command for 20 ms: the controlled stop
    assert np.allclose(old[-1], 0.0)


def test_the_watchdog_decelerates_at_the_fixed_rate_not_the_last_a():
    core = make_core()
    run(core, cmd(0.3, 0.0, 0.0, a=1.0), 200)  # reaches 0.3 after 150 ticks at a = 1
    qd = run(core, None, 40)
    assert np.allclose(qd[9:, 0], ramp_to_zero(np.array([0.3]), STOP_DECEL, 31)[:, 0])


# -- the protective stop ------------------------------------------------------------------------
@pytest.mark.parametrize("a", [1.0, 40.0])
def test_protective_stop_latches_at_the_fixed_deceleration(a):
    core = make_core()
    run(core, cmd(0.45, 0.0, 0.3, a=a), 500)
    core.protective_stop()
    qd = run(core, cmd(0.45, 0.0, 0.3, a=a), 40)  # speedj keeps coming: ignored while latched
    assert np.allclose(qd, ramp_to_zero(np.array([0.45, 0.0, 0.3]), STOP_DECEL, 40))
    s = core.state()
    assert s.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP == 3
    assert s.safety_status_bits & (1 << 2) and not s.safety_status_bits & 1
    assert s.runtime_state == T.RUNTIME_STOPPED == 1
    assert core.counters.ignored == 40
    assert not core.speedj(cmd(0.1, 0.0, 0.0, seq=core.seq)) and np.allclose(core.qd_target, 0.0)


def test_speed_stop_cannot_change_a_latched_stops_deceleration():
    core = make_core()
    cruise(core, 0.6, 0.0, 0.0)
    core.protective_stop()
    core.speed_stop(1.0)
    qd = run(core, None, 50)
    assert np.allclose(qd[:, 0], ramp_to_zero(np.array([0.6]), STOP_DECEL, 50)[:, 0])


def test_unlock_is_refused_for_5_s_then_accepted():
    core = make_core()
    cruise(core, 0.3, 0.0, 0.0)
    core.protective_stop()
    t_stop = core.t
    assert not core.unlock_protective_stop()
    while core.t - t_stop < 5.0 - 1e-9:
        assert not core.unlock_protective_stop(), core.t - t_stop
        core.tick(None, True, False)
    assert core.unlock_protective_stop()
    s = core.state()
    assert s.safety_mode == T.SAFETY_MODE_NORMAL and s.runtime_state == T.RUNTIME_PLAYING
    assert s.safety_status_bits == T.SAFETY_BIT_NORMAL
    assert np.allclose(s.actual_qd, 0.0)  # unlocking does not restart motion
    assert core.speedj(cmd(0.1, 0.0, 0.0, seq=core.seq))  # a new command does


def test_unlock_without_a_stop_is_refused():
    assert not make_core().unlock_protective_stop()


def test_a_veto_triggers_the_protective_stop_in_the_same_tick():
    core = make_core()
    cruise(core, 0.6, 0.3, 0.0)
    s = core.tick(cmd(0.6, 0.3, 0.0, seq=core.seq), True, True)
    assert s.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP
    assert np.allclose(s.actual_qd, [0.6 - STOP_DECEL * DT, 0.3 - 0.5 * STOP_DECEL * DT, 0.0])
    assert core.counters.ignored == 1


def test_protective_stop_on_mujoco_brings_the_joints_to_rest():
    core = make_core("mujoco")
    target = np.array([0.3, -0.2, 0.2, 0.1, 0.0, 0.0])
    run(core, cmd(*target, a=40.0), 60)
    core.protective_stop()
    qd = run(core, cmd(*target, a=40.0), 150)
    assert np.allclose(core.qd_cmd, 0.0)  # 0.3 / 15 = 20 ms of ramp
    assert np.abs(qd[-1]).max() < 1e-4
    assert core.state().safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP


# -- bad commands -------------------------------------------------------------------------------
BAD = {
    "short": cmd(0.1, 0.0),
    "long": cmd(0.1, 0.0, 0.0, 0.0),
    "2-d": SpeedJ(0, np.zeros((1, 3)), 20.0),
    "nan qd": cmd(0.1, math.nan, 0.0),
    "inf qd": cmd(math.inf, 0.0, 0.0),
    "nan a": cmd(0.1, 0.0, 0.0, a=math.nan),
    "inf t": cmd(0.1, 0.0, 0.0, t=math.inf),
    "over speed": cmd(0.0, -1.5, 0.0),
    "a = 0": cmd(0.1, 0.0, 0.0, a=0.0),
    "a < 0": cmd(0.1, 0.0, 0.0, a=-5.0),
    "a > accel_max": cmd(0.1, 0.0, 0.0, a=41.0),
    "t < 0": cmd(0.1, 0.0, 0.0, t=-0.1),
    "not numeric": SpeedJ(0, np.array(["a", "b", "c"]), 20.0),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_command_is_rejected_counted_and_the_robot_keeps_holding(name):
    core = make_core()
    cruise(core, 0.4, 0.0, 0.0)
    core.counters.last_error = ""
    qd = run(core, BAD[name], 5)
    assert core.counters.rejected == 5 and core.counters.last_error
    assert np.allclose(qd, [0.4, 0.0, 0.0])  # the last valid command stands...
    qd = run(core, BAD[name], 40)  # ...but bad commands do not feed the watchdog
    assert np.allclose(qd[4:], ramp_to_zero(np.array([0.4, 0.0, 0.0]), STOP_DECEL, 36))
    assert core.counters.watchdog_stops == 1


@pytest.mark.parametrize("name", ["nan qd", "over speed", "a = 0"])
def test_bad_commands_during_a_protective_stop_keep_it_decelerating(name):
    core = make_core()
    cruise(core, 0.5, 0.0, 0.0)
    core.protective_stop()
    qd = run(core, BAD[name], 40)
    assert np.allclose(qd[:, 0], ramp_to_zero(np.array([0.5]), STOP_DECEL, 40)[:, 0])
    assert core.counters.rejected == 40


# -- the gate -----------------------------------------------------------------------------------
def test_not_enabled_ignores_speedj_and_holds_position():
    core = make_core()
    q0 = core.state().actual_q
    qd = run(core, cmd(0.5, 0.5, 0.0), 20, enabled=False)
    assert np.allclose(qd, 0.0) and np.allclose(core.state().actual_q, q0)
    assert core.counters.ignored == 20 and core.counters.accepted == 0


def test_losing_enabled_while_moving_stops_at_the_fixed_deceleration():
    core = make_core()
    cruise(core, 0.3, 0.0, 0.0)
    qd = run(core, cmd(0.3, 0.0, 0.0), 30, enabled=False)
    assert np.allclose(qd[:, 0], ramp_to_zero(np.array([0.3]), STOP_DECEL, 30)[:, 0])
    q = core.state().actual_q
    run(core, cmd(0.3, 0.0, 0.0), 10, enabled=False)
    assert np.allclose(core.state().actual_q, q)  # and then holds
    assert core.state().safety_mode == T.SAFETY_MODE_NORMAL  # a gate, not a safety stop


def test_the_clock_counts_whole_ticks():
    core = make_core()
    run(core, None, 2500)
    assert core.t == 2500 * DT and core.state().timestamp == core.t and core.seq == 2500
