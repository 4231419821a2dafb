"""Every check of SupervisorCore with crafted messages: just inside its limit no veto, outside its reason.

The inputs are real Telemetry, RobotState and PPlus messages, and the configuration is the shipped one.
Each limit is probed at a margin far below its own size and far above float rounding, so a test fails
if its check is removed (tests/mutations.py removes each one) or if the limit moves.
"""

import math

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.common.wire.messages import (
    SAFETY_MODE_NORMAL,
    SAFETY_MODE_PROTECTIVE_STOP,
    SAFETY_MODE_REDUCED,
    Lifecycle,
    Limits,
    PPlus,
    RobotState,
    Telemetry,
)
from upaa.services.shell.node import Arrival, Mailbox
from upaa.services.supervisor.core import HISTORY, SupervisorCore, SupervisorInputs
from upaa.services.supervisor.service import content_age

CFG = load_config()
S, C, DT = CFG.supervisor, CFG.controller, CFG.robot.dt_s
P0 = C.p_plus_initial
ZERO, ONE = np.zeros(3), np.ones(3)
INSIDE = (0.5, 0.5, 0.5)  # a TCP position well inside the workspace [m]


def state(speed=ZERO, force=ZERO, pos=INSIDE, safety=SAFETY_MODE_NORMAL) -> RobotState:
    six = lambda v: np.concatenate([np.asarray(v, dtype=float), np.zeros(3)])  # noqa: E731
    return RobotState(0.0, 0, np.zeros(6), np.zeros(6), six(pos), six(speed), six(force), safety_mode=safety)


def telemetry(seq, limits_seq, drawn_j, applied_w=0.0, axis=1, running=True, ft_stale=False) -> Telemetry:
    """Telemetry whose applied power xdot * gamma_star * w_bar is applied_w on one axis."""
    xdot = np.zeros(3)
    xdot[axis] = 0.1
    w_bar = xdot * (applied_w / 0.01)  # xdot_i w_bar_i = applied_w
    return Telemetry(
        seq=seq, limits_seq=limits_seq, running=running, x=ZERO, x_d=ZERO, xdot=xdot, xdot_d=ZERO,
        x_err=ZERO, eps=ZERO, w_ext=ZERO, w_bar=w_bar, kd=ZERO, kp=ZERO, w_ff=ZERO, p=xdot * w_bar,
        gamma=ONE, gamma_star=ONE, alpha=1.0, w_c_star=ZERO, d=0.0, drawn_j=drawn_j, stored_j=0.0,
        ft_stale=ft_stale,
    )  # fmt: skip


class Run:
    """A SupervisorCore armed and brought to RUNNING by ft.tare_ticks fresh ticks, then fed tick by tick."""

    def __init__(self, cfg=CFG) -> None:
        self.sup = SupervisorCore(cfg)
        self.sup.arm()
        self.k = 0
        self.drawn_j = 0.0  # the controller's cumulative draw
        while self.sup.lifecycle != Lifecycle.RUNNING:
            self.step()
        assert self.k == cfg.ft.tare_ticks

    def step(self, tel=None, st=None, p_plus=P0, **kw) -> Limits:
        pp = None if p_plus is None else PPlus(self.k - 1, np.full(3, p_plus, dtype=float))
        lim = self.sup.step(self.k, SupervisorInputs(tel, st, pp, **kw))
        self.k += 1
        return lim

    def draw(self, applied_w, extra_j=0.0, limits_seq=None, seq=None, **kw) -> Limits:
        """One telemetry tick that drew dt * applied_w (plus extra_j it did not account for)."""
        self.drawn_j += DT * max(applied_w, 0.0) + extra_j
        cite = self.k - 1 if limits_seq is None else limits_seq
        tel = telemetry(self.k if seq is None else seq, cite, self.drawn_j, applied_w)
        return self.step(tel, **kw)


