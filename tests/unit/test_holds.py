"""HOLD: a stale input stops the robot without a latch, then re-arms; too long or too often, it latches."""

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.common.tick import initial_limits
from upaa.common.wire.messages import SAFETY_MODE_NORMAL, Lifecycle
from upaa.services.runs.inprocess import make_cores
from upaa.services.supervisor.core import SupervisorInputs
from upaa.services.supervisor.holds import Holds, Verdict

CFG = load_config(overrides=['robot.env="pointmass"', "task.distance=0.3"])
S = CFG.supervisor
DT = CFG.robot.dt_s


def test_the_shipped_hold_settings():
    assert S.heartbeat_timeout_ms == 20.0 and S.hold_max_ms == 250.0
    assert S.resume_ticks == 50 and S.max_holds_per_min == 10


def test_a_short_stale_input_holds_then_resumes_after_exactly_resume_ticks():
    holds, t = Holds(S), 0.0
    assert holds.step(0, "", 0.0, t) is Verdict.RUN  # the control: nothing stale, nothing held
    for k in range(1, 11):
        t = k * DT
        assert holds.step(k, "state", 20.0 + 2.0 * k, t) is Verdict.HOLD
    verdicts = [holds.step(k, "", 0.0, (k + 11) * DT) for k in range(S.resume_ticks)]
    assert verdicts[:-1] == [Verdict.HOLD] * (S.resume_ticks - 1) and verdicts[-1] is Verdict.RESUME
    assert holds.step(99, "", 0.0, 1.0) is Verdict.RUN
    (hold,) = holds.done
    assert hold.tick == 1 and hold.cause == "state"
    assert hold.duration_s == pytest.approx((S.resume_ticks + 9) * DT)
    totals = holds.totals(1.0)
    assert totals.holds == 1 and totals.longest_hold_ms == pytest.approx(1e3 * hold.duration_s)


def test_a_stale_input_again_restarts_the_resume_count():
    holds = Holds(S)
    holds.step(0, "telemetry", 25.0, 0.0)
    for k in range(S.resume_ticks - 1):
        assert holds.step(k, "", 0.0, 0.0) is Verdict.HOLD
    assert holds.step(0, "telemetry", 25.0, 0.0) is Verdict.HOLD  # one tick short of re-arming
    assert [holds.step(k, "", 0.0, 0.0) for k in range(S.resume_ticks)][-1] is Verdict.RESUME
    assert len(holds.done) == 1  # one hold, not two


def test_staleness_longer_than_hold_max_ms_latches():
    holds = Holds(S)
    assert holds.step(0, "state", S.hold_max_ms, 0.0) is Verdict.HOLD  # at the limit: still a hold
    assert holds.step(1, "state", S.hold_max_ms + 0.1, 0.25) is Verdict.LATCH
    assert not holds.active and holds.done[0].duration_s == pytest.approx(0.25)


def test_one_hold_more_than_max_holds_per_min_latches_and_a_minute_later_it_holds_again():
    holds = Holds(S)

    def one_hold(t: float) -> Verdict:
        first = holds.step(0, "heartbeat", 30.0, t)
        if first is Verdict.HOLD:
            for _ in range(S.resume_ticks):
                holds.step(0, "", 0.0, t)
        return first

    assert [one_hold(1.0 * i) for i in range(S.max_holds_per_min)] == [Verdict.HOLD] * S.max_holds_per_min
    assert one_hold(30.0) is Verdict.LATCH
    holds = Holds(S)
    for i in range(S.max_holds_per_min):
        one_hold(1.0 * i)
    assert (
        one_hold(1.0 * (S.max_holds_per_min - 1) + 60.0) is Verdict.HOLD
    )  # the first fell out of the minute


# -- the whole in-process loop, on the point mass, with staleness injected in the supervisor's inputs --


def push(stale_from: int, stale_ticks: int, age_ms: float, cause: str = "telemetry") -> dict:
    """run_inprocess's loop, the supervisor told `cause` is stale for stale_ticks from tick stale_from."""
    cores = make_cores(CFG)
    state, limits_prev, p_plus_prev, pending = cores.robot.reset(), initial_limits(CFG), None, None
    cores.supervisor.arm()
    log = {k: [] for k in ("lifecycle", "speed", "tau", "tank", "kp", "tcp", "running", "x_err", "xdot")}
    for k in range(20000):
        out = cores.controller.step(state, limits_prev)
        p_plus = cores.estimator.step(out.telemetry)
        stale = frozenset({cause}) if stale_from <= k < stale_from + stale_ticks else frozenset()
        age = age_ms if stale else 0.0
        inputs = SupervisorInputs(out.telemetry, state, p_plus_prev, stale=stale, stale_age_ms=age)
        limits = cores.supervisor.step(k, inputs)
        state = cores.robot.tick(pending, limits.lifecycle == Lifecycle.RUNNING, limits.veto)
        pending, limits_prev, p_plus_prev = out.speedj, limits, p_plus
        log["lifecycle"].append(limits.lifecycle)
        log["speed"].append(float(np.linalg.norm(state.actual_TCP_speed[:3])))
        log["tau"].append(cores.controller.tau)
        log["tank"].append(limits.tank_energy_j)
        log["kp"].append(cores.controller.kp[CFG.task.axis])
        log["tcp"].append(state.actual_TCP_pose[CFG.task.axis])
        log["running"].append(out.telemetry.running)
        log["x_err"].append(float(np.linalg.norm(out.telemetry.x_err)))
        log["xdot"].append(float(np.linalg.norm(out.telemetry.xdot)))
        if cores.controller.tau >= 3.0 or limits.veto:
            break
    return {"log": {n: np.asarray(v) for n, v in log.items()}, "cores": cores, "state": state}


