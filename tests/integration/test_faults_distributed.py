"""Every fault of docs/faults.md injected inside its service of a real distributed system."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import pytest

from tests.integration.realtime import (
    STOPPED,
    HoldSpan,
    first_running,
    first_stopped_after,
    hold_spans,
    newest,
    speed,
    story,
    wait_until,
)
from upaa.common import faults
from upaa.common.config import load_config
from upaa.common.wire import codec
from upaa.common.wire.messages import Lifecycle, RobotState, Veto
from upaa.services.runs.distributed import System
from upaa.services.runs.inprocess import RunResult, run_inprocess
from upaa.services.shell import client as tools

pytestmark = pytest.mark.integration

BASE = ['robot.env="pointmass"', "task.distance=0.3"]
DT = 0.002
START_S = 1.0  # well after the tare window (RUNNING from tick 52)
STOP_TICKS = 50  # the kill switch's budget, 100 ms at 500 Hz
# A veto follows its fault within 50 ticks (overspeed ramps to tcp_speed_max at speedj_accel in 25 ms,
# the measured power is filtered over 50 ms); stale_ft first holds: ft.timeout_ms + hold_max_ms = 270 ms.
VETO_TICKS = {"stale_ft": 150}
EXTRA = {"controller.ignore_alpha": ["tank.initial_j=1.0"], "ft.silent": ['ft.source="can"']}
K0 = round(START_S / DT)
FROM_START = ("ft.bias", "controller.ignore_alpha")  # a bias to tare; a tank too small from the start
LOST_S = 0.17  # robot.lost_speedj clears after this (tests/unit/test_faults.py)
STALL_S = 0.1  # supervisor.stale_state clears after this: one HOLD, well under hold_max_ms
CLEARS = {"robot.lost_speedj": f"+{LOST_S}", "supervisor.stale_state": f"+{STALL_S}"}
K2 = round(2.0 / DT)  # the realtime faults begin at 2 s
# A HOLD this many ticks before K2 may still hold the arm, or have it at rest, when the fault begins
# (25 ticks to stop, resume_ticks to re-arm, then the push builds its speed again): the run is retried
WINDOW_RETRIES, BEFORE_TICKS = 2, 300


def cfg(name: str, mode_sets: tuple[str, ...] = ()):
    spec = f"{name}@{0 if name in FROM_START else START_S}{CLEARS.get(name, '')}"
    return load_config(overrides=[*BASE, *EXTRA.get(name, ()), *mode_sets, f'scenario.faults=["{spec}"]'],
                       controller="upaa")  # fmt: skip


def run_lockstep(c):
    """(result, every state by seq, the children's exit codes) of a lockstep run that goes on 100 ms
    past its veto, so the stop can be seen."""
    with System(c, "lockstep") as system:
        end = system.wait_for_end()
        result = system.result(end)
        if result.summary["vetoed"]:
            after = result.summary["veto_tick"] + STOP_TICKS + 5
            wait_until(system, lambda: max(system.collector.state) >= after, 30.0, "the ticks after the veto")
        system.check_alive()  # no service crashed
        states = system.collector.state.copy()
    return result, states, {c.name: c.proc.returncode for c in system.children}


@pytest.mark.parametrize("fault", faults.CATALOGUE, ids=lambda f: f.name)
def test_every_fault_in_lockstep(fault):
    c = cfg(fault.name)
    result, states, codes = run_lockstep(c)
    s = result.summary
    assert codes == dict.fromkeys(codes, 0), codes  # every child stopped cleanly
    assert s["veto_reason"] == fault.veto and s["vetoed"] == bool(fault.veto), s
    if fault.name != "ft.silent":  # the CAN sensor runs only distributed
        local = run_inprocess(c, record_digests=True)
        n = len(result.digests)  # stale_limits: the collector ends one tick early (it cites a future seq)
        assert local.digests[:n] == result.digests and len(local.digests) - n <= 1
        assert local.summary["veto_tick"] == s["veto_tick"]
        assert s["veto_robot_tick"] == s["veto_tick"] == local.summary["veto_robot_tick"]  # lockstep: k
    if fault.veto:
        k = s["veto_tick"]
        assert K0 <= k <= K0 + VETO_TICKS.get(fault.veto, 50), (k, K0)
        assert speed(states[k + STOP_TICKS]) < STOPPED  # state(k + 1) is the first after limits(k)
    else:
        check_no_veto_outcome(fault.name, c, result)


def check_no_veto_outcome(name: str, c, result) -> None:
    """The outcome of the faults that must not veto, on the distributed run's own series."""
    d = result.series
    if name == "estimator.out_of_range":  # clamped exactly; row k holds limits(k - 1)
        p_max = c.controller.p_max
        assert np.all(d["p_plus"][K0 + 2 :] == p_max) and np.all(d["p_plus"][: K0 + 2] < p_max)
    elif name == "estimator.silent":  # held, then decaying (the values: tests/unit/test_faults.py)
        p = d["p_plus"][1:, c.task.axis]
        assert np.all(p[K0 + 1 : K0 + 250] == pytest.approx(p[K0], rel=1e-12))
        assert abs(p[-1] - c.controller.p_plus_initial) < abs(p[K0] - c.controller.p_plus_initial)
    elif name == "controller.ignore_alpha":  # the draw cap holds T at T- exactly
        assert abs(result.summary["tank_min_j"] - c.tank.t_min_j) < 1e-12 and d["alpha"].min() == 0.0
    elif name == "robot.lost_speedj":  # the watchdog stopped the arm; then on, within the catch-up bound
        speed = np.linalg.norm(d["tcp_speed"], axis=1)
        k1 = K0 + round(LOST_S / DT)
        assert speed[K0 + 25 : k1].max() < STOPPED
        assert speed[k1:].max() <= catch_up_bound(BASE, c)
    elif name == "supervisor.stale_state":  # one HOLD: stopped over it; the push goes on after it re-arms
        speed = np.linalg.norm(d["tcp_speed"], axis=1)
        rearmed = K0 + round(STALL_S / DT) + c.supervisor.resume_ticks  # the fixed stop takes 2 ticks here
        assert result.summary["holds"] == 1 and speed[K0 + 10 : rearmed - 1].max() < STOPPED
        assert speed[rearmed + 50 :].max() > 10 * STOPPED
    elif name == "ft.bias":  # tared out: w_ext as without the bias (the unit test bounds it by the noise)
        plain = run_inprocess(load_config(overrides=BASE, controller="upaa")).series
        assert np.mean(d["force"][:, :3] - plain["force"][:, :3]) == pytest.approx(faults.FT_BIAS_N)
        assert np.max(np.abs(d["w_ext"] - plain["w_ext"])) < 1e-9  # float rounding of the tare


class Vetoes:
    """The Veto messages of a running system (their t_monotonic is the supervisor's clock)."""

    def __init__(self, system: System) -> None:
        self.seen: list[Veto] = []
        self.sub = system.session.declare_subscriber(
            system.keys.veto, lambda sample: self.seen.append(codec.decode(Veto, sample.payload.to_bytes()))
        )


@pytest.mark.parametrize(
    "name", ["controller.underreport_energy", "robot.protective_stop", "robot.overspeed"]
)
def test_faults_in_realtime_veto_and_the_tcp_stops_within_100_ms(name):
    """The veto judges a robot tick in the window after the fault began, and the TCP stops within 100
    ms of it. The run is retried (at most WINDOW_RETRIES times, each one said) when the veto came late
    and a HOLD overlapped the BEFORE_TICKS before the window up to the tick it judged: a stall of the
    host, the named fail-safe event, stopped the arm, so the fault met an arm at rest or re-arming."""
    fault = faults.BY_NAME[name]
    c = load_config(
        overrides=[*BASE, "task.distance=1.0", f'scenario.faults=["{name}@2"]'], controller="upaa"
    )
    for attempt in range(WINDOW_RETRIES):
        if not (held := veto_attempt(c, fault.veto, last=False)):
            return
        print(f"\nretry {attempt + 1} of {WINDOW_RETRIES}: the veto came late, after HOLD(s) {held}")
    veto_attempt(c, fault.veto, last=True)


def veto_attempt(c, reason: str, last: bool) -> list[HoldSpan]:
    """One run, checked; or (not the last attempt) the HOLDs that explain a late veto, unchecked."""
    with System(c, "realtime") as system:
        vetoes = Vetoes(system)
        try:
            wait_until(system, lambda: vetoes.seen, 30.0, "the veto")
            veto = vetoes.seen[0]
            assert veto.reason == reason, story(system)
            # the robot tick the veto judged: after the fault began (less a watchdog period, the most a
            # moving robot's limits may lag its own tick), within the lockstep bound of 50 ticks after it
            # (the summary's veto_robot_tick: the Veto message may come before the collector has the limits)
            judged = wait_until(system, system.collector.veto, 5.0, "the vetoed limits").basis_seq
            spans = hold_spans(system.collector)
            held = [h for h in spans if h.last_basis >= K2 - BEFORE_TICKS and h.first_basis <= judged]
            in_window = K2 - 10 <= judged <= K2 + 50
            if not in_window and held and not last:
                return held
            assert in_window, (judged, K2, spans, first_running(system.collector), story(system))
            check_the_stop(system, veto)
        finally:
            vetoes.sub.undeclare()
    return []


def check_the_stop(system: System, veto: Veto) -> None:
    """The TCP stopped within 100 ms of the veto, which came after the fault; no service crashed."""
    t1 = wait_until(
        system, lambda: first_stopped_after(system, veto.t_monotonic, latched=True), 10.0, "the stop"
    )
    assert t1 - veto.t_monotonic <= 0.100, f"stopped {1e3 * (t1 - veto.t_monotonic):.1f} ms after the veto"
    # the robot's start, to within the fastest delivery (as first_stopped_after has it): at most 10 ms
    states, arrivals = system.collector.state.copy(), dict(system.collector.state_t)
    start = min(arrivals[k] - states[k].timestamp for k in arrivals if k in states)
    assert start + 2.0 - 0.010 <= veto.t_monotonic, "the veto came before the fault"
    time.sleep(0.3)
    system.check_alive()


def test_a_reset_is_refused_while_the_fault_persists_and_granted_once_it_clears():
    """robot.nonfinite_state@2+4 in realtime: a reset at ~2.5 s is refused, one after 6 s is granted.

    The times are the robot's ticks as the test's collector sees them. The collector is not
    prioritised and on a loaded host lags the system by up to about 1 s (0.6-1.0 s measured here), so
    the fault lasts 4 s: a reset sent at 2.5 s by the collector's view still meets it."""
    sets = [*BASE, "task.back_and_forth=true", "task.duration_s=60"]  # under way well past the reset
    c = load_config(overrides=[*sets, 'scenario.faults=["robot.nonfinite_state@2+4"]'], controller="upaa")
    with System(c, "realtime") as system:
        ep, rid = system.endpoint, c.robot.id
        wait_until(system, lambda: system.collector.veto(), 30.0, "the veto")
        assert system.collector.veto().veto_reason == "nonfinite_state", story(system)
        while newest(system)[0].seq * DT < 2.5:
            time.sleep(0.01)
        tools.reset(ep, rid)

        def refused():
            st = system.status("supervisor", 0.5)
            return st is not None and "reset refused" in st.last_error and st.last_error

        assert "nonfinite_state still fails" in wait_until(system, refused, 10.0, "the refusal")
        assert system.collector.limits[max(system.collector.limits)].veto
        while newest(system)[0].seq * DT < 6.2:  # the fault has cleared
            time.sleep(0.01)
        tools.reset(ep, rid)
        newest_limits = lambda: system.collector.limits[max(system.collector.limits)]  # noqa: E731
        wait_until(system, lambda: not newest_limits().veto, 10.0, "the reset to be granted")
        # RUNNING again once the robot unlocked its protective stop (5 s after it), and moving
        wait_until(system, lambda: newest_limits().lifecycle == Lifecycle.RUNNING, 15.0, "RUNNING")
        wait_until(system, lambda: speed(newest(system)[0]) > 0.01, 10.0, "motion after the reset")
        system.check_alive()


class WindowRun(NamedTuple):
    """A realtime run with a fault window at K2: what the tests below read of it."""

    end: int
    result: RunResult
    states: dict[int, RobotState]
    spans: list[HoldSpan]
    reanchors: float | None  # the controller's own count (None: its status did not answer)
    first_running: int  # the first tick the controller ran, for the failure messages


def realtime_window_run(c) -> WindowRun:
    """The run, again (at most WINDOW_RETRIES times, each one said) when a HOLD began in the
    BEFORE_TICKS before the window: a stall of the host, the named fail-safe event, then stopped the
    arm before the fault did, and the window shows that HOLD instead of the fault."""
    for attempt in range(WINDOW_RETRIES):
        run = window_run_once(c)
        early = [h for h in run.spans if K2 - BEFORE_TICKS <= h.first_basis < K2]
        if not early:
            return run
        print(f"\nretry {attempt + 1} of {WINDOW_RETRIES}: a HOLD before the fault window, {early}")
    return window_run_once(c)


def window_run_once(c) -> WindowRun:
    with System(c, "realtime") as system:
        end = system.wait_for_end()
        result = system.result(end)
        status = system.status("controller", 1.0)
        run = WindowRun(
            end, result, system.collector.state.copy(), hold_spans(system.collector),
            status.metrics["reanchors"] if status is not None else None,
            first_running(system.collector),
        )  # fmt: skip
        system.check_alive()
    return run


def test_lost_commands_in_realtime_stop_the_arm_and_the_push_goes_on_without_a_veto():
    """robot.lost_speedj@2+0.17 in realtime: the watchdog stops the arm, the controller re-anchors, and
    the push completes with no veto (holds allowed) and no catch-up beyond its bound.

    The re-anchor is the tracking check's (the controller's reanchors), or a HOLD's that came in the
    window (a stall of the host, the named fail-safe event): a HOLD re-anchors x_d at the measured pose
    itself, so the tracking check then finds nothing to do."""
    sets = [*BASE, "task.distance=0.4"]
    c = load_config(overrides=[*sets, f'scenario.faults=["robot.lost_speedj@2+{LOST_S}"]'], controller="upaa")
    run = realtime_window_run(c)
    states, why = run.states, (run.spans, run.reanchors, run.first_running)
    assert not run.result.summary["vetoed"], (run.result.summary["veto_reason"], run.result.summary)
    k0, k1 = K2, round((2.0 + LOST_S) / DT)  # the robot's ticks of the window
    held = [h for h in run.spans if h.first_basis <= k1 and h.last_basis >= k0]
    assert (run.reanchors or 0) >= 1 or held, why
    if held:
        print(f"\nre-anchored by {len(held)} HOLD(s) in the window: {held}")
    before = [speed(states[k]) for k in range(k0 - 10, k0) if k in states]
    stopped = [speed(states[k]) for k in range(k0 + 25, k1) if k in states]
    assert before and min(before) > 0.02 and stopped and max(stopped) < STOPPED, why
    bound = catch_up_bound(sets, c)
    assert max(speed(states[k]) for k in states if k1 <= k <= run.end) <= bound  # in the run


SLOW_FOR_S = 0.2  # controller.slow clears after this: its answers then lag about 100 ms


def test_a_slow_controller_in_realtime_holds_on_telemetry_about_old_ticks_and_the_push_goes_on():
    """controller.slow@2+0.2: each answer takes 3 ms, so telemetry and speedj keep arriving every 3 ms,
    but about ticks 1 ms older each time. Nothing falls silent; the supervisor holds on the telemetry's
    content age (docs/architecture.md, "Content age"), the arm stops, and once the controller has caught
    up the system re-arms by itself and the push completes with no veto."""
    sets = [*BASE, "task.distance=0.4"]
    c = load_config(
        overrides=[*sets, f'scenario.faults=["controller.slow@2+{SLOW_FOR_S}"]'], controller="upaa"
    )
    run = realtime_window_run(c)
    states, end, why = run.states, run.end, (run.spans, run.first_running)
    assert not run.result.summary["vetoed"], (run.result.summary["veto_reason"], run.result.summary)
    k0, k1 = K2, round((2.0 + SLOW_FOR_S) / DT)
    # the window's HOLDs (by the robot ticks they judged) are the telemetry's content age, nothing else;
    # a HOLD elsewhere in the run is a stall of the host (the named fail-safe event), said and allowed
    window = [h for h in run.spans if k0 <= h.first_basis <= k1 + 40]
    assert window and {h.cause for h in window} == {"telemetry"}, why
    if outside := [h for h in run.spans if h not in window]:
        print(f"\nHOLDs outside the fault window (stalls of the host): {outside}")
    # the i-th answer of the window comes about i + 3 ms after its state: past 20 ms after ~17 states
    # (about 50 ms, 25 ticks); then 25 ticks to stop
    before = [speed(states[k]) for k in range(k0 - 10, k0) if k in states]
    stopped = [speed(states[k]) for k in range(k0 + 75, k1 + 40) if k in states]
    assert before and min(before) > 0.02 and stopped and max(stopped) < STOPPED, why
    # re-armed from rest, bumpless: no catch-up at all (without the content age the watchdog stopped the
    # arm with no hold, the controller re-anchored, and the arm reached 0.2 m/s after; docs/faults.md)
    # (up to the run's end: past it x_d stands still at the end and the arm closes its lead on the box)
    assert max(speed(states[k]) for k in states if k1 <= k <= end) <= own_top_speed(sets)


def catch_up_bound(sets: list[str], c) -> float:
    """The TCP speed a push may reach after lost commands: its own top speed without the fault, in
    process, plus the re-anchored catch-up, ik_pos_gain x max_track_err_m (docs/architecture.md)."""
    return own_top_speed(sets) + c.controller.ik_pos_gain * c.controller.max_track_err_m


def own_top_speed(sets: list[str]) -> float:
    """The TCP's top speed in the same push without a fault, in process [m/s]."""
    plain = run_inprocess(load_config(overrides=sets, controller="upaa")).series["tcp_speed"]
    return float(np.linalg.norm(plain, axis=1).max())