def assert_clear(lim: Limits) -> None:
    assert not lim.veto and lim.veto_reason == "" and lim.lifecycle == Lifecycle.RUNNING, lim


def assert_veto(run: Run, lim: Limits, reason: str) -> None:
    assert lim.veto and lim.veto_reason == reason and lim.lifecycle == Lifecycle.STOPPED, lim
    assert run.sup.vetoes == [(run.k - 1, reason)] and run.sup.veto_tick == run.k - 1


# -- kill -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("running", [True, False])
def test_kill_latches_at_once_in_armed_and_running(running):
    sup = Run().sup if running else SupervisorCore(CFG)
    if not running:
        sup.arm()
    assert not sup.step(100, SupervisorInputs(None, None, None)).veto  # the control
    lim = sup.step(101, SupervisorInputs(None, None, None, kill=True))
    assert lim.veto and lim.veto_reason == "kill" and lim.lifecycle == Lifecycle.STOPPED
    assert sup.veto_tick == 101


# -- the telemetry checks ---------------------------------------------------------------------------


def test_tank_floor_vetoes_a_draw_the_tank_did_not_have():
    """A cumulative draw that jumps (lost messages carry it) past T - (T- - energy_tolerance_j)."""
    floor_j = CFG.tank.t_min_j - S.energy_tolerance_j
    margin_j = 0.1 * S.energy_tolerance_j
    inside = Run()
    lim = inside.draw(0.0, extra_j=CFG.tank.initial_j - floor_j - margin_j)
    assert_clear(lim)
    assert lim.tank_energy_j == CFG.tank.t_min_j and lim.alpha == 0.0  # clamped at T-, alpha shut
    outside = Run()
    assert_veto(outside, outside.draw(0.0, extra_j=CFG.tank.initial_j - floor_j + margin_j), "tank_floor")


def test_unknown_limits_seq_vetoes_a_seq_never_sent_or_no_longer_kept():
    run = Run()
    for _ in range(HISTORY + 10):
        assert_clear(run.step())
    assert_clear(run.draw(0.1, limits_seq=run.k - 1))  # the newest
    assert_clear(run.draw(0.1, limits_seq=run.k - HISTORY))  # the oldest still kept
    assert_veto(run, run.draw(0.1, limits_seq=run.k - HISTORY - 1), "unknown_limits_seq")
    future = Run()
    assert_veto(future, future.draw(0.1, limits_seq=future.k), "unknown_limits_seq")  # not yet sent


def test_valve_vetoes_power_above_the_bound_of_the_limits_it_cites():
    margin_w = 0.1 * S.valve_tolerance_w
    inside = Run()
    assert_clear(inside.draw(P0 + S.valve_tolerance_w - margin_w))
    outside = Run()
    assert_veto(outside, outside.draw(P0 + S.valve_tolerance_w + margin_w), "valve")


def test_valve_uses_the_bound_of_the_cited_limits_not_the_newest():
    run = Run()
    old = run.k - 1
    lim = run.step(p_plus=1.0)  # p_plus raised to 1 W in limits(k)
    assert lim.p_plus_w.tolist() == [1.0] * 3
    assert_clear(run.draw(0.9))  # cites limits(k): within 1 W
    assert_veto(run, run.draw(0.9, limits_seq=old), "valve")  # cites the older 0.4 W limits


@pytest.mark.parametrize("sign", [1.0, -1.0])  # over- and under-reported
def test_energy_mismatch_vetoes_a_draw_that_disagrees_with_the_power_applied(sign):
    margin_j = 0.1 * S.energy_tolerance_j
    inside, outside = Run(), Run()
    for run in (inside, outside):
        assert_clear(run.draw(0.3))  # the first telemetry: nothing to compare with yet
    # over two ticks, so that an under-report stays within the tick's own draw (dt * 0.3 W = 0.6 mJ):
    # the gap is summed over consecutive telemetry
    for _ in range(2):
        assert_clear(inside.draw(0.3, extra_j=sign * (S.energy_tolerance_j - margin_j) / 2))
    assert_clear(outside.draw(0.3, extra_j=sign * (S.energy_tolerance_j + margin_j) / 2))
    assert_veto(
        outside, outside.draw(0.3, extra_j=sign * (S.energy_tolerance_j + margin_j) / 2), "energy_mismatch"
    )