@pytest.fixture(scope="module")
def held():
    return push(stale_from=1000, stale_ticks=30, age_ms=60.0)  # a 60 ms stall, mid-push at 0.1 m/s


def test_a_hold_mid_push_stops_the_robot_freezes_the_controller_and_resumes_by_itself(held):
    log, sup = held["log"], held["cores"].supervisor
    life = log["lifecycle"]
    assert life[999] == Lifecycle.RUNNING and log["speed"][999] > 0.05  # moving before the stall
    hold = np.flatnonzero(life == Lifecycle.HOLD)
    assert hold[0] == 1000 and np.all(np.diff(hold) == 1)  # one contiguous hold
    assert len(hold) == 30 + S.resume_ticks - 1  # stale, then fresh: the resume_ticks-th fresh tick re-arms
    end = hold[-1]
    assert life[end + 1] == Lifecycle.ARMED and life[end + 2] == Lifecycle.RUNNING
    # controlled stop: under 1 mm/s within the 20 ms watchdog budget at the fixed deceleration
    assert max(log["speed"][1000 + 25 : end]) < 1e-3
    assert len(set(log["tau"][1001 : end + 2])) == 1  # the task clock stood still
    assert len(set(log["kp"][1001 : end + 2])) == 1  # and adaptation
    assert len(set(log["tank"][1001 : end + 2])) == 1  # the tank untouched
    assert not log["running"][1001 : end + 2].any()
    assert not sup.vetoed and log["tau"][-1] >= 3.0  # the push went on to the end
    assert max(log["speed"][end:]) > 0.5 * log["speed"][999]  # moving again, power-limited as before
    assert held["state"].safety_mode == SAFETY_MODE_NORMAL  # never a protective stop
    totals = sup.holds.totals(sup.now_s)
    assert totals.holds == 1 and totals.longest_hold_ms == pytest.approx(1e3 * len(hold) * DT)


def test_the_resume_is_bumpless(held):
    """The first RUNNING tick after the hold starts from the measured pose, at rest, on the reference."""
    log = held["log"]
    first = np.flatnonzero(log["lifecycle"] == Lifecycle.HOLD)[-1] + 3  # telemetry lags limits one tick
    assert log["running"][first] and not log["running"][first - 1]
    assert log["x_err"][first] < 1e-9 and log["xdot"][first] == 0.0
    assert log["x_err"][999] > 1e-4 and log["xdot"][999] > 0.01  # control: mid-push it lags and moves


def test_staleness_past_hold_max_latches_a_stale_veto_and_the_robot_stays_stopped():
    ticks = int(np.ceil(S.hold_max_ms * 1e-3 / DT)) + 5
    run = push(stale_from=1000, stale_ticks=ticks, age_ms=300.0, cause="state")
    sup = run["cores"].supervisor
    assert sup.vetoed and sup.veto_reason == "stale_state" and sup.veto_tick == 1000
    assert run["log"]["lifecycle"][-1] == Lifecycle.STOPPED
    assert run["state"].safety_mode != SAFETY_MODE_NORMAL  # the veto is a latched protective stop


def test_a_hold_never_latches_a_real_check():
    """Control: a kill during a hold still latches at once."""
    cores = make_cores(CFG)
    sup = cores.supervisor
    sup.arm()
    sup.lifecycle = Lifecycle.HOLD
    sup.holds.step(0, "state", 30.0, 0.0)
    lim = sup.step(
        1, SupervisorInputs(None, None, None, kill=True, stale=frozenset({"state"}), stale_age_ms=40)
    )
    assert lim.veto and lim.veto_reason == "kill" and lim.lifecycle == Lifecycle.STOPPED


def running_supervisor():
    """A supervisor core brought to RUNNING by fresh, empty ticks."""
    sup = make_cores(CFG).supervisor
    sup.arm()
    k = 0
    while sup.lifecycle != Lifecycle.RUNNING:
        sup.step(k, SupervisorInputs(None, None, None))
        k += 1
    return sup, k


def test_a_silent_estimator_is_answered_by_the_fallback_not_by_a_hold():
    sup, k = running_supervisor()
    for j in range(k, k + 2000):  # 4 s without the estimator: held, then decaying
        lim = sup.step(j, SupervisorInputs(None, None, None, estimator_stale=True))
        assert lim.lifecycle == Lifecycle.RUNNING and not lim.veto
    assert sup.estimator_fallback()
    lim = sup.step(k + 2000, SupervisorInputs(None, None, None, stale=frozenset({"state"}), stale_age_ms=25))
    assert lim.lifecycle == Lifecycle.HOLD and lim.hold_reason == "state" and lim.holds == 1  # the control


def test_armed_counts_down_only_while_every_input_is_fresh():
    sup = make_cores(CFG).supervisor
    sup.arm()
    silent = SupervisorInputs(None, None, None, stale=frozenset({"state"}), stale_age_ms=float("inf"))
    for k in range(10 * CFG.ft.tare_ticks):  # a robot that never spoke: never RUNNING, never a veto
        lim = sup.step(k, silent)
        assert lim.lifecycle == Lifecycle.ARMED and not lim.veto
    ticks = 0
    while sup.step(ticks, SupervisorInputs(None, None, None)).lifecycle == Lifecycle.ARMED:
        ticks += 1
    assert ticks == CFG.ft.tare_ticks - 1  # then the tare window, as at any start