def test_energy_is_compared_only_across_consecutive_telemetry():
    """A lost message carries its draw into the next cumulative figure: no mismatch across a gap."""
    run = Run()
    assert_clear(run.draw(0.3))
    lim = run.draw(0.3, extra_j=5 * S.energy_tolerance_j, seq=run.k + 1)  # seq k skipped
    assert_clear(lim)
    assert lim.tank_energy_j == pytest.approx(CFG.tank.initial_j - run.drawn_j, abs=1e-12)


@pytest.mark.parametrize("counter", ["drawn_j", "stored_j"])
def test_a_cumulative_energy_that_falls_vetoes_and_refills_nothing(counter):
    """Both energies are cumulative: one that falls would hand the tank back energy it never had."""
    control, faulty = Run(), Run()
    for run in (control, faulty):
        assert_clear(run.draw(0.3))
        assert_clear(run.draw(0.3))
    tank_j = faulty.sup.tank_energy_j
    assert_clear(control.draw(0.3))  # the control: the same tick with its counters growing
    tel = telemetry(faulty.k, faulty.k - 1, faulty.drawn_j + DT * 0.3, 0.3)
    lim = faulty.step(tel._replace(**{counter: getattr(tel, counter) - 1.0}))
    assert_veto(faulty, lim, "energy_mismatch")
    assert lim.tank_energy_j <= tank_j


def braking(run: Run, ticks: int, extra_j: float) -> list[Limits]:
    """Telemetry that brakes at 0.3 W on one axis and offers the tank dt * 0.3 J a tick (phi = 1,
    eta = 0 as shipped: exactly what eq. (20) allows) plus extra_j it had no power for."""
    out, stored_j = [], 0.0
    for _ in range(ticks):
        stored_j += DT * 0.3 + extra_j
        out.append(run.step(telemetry(run.k, run.k - 1, run.drawn_j, -0.3)._replace(stored_j=stored_j)))
        if out[-1].veto:
            break
    return out


def test_offering_the_tank_more_than_the_braking_power_vetoes_once_the_excess_adds_up():
    assert CFG.controller.eta == 0.0  # the shipped eta: only braking may offer energy
    inside, outside = Run(), Run()
    start_j = CFG.tank.initial_j
    lims = braking(inside, 200, 0.0)  # 0.12 J offered honestly: no veto, and the tank takes it
    assert all(not lim.veto for lim in lims)
    assert lims[-1].tank_energy_j == pytest.approx(start_j + 200 * DT * 0.3, rel=1e-9)
    extra_j = 0.3 * S.energy_tolerance_j  # far below the per-tick tolerance, but it adds up
    lims = braking(outside, 200, extra_j)
    n = math.floor(S.energy_tolerance_j / extra_j) + 1  # the first tick whose summed excess is over
    assert len(lims) in (n, n + 1) and lims[-1].veto_reason == "energy_mismatch", (len(lims), n)


def test_telemetry_checks_wait_for_running_telemetry():
    run = Run()
    tel = telemetry(run.k, run.k - 1, 0.0, applied_w=10 * P0, running=False)
    assert_clear(run.step(tel))  # a frozen controller reports no applied power
    assert_veto(run, run.draw(10 * P0), "valve")  # the control


# -- the state checks -------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["force", "speed", "pos"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_nonfinite_state_vetoes(field, bad):
    run = Run()
    values = {"force": [0.0, -5.0, 0.0], "speed": [0.0, 0.05, 0.0], "pos": list(INSIDE)}
    assert_clear(run.step(st=state(**values)))
    values[field][2] = bad
    assert_veto(run, run.step(st=state(**values)), "nonfinite_state")


@pytest.mark.parametrize("mode", [SAFETY_MODE_REDUCED, SAFETY_MODE_PROTECTIVE_STOP])
def test_robot_protective_stop_vetoes_any_safety_mode_but_normal(mode):
    run = Run()
    assert_clear(run.step(st=state(safety=SAFETY_MODE_NORMAL)))
    assert_veto(run, run.step(st=state(safety=mode)), "robot_protective_stop")


def power_state(power_w: float) -> RobotState:
    """0.1 m/s along +Y against a force that makes -F.v = power_w (well under the speed, force limits)."""
    return state(speed=(0.0, 0.1, 0.0), force=(0.0, -power_w / 0.1, 0.0))


def test_measured_power_below_the_bound_plus_margin_never_vetoes():
    limit_w = 3 * P0 + S.power_margin_w
    run = Run()
    for _ in range(int(40 * S.power_filter_s / DT)):  # 40 filter time constants: fully settled
        assert_clear(run.step(st=power_state(limit_w - 0.01)))
    assert run.sup.measured_power_w == pytest.approx(limit_w - 0.01, abs=1e-9)


def test_measured_power_above_the_bound_plus_margin_vetoes_when_the_filter_crosses_it():
    """The first-order filter after j ticks is P (1 - (1 - a)^j), a = 1 - exp(-dt / power_filter_s)."""
    limit_w, power_w = 3 * P0 + S.power_margin_w, 3 * P0 + S.power_margin_w + 0.01
    a = 1.0 - math.exp(-DT / S.power_filter_s)
    crossing = math.ceil(math.log(1.0 - limit_w / power_w) / math.log(1.0 - a))  # first j above the limit
    run = Run()
    for _ in range(crossing - 1):
        assert_clear(run.step(st=power_state(power_w)))
    assert_veto(run, run.step(st=power_state(power_w)), "measured_power")


def test_measured_power_follows_the_approved_p_plus():
    run = Run()
    for _ in range(int(40 * S.power_filter_s / DT)):
        assert_clear(run.step(st=power_state(3 * P0 + S.power_margin_w + 0.01), p_plus=1.0))


DIAGONAL = np.ones(3) / math.sqrt(3.0)  # the norm is checked, not a component


@pytest.mark.parametrize(("kwarg", "limit", "reason"), [
    ("speed", S.tcp_speed_max, "tcp_speed"),
    ("force", S.contact_force_max_n, "contact_force"),
])  # fmt: skip
def test_speed_and_force_norms_veto_just_above_their_limit(kwarg, limit, reason):
    run = Run()
    assert_clear(run.step(st=state(**{kwarg: DIAGONAL * limit * (1 - 1e-6)})))
    assert_veto(run, run.step(st=state(**{kwarg: DIAGONAL * limit * (1 + 1e-6)})), reason)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("side", ["min", "max"])
def test_workspace_vetoes_a_tcp_just_outside_a_face(axis, side):
    bound = (S.workspace_min if side == "min" else S.workspace_max)[axis]
    out = -1e-6 if side == "min" else 1e-6
    pos = list(INSIDE)
    run = Run()
    pos[axis] = bound
    assert_clear(run.step(st=state(pos=pos)))  # on the face is inside
    pos[axis] = bound + out
    assert_veto(run, run.step(st=state(pos=pos)), "workspace")


def test_state_checks_run_during_a_hold():
    run = Run()
    lim = run.step(stale=frozenset({"telemetry"}), stale_age_ms=30.0)
    assert lim.lifecycle == Lifecycle.HOLD and not lim.veto
    lim = run.step(
        st=state(speed=DIAGONAL * 2 * S.tcp_speed_max), stale=frozenset({"telemetry"}), stale_age_ms=32
    )
    assert_veto(run, lim, "tcp_speed")


# -- staleness --------------------------------------------------------------------------------------


@pytest.mark.parametrize("cause", ["state", "telemetry", "heartbeat"])
def test_a_stale_input_holds_up_to_hold_max_ms_then_latches_its_stale_veto(cause):
    run = Run()
    lim = run.step(stale=frozenset({cause}), stale_age_ms=S.hold_max_ms)
    assert lim.lifecycle == Lifecycle.HOLD and lim.hold_reason == cause and not lim.veto
    assert_veto(run, run.step(stale=frozenset({cause}), stale_age_ms=S.hold_max_ms + 0.1), "stale_" + cause)


def stale_state_run(window: str) -> tuple[Run, list[Limits]]:
    """A run with supervisor.stale_state from 10 ticks after RUNNING began (half a tick early, so that
    rounding never moves it), then 200 ticks with every input fresh."""
    start_s = (CFG.ft.tare_ticks + 10 - 0.5) * DT
    run = Run(load_config(overrides=[f'scenario.faults=["supervisor.stale_state@{start_s:.4f}{window}"]']))
    return run, [run.step() for _ in range(200)]


def test_the_stale_state_fault_holds_over_its_window_then_re_arms_by_itself():
    run, limits = stale_state_run(f"+{20 * DT:.4f}")  # 20 ticks
    life = [lim.lifecycle for lim in limits]
    assert life[:10] == [Lifecycle.RUNNING] * 10  # before the window
    # stale for the window's 20 ticks, then fresh: the resume_ticks-th fresh tick re-arms; then RUNNING
    end = 10 + 20 + S.resume_ticks - 1
    assert life[10:end] == [Lifecycle.HOLD] * (end - 10) and life[end] == Lifecycle.ARMED
    assert set(life[end + 1 :]) == {Lifecycle.RUNNING}
    assert {lim.hold_reason for lim in limits[10:end]} == {"state"} and not any(lim.veto for lim in limits)
    assert limits[-1].holds == 1
    _, plain = stale_state_run("+0")  # the positive control: an empty window holds nothing
    assert {lim.lifecycle for lim in plain} == {Lifecycle.RUNNING}


def test_the_stale_state_fault_latches_stale_state_once_its_age_passes_hold_max_ms():
    """Its age is the time since the window began plus heartbeat_timeout_ms (the silence it takes to be
    stale at all): past hold_max_ms at (250 - 20) ms = 115 ticks into the window."""
    run, limits = stale_state_run("")  # persists
    first = next(i for i, lim in enumerate(limits) if lim.veto)
    ticks = math.ceil((S.hold_max_ms - S.heartbeat_timeout_ms) / (1e3 * DT))
    assert first == 10 + ticks and limits[first].veto_reason == "stale_state"
    assert {lim.lifecycle for lim in limits[10:first]} == {Lifecycle.HOLD}


def test_a_silent_ft_source_latches_stale_ft_once_its_silence_passes_hold_max_ms():
    """The controller reports ft_stale after ft.timeout_ms of silence; the supervisor adds its own time."""
    run = Run()
    ticks_ok = int((S.hold_max_ms - CFG.ft.timeout_ms) / (1e3 * DT))  # silence <= hold_max_ms
    for _ in range(ticks_ok + 1):
        lim = run.step(telemetry(run.k, run.k - 1, 0.0, running=False, ft_stale=True))
        assert lim.lifecycle == Lifecycle.HOLD and lim.hold_reason == "ft" and not lim.veto
    assert_veto(run, run.step(telemetry(run.k, run.k - 1, 0.0, running=False, ft_stale=True)), "stale_ft")


def test_staleness_is_not_graded_before_running():
    sup = SupervisorCore(CFG)
    sup.arm()
    lim = sup.step(0, SupervisorInputs(None, None, None, stale=frozenset({"state"}), stale_age_ms=1e6))
    assert lim.lifecycle == Lifecycle.ARMED and not lim.veto


# -- the ARMED countdown ----------------------------------------------------------------------------


def countdown_ticks(sup: SupervisorCore, inputs) -> list[Lifecycle]:
    return [sup.step(k, inp).lifecycle for k, inp in enumerate(inputs)]


def test_armed_runs_after_exactly_tare_ticks_fresh_ticks():
    sup = SupervisorCore(CFG)
    assert sup.step(0, SupervisorInputs(None, state(), None)).lifecycle == Lifecycle.INIT  # not armed
    sup.arm()
    life = countdown_ticks(sup, [SupervisorInputs(None, state(), None)] * CFG.ft.tare_ticks)
    assert life == [Lifecycle.ARMED] * (CFG.ft.tare_ticks - 1) + [Lifecycle.RUNNING]


@pytest.mark.parametrize("pause", [
    SupervisorInputs(None, state(), None, stale=frozenset({"telemetry"}), stale_age_ms=30.0),
    SupervisorInputs(None, state(safety=SAFETY_MODE_PROTECTIVE_STOP), None),
])  # fmt: skip
def test_a_stale_input_or_a_stopped_robot_pauses_the_countdown(pause):
    sup = SupervisorCore(CFG)
    sup.arm()
    fresh = SupervisorInputs(None, state(), None)
    n = CFG.ft.tare_ticks
    life = countdown_ticks(sup, [fresh] * 20 + [pause] * 100 + [fresh] * (n - 20))
    assert life[: 20 + 100 + n - 21] == [Lifecycle.ARMED] * (20 + 100 + n - 21) and not sup.vetoed
    assert life[-1] == Lifecycle.RUNNING  # paused, not restarted: 20 + (n - 20) fresh ticks in all


# -- reset ------------------------------------------------------------------------------------------


def test_reset_is_refused_while_the_kill_is_held_and_accepted_once_released():
    run = Run()
    run.step(kill=True)
    assert run.step(kill=True, reset=True).veto_reason == "kill"
    lim = run.step(reset=True)
    assert not lim.veto and lim.lifecycle == Lifecycle.ARMED and run.sup.countdown == CFG.ft.tare_ticks - 1


@pytest.mark.parametrize(("failing", "reason"), [
    (state(speed=DIAGONAL * 2 * S.tcp_speed_max), "tcp_speed"),
    (state(force=DIAGONAL * 2 * S.contact_force_max_n), "contact_force"),
    (state(pos=(0.5, S.workspace_max[1] + 0.1, 0.5)), "workspace"),
    (state(force=(math.nan, 0.0, 0.0)), "nonfinite_state"),
])  # fmt: skip
def test_reset_is_refused_while_a_state_check_fails_and_accepted_once_clear(failing, reason):
    run = Run()
    assert_veto(run, run.step(st=failing), reason)
    stopped = state(safety=SAFETY_MODE_PROTECTIVE_STOP)  # the veto's own protective stop
    for _ in range(10):
        lim = run.step(st=failing._replace(safety_mode=SAFETY_MODE_PROTECTIVE_STOP), reset=True)
        assert lim.veto and lim.veto_reason == reason and lim.lifecycle == Lifecycle.STOPPED
    lim = run.step(st=stopped, reset=True)
    assert not lim.veto and lim.lifecycle == Lifecycle.ARMED
    # ARMED waits for the robot to release its protective stop, then counts down the tare window
    for _ in range(100):
        assert run.step(st=stopped).lifecycle == Lifecycle.ARMED
    life = [run.step(st=state()).lifecycle for _ in range(CFG.ft.tare_ticks)]
    assert life[-2:] == [Lifecycle.ARMED, Lifecycle.RUNNING]


def test_reset_is_refused_while_an_input_is_still_stale():
    run = Run()
    run.step(stale=frozenset({"state"}), stale_age_ms=S.hold_max_ms + 1)
    assert run.sup.veto_reason == "stale_state"
    assert run.step(reset=True, stale=frozenset({"state"}), stale_age_ms=S.hold_max_ms + 3).veto
    ft_silent = telemetry(run.k, run.k - 1, 0.0, running=False, ft_stale=True)
    assert run.step(ft_silent, reset=True).veto
    assert run.step(reset=True).veto  # no telemetry since: the F/T source still counts as silent
    ft_back = telemetry(run.k, run.k - 1, 0.0, running=False, ft_stale=False)
    assert not run.step(ft_back, reset=True).veto  # every input fresh again


def stale_vetoed_run() -> Run:
    run = Run()
    run.step(stale=frozenset({"state"}), stale_age_ms=S.hold_max_ms + 1)
    assert run.sup.veto_reason == "stale_state"
    return run


HOLD_TICKS = round(S.hold_max_ms * 1e-3 / DT)  # the wait of a reset that meets a stale input


def test_a_reset_that_meets_a_stale_input_is_granted_once_it_is_fresh_within_hold_max_ms():
    run = stale_vetoed_run()
    k0 = run.k
    assert run.step(reset=True, stale=frozenset({"state"}), stale_age_ms=30.0).veto  # one asked: it waits
    for _ in range(HOLD_TICKS - 2):  # a stall of the host: the state silent for most of the wait
        assert run.step(stale=frozenset({"state"}), stale_age_ms=30.0).veto
    assert run.sup.reset_refused_tick == -1
    lim = run.step()  # fresh again: granted, with no second request
    assert not lim.veto and lim.lifecycle == Lifecycle.ARMED and run.sup.reset_ticks == [run.k - 1]
    assert run.k - 1 - k0 < HOLD_TICKS


def test_a_reset_whose_input_stays_stale_longer_than_hold_max_ms_is_refused_and_not_granted_later():
    run = stale_vetoed_run()
    run.step(reset=True, stale=frozenset({"state"}), stale_age_ms=30.0)
    for _ in range(HOLD_TICKS):
        run.step(stale=frozenset({"state"}), stale_age_ms=30.0)
    assert run.sup.reset_refused == "stale_state" and run.sup.reset_refused_tick == run.k - 1
    for _ in range(10):  # fresh again, but the wait ran out: a person must ask again
        assert run.step().veto
    assert not run.step(reset=True).veto  # the positive control: asked again, granted


def test_a_reset_that_meets_a_failing_check_is_refused_at_once():
    run = Run()
    run.step(kill=True)
    run.step(kill=True, reset=True)
    assert run.sup.reset_refused == "kill" and run.sup.reset_refused_tick == run.k - 1
    assert run.step().veto  # nothing waits: the kill switch is no stall


def test_reset_after_measured_power_waits_for_the_filter_to_see_the_robot_at_rest():
    run = Run()
    for _ in range(int(10 * S.power_filter_s / DT)):  # bounded: the filter crosses 3.2 W within 10 ms
        if run.step(st=power_state(10.0)).veto:
            break
    assert run.sup.veto_reason == "measured_power"
    leaking = power_state(10.0)._replace(safety_mode=SAFETY_MODE_PROTECTIVE_STOP)
    for _ in range(int(10 * S.power_filter_s / DT)):  # the fault persists while stopped
        assert run.step(st=leaking, reset=True).veto
    at_rest = state(safety=SAFETY_MODE_PROTECTIVE_STOP)
    assert run.step(st=at_rest, reset=True).veto  # the filter still remembers the power
    while run.sup.measured_power_w > 3 * P0 + S.power_margin_w:
        run.step(st=at_rest)
    assert not run.step(st=at_rest, reset=True).veto


def test_a_reset_without_a_veto_changes_nothing():
    run = Run()
    assert_clear(run.step(reset=True))


# -- the approved p_plus ----------------------------------------------------------------------------


def test_p_plus_is_clamped_to_p_min_p_max():
    run = Run()
    lim = run.sup.step(run.k, SupervisorInputs(None, None, PPlus(0, np.array([0.0, 2 * C.p_max, 1.0]))))
    assert lim.p_plus_w.tolist() == [C.p_min, C.p_max, 1.0]  # the in-range axis passes unchanged


@pytest.mark.parametrize("how", ["silent", "stale"])
def test_a_lost_estimator_holds_p_plus_for_estimator_hold_s_then_decays_to_p_plus_initial(how):
    run = Run()
    learned = 2.0
    assert run.step(p_plus=learned).p_plus_w.tolist() == [learned] * 3
    n = int((S.estimator_hold_s + 3 * S.estimator_decay_s) / DT)
    got = []
    for _ in range(n):
        if how == "silent":
            lim = run.step(p_plus=None)
        else:  # a message that arrives but is too old counts as none
            lim = run.step(p_plus=learned + 1.0, estimator_stale=True)
        assert_clear(lim)
        got.append(lim.p_plus_w[1])
    silent_s = DT * np.arange(1, n + 1)
    decay = np.exp(-np.clip(silent_s - S.estimator_hold_s, 0.0, None) / S.estimator_decay_s)
    expected = P0 + decay * (learned - P0)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    held = silent_s <= S.estimator_hold_s - DT / 2
    assert np.all(np.asarray(got)[held] == learned) and np.count_nonzero(held) == 249  # 0.5 s at 500 Hz
    assert got[-1] < P0 + 0.06 * (learned - P0)  # three time constants: within 5 % of p_plus_initial
    assert run.sup.estimator_fallback()
    lim = run.step(p_plus=1.5)  # the estimator is back: its value at once
    assert lim.p_plus_w.tolist() == [1.5] * 3 and not run.sup.estimator_fallback()


# -- content age -------------------------------------------------------------------------------------


def test_limits_cite_the_older_of_the_newest_state_and_telemetry_they_judged():
    sup = SupervisorCore(CFG)
    assert sup.step(0, SupervisorInputs(None, None, None)).basis_seq == -1  # nothing judged yet
    st = lambda seq: state()._replace(seq=seq)  # noqa: E731
    assert sup.step(1, SupervisorInputs(None, st(7), None)).basis_seq == -1  # no telemetry yet
    assert sup.step(2, SupervisorInputs(telemetry(6, -1, 0.0), st(8), None)).basis_seq == 6
    assert sup.step(3, SupervisorInputs(telemetry(8, -1, 0.0), None, None)).basis_seq == 8
    assert sup.step(4, SupervisorInputs(telemetry(9, -1, 0.0), None, None)).basis_seq == 8  # state 8


def test_an_answer_about_an_old_tick_is_as_old_as_that_tick_however_fresh_it_arrives():
    """A controller that falls behind sends telemetry on time about old states: its age is the age of
    the state it answers here (docs/architecture.md, "Content age")."""
    states, now = Mailbox(), 100.0
    for k in range(300):  # state(k) arrived here at 100 - (299 - k) * 2 ms
        states.put(k, Arrival(state()._replace(seq=k), now - (299 - k) * DT, "robot"))
    tel = lambda seq, t=now: Arrival(telemetry(seq, -1, 0.0), t, "controller")  # noqa: E731
    assert content_age(tel(299), states, now, DT) == pytest.approx(0.0)  # the control: about the newest
    assert content_age(tel(289), states, now, DT) == pytest.approx(0.020)  # 10 ticks behind: 20 ms
    assert content_age(tel(299, now - 0.030), states, now, DT) == pytest.approx(0.030)  # silent 30 ms
    assert content_age(tel(10), states, now, DT) == pytest.approx(0.578)  # no longer kept: by seq
    assert content_age(None, states, now, DT) == math.inf
    # p_plus(k) answers telemetry(k), so it is dated the same way: an estimator working off a backlog
    pp = lambda seq: Arrival(PPlus(seq, np.zeros(3)), now, "estimator")  # noqa: E731
    assert content_age(pp(298), states, now, DT) == pytest.approx(0.002)
    assert content_age(pp(200), states, now, DT) == pytest.approx(0.198)
