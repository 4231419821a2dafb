"""`upaa run robot-ur`, over ur_rtde 1.6.5's control and receive interfaces, pushes with `robot --as-ur`.

The simulated UR serves ur_rtde's fixed ports (30004, 29999, 30003): these tests hold ur_ports_lock.
robot-ur runs in realtime only (a real robot does not wait for lockstep). Its push is compared with
the same push through the Zenoh stand-in in lockstep: that one is deterministic (it equals the
in-process run, test_system.py), where a realtime one on a loaded host varies by its HOLDs.

The shipped ur_rtde watchdog trips when the host stalls robot-ur for longer (a UR would stop too).
Each test retries, at most RETRIES times (the push PUSH_RETRIES), only when that named fail-safe
event, the simulated UR's "program stopped (watchdog ...)", came before the test meant it to. The kill
test also retries when the arm was already at rest at robot-ur's SIGKILL after a HOLD or after one of
robot-ur's own stops (on late or stale limits, or its watchdog's; both below): its "motion again" is
read from the collector, which lags a loaded host by up to a second, and a ramp from rest proves
nothing.

A realtime push may hold (a stale input stopped the arm; the run re-armed by itself), and a hold
re-anchors x_d at the measured pose, so the box then travels less: 0.025-0.10 m against 0.130 m
after 1-5 holds. A push that held is retried, the second named event, at most PUSH_RETRIES times, as
is one in which robot-ur stopped the arm itself, with no HOLD, on limits that came too late (the
third; its status counts the ticks). One push here with no HOLD but 9 % of its deadlines missed was
14 % off in its median |eps|. robot-ur, asked after the run, had ignored 207 commands (48-54 in a
clean push, almost all of them while arming). That count took in the time after the run, and late
limits were not counted yet, so such a stop is the likely cause there, not a shown one.
The last attempt is compared as it is: the lockstep reference replays its holds with the
supervisor.stale_state fault, one window per hold, at the times of the UR's clock they judged
(docs/faults.md). That replay is close, not exact (two CI runs: 0.101 and 0.103 m against their
replays' 0.049 m, each with 2 holds replayed), which is why a held push is retried first; a last
attempt that held is bracketed, between its replay and the push with no hold, each to 0.03 m.
Every other failure fails.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration import procs
from tests.integration.realtime import (
    cfg,
    faults_set,
    first_stopped_after,
    hold_spans,
    newest,
    replayed_holds,
    speed,
    wait_until,
)
from tests.integration.ur_ports_lock import STOPPED_LINE, ur_ports
from upaa.common.config import Config, dump_toml
from upaa.services.runs.distributed import System, run_distributed
from upaa.services.shell import client as tools

pytestmark = pytest.mark.integration
pytest.importorskip("rtde_control")

UR = ['robot.env="ur"', 'robot.ur_host="127.0.0.1"']
SHORT = ["task.distance=0.3"]  # 3 s of push at 0.1 m/s: the full 1.57 m takes 16 s per system here
LONG = ["task.back_and_forth=true", "task.duration_s=60"]  # under way while the kill and reset happen
BOX_LINE = re.compile(r"box at t=([\d.]+) s: travel (-?[\d.]+) m")
RETRIES = 2
PUSH_RETRIES = 3
MIN_TRAVEL_M = 0.04  # the reference moves the box at least this far (0.130 m with no hold)


@contextlib.contextmanager
def simulated_ur(c: Config, tmp_path: Path) -> Iterator[procs.Child]:
    """A fresh simulated UR on the scenario of c (robot.env "mujoco" for it, "ur" for the services)."""
    config = tmp_path / "ur.toml"
    config.write_text(dump_toml(c))
    child = procs.start_module("upaa", "run", "robot", "--as-ur", "--config", str(config),
                               "--set", 'robot.env="mujoco"')  # fmt: skip
    try:
        child.wait_for_line(r"simulated UR on 127\.0\.0\.1", timeout_s=120)
        yield child
    finally:
        child.stop()


def box_travel_at(child: procs.Child, t: float) -> float:
    """The box travel at the run's last tick, from the simulated UR's log (every 50 ms; the push moves
    the box 5 mm in that time at most, and after the run's end the arm keeps a slow push up)."""
    found = map(BOX_LINE.search, child.output().splitlines())
    logged = [(float(m.group(1)), float(m.group(2))) for m in found if m]
    return min(logged, key=lambda tx: abs(tx[0] - t))[1]


def watchdog_stops(child: procs.Child) -> list[re.Match[str]]:
    return [m for line in child.output().splitlines() if (m := re.search(STOPPED_LINE, line)) and
            "watchdog" in m.group(2)]  # fmt: skip


# robot-ur's status counters of its own controlled stops: ticks it did not move on limits that arrived
# too late or judged too old a tick, and its watchdog's stops (no command for robot.watchdog_ms)
LIMIT_STOPS = ("robot_late_limits", "robot_stale_limits")
OWN_STOPS = (*LIMIT_STOPS, "robot_watchdog_stops")


def push_retry_cause(child: procs.Child, held: list[str], status: dict | None) -> str:
    """The named fail-safe event that made a push unlike its lockstep reference, "" if none: the
    simulated UR's watchdog stop, a HOLD, or robot-ur's own controlled stop on limits that arrived
    too late or judged too old a tick (its status' robot_late_limits and robot_stale_limits: ticks
    it did not move, with no HOLD in the limits), which no lockstep run replays."""
    if watchdog_stops(child):
        return "a watchdog stop"
    if held:
        return f"{len(held)} HOLDs"
    stopped = sum(status.get(k, 0.0) for k in LIMIT_STOPS) if status else 0
    return f"robot-ur's stop on late or stale limits for {stopped:.0f} ticks" if stopped else ""


def robot_status(system: System) -> dict | None:
    """robot-ur's status metrics (its counters): a query, from the collector's session and then from a
    fresh client's (the collector's sometimes gets no reply, as System.status says), up to 3 times."""
    for _ in range(3):
        if (status := system.status("robot", 3.0)) is not None:
            return status.metrics
        rows = tools.status(system.endpoint, system.cfg.robot.id, timeout_s=3.0)
        row = next((r for r in rows if r.service == "robot" and r.status is not None), None)
        if row is not None:
            return row.status["metrics"]
    return None


class ArmAtRest(AssertionError):
    """The arm was already at rest at robot-ur's SIGKILL, stopped by the named fail-safe event it says."""


def own_stops(system: System) -> dict[str, float]:
    """robot-ur's OWN_STOPS counters so far."""
    status = robot_status(system)
    assert status is not None, "robot-ur gave no status"
    return {name: status.get(name, 0.0) for name in OWN_STOPS}


def test_the_push_through_ur_rtde_matches_the_zenoh_stand_in_with_the_same_holds(tmp_path: Path) -> None:
    c = cfg(*UR, *SHORT)
    with ur_ports():
        for attempt in range(1 + PUSH_RETRIES):
            with simulated_ur(c, tmp_path) as child:
                with System(c, "realtime", robot_service="robot-ur") as system:
                    end = system.wait_for_end()
                    status = robot_status(system)  # its counters at the end, before the shutdown's holds
                    ur = system.result(end).summary
                    t_end = system.collector.state[end].timestamp  # the simulated UR's clock
                    held = replayed_holds(system, end, physics_clock=True)
                child.stop()
            why = push_retry_cause(child, held, status)
            if not why or attempt == PUSH_RETRIES:
                break
            print(f"\npush: retry {attempt + 1} of {PUSH_RETRIES} after {why} (the host stalled robot-ur)")
    zenoh = run_distributed(cfg('robot.env="mujoco"', *SHORT, faults_set(held)), "lockstep").summary
    assert not watchdog_stops(child), child.output()[-3000:]
    assert status is not None, child.output()[-3000:]
    travel = box_travel_at(child, t_end)
    print(
        f"\nur_rtde: box travel {travel:.4f} m, median |eps| {ur['median_abs_eps']:.4f} m, holds "
        f"{ur['holds']} {held}, deadline misses {ur['deadline_miss_ratio']:.3f}, attempts {attempt + 1}; "
        f"robot-ur {status}\nZenoh: box travel {zenoh['box_travel_m']:.4f} m, median |eps| "
        f"{zenoh['median_abs_eps']:.4f} m"
    )
    assert not ur["vetoed"], ur["veto_reason"]  # a hold may come, a latched veto never
    assert not zenoh["vetoed"] and zenoh["holds"] == len(held), zenoh  # each hold replayed as one
    assert zenoh["box_travel_m"] >= MIN_TRAVEL_M, held  # the positive control: the reference moves the box
    # In realtime, commands land a tick late or early by the host's load, and the ur_rtde path has one
    # more hop (RTDE registers, one 2 ms controller cycle); test_system.py holds a realtime Zenoh push to
    # 0.03 m of lockstep, and so is this one. Measured here: 1-2 mm with no hold; 1-8 mm with 1-3
    # replayed holds (their windows by the UR's clock, whole ticks); the box log's 50 ms adds 5 mm at most.
    if not held:
        assert travel == pytest.approx(zenoh["box_travel_m"], abs=0.03)
    else:  # every attempt held: the replay is close, not exact (module docstring), so the travel is
        # bracketed. A hold re-anchors x_d and only takes travel away: at most the push without a hold's.
        # From below, the replay: two CI runs with 2 replayed holds gave 0.101 and 0.103 m against their
        # 0.049 m: measured, not derived, hence a bound with the same 0.03 m as above.
        low = zenoh["box_travel_m"]
        clean = run_distributed(cfg('robot.env="mujoco"', *SHORT), "lockstep").summary["box_travel_m"]
        print(f"every attempt held: box travel {travel:.4f} m, bracket [{low:.4f}, {clean:.4f}] m")
        assert low - 0.03 <= travel <= clean + 0.03, (travel, low, clean)
    # |eps| (eq. (5), m/s) follows the measured speed and wrench, which a command a cycle late changes
    # by a few percent at most: the medians agree to 10 % (measured here: 0.1 % with no hold, 0.2-2.3 %
    # with 1-3 replayed holds).
    assert ur["median_abs_eps"] == pytest.approx(zenoh["median_abs_eps"], rel=0.1)
    assert status["robot_control_errors"] == 0 and status["robot_ur_stops"] == 0


def test_kill_reset_and_a_killed_robot_ur_through_ur_rtde(tmp_path: Path) -> None:
    c = cfg(*UR, *LONG)
    with ur_ports():
        for attempt in range(1 + RETRIES):
            with simulated_ur(c, tmp_path) as sim, System(c, "realtime", robot_service="robot-ur") as system:
                try:
                    figures = kill_reset_sigkill(system, sim, c)
                    break
                except ArmAtRest as stopped:
                    why = str(stopped)
                except AssertionError:
                    if not watchdog_stops(sim):
                        raise
                    why = "a watchdog stop before the SIGKILL"
                if attempt == RETRIES:
                    raise AssertionError(f"every attempt failed, the last after {why}")
                print(f"\nkill: retry {attempt + 1} of {RETRIES} after {why} (the host stalled robot-ur)")
    kill_ms, resumed_s, write_gap_s, counted_s, (rest_ms, lead, ramp_ms), line = figures
    print(
        f"\nkill -> stopped {kill_ms:.1f} ms; reset resumed {resumed_s:.2f} s after the stop; SIGKILL -> "
        f"program stop {1e3 * write_gap_s:.1f} ms after the last write, the command ramped from "
        f"{lead:.4f} rad/s to zero in {ramp_ms:.1f} ms, arm at rest {rest_ms:.1f} ms later ({line})"
    )
    assert kill_ms <= 100.0, f"stopped {kill_ms:.1f} ms after the kill"  # test_system.py's budget
    assert resumed_s >= c.robot.unlock_delay_s - 0.1  # refused for 5 s (less the stop's own time)
    period = 1.0 / c.robot.ur_watchdog_hz
    assert period < counted_s <= period + c.robot.dt_s + 1e-6, line  # 1/f plus a tick
    # then the core's ramp at robot.protective_stop_decel, to within the tick it ends in ...
    assert lead > 0.0 and abs(ramp_ms - 1e3 * lead / c.robot.protective_stop_decel) <= 1e3 * c.robot.dt_s
    # ... and the joint servo's settling below 1e-3 rad/s after it (< 80 ms: test_mujoco_plant.py)
    assert rest_ms <= ramp_ms + 80.0 + 1e3 * c.robot.dt_s, (rest_ms, ramp_ms)


def kill_reset_sigkill(system: System, child: procs.Child, c: Config) -> tuple:
    """upaa kill, a reset, then SIGKILL of robot-ur; the figures, or AssertionError."""
    wait_until(system, lambda: system.collector.state and speed(newest(system)[0]) > 0.03, 60.0, "motion")
    # upaa kill: the adapter's latched protective stop, speedStop at the fixed deceleration
    t0 = tools.kill(system.endpoint, c.robot.id, reason="test").message["t_monotonic"]
    t1 = wait_until(
        system, lambda: first_stopped_after(system, t0, latched=True), 10.0, "the stop after the kill"
    )
    assert newest(system)[0].safety_mode == 3  # PROTECTIVE_STOP, latched
    tools.reset(system.endpoint, c.robot.id)
    t_resumed = wait_until(system, lambda: speed(newest(system)[0]) > 0.01 and time.monotonic(), 20.0,
                           "motion after the reset")  # fmt: skip
    k_resumed, stops_resumed = max(system.collector.state), own_stops(system)
    wait_until(system, lambda: speed(newest(system)[0]) > 0.03, 20.0, "motion again")
    stops_killed = own_stops(system)  # the collector lags a loaded host: the arm may have stopped since
    assert not watchdog_stops(child), watchdog_stops(child)[0].group(0)  # none before the SIGKILL
    os.killpg(system.child("robot").proc.pid, signal.SIGKILL)
    m = child.wait_for_line(STOPPED_LINE, 10.0)
    assert "watchdog" in m.group(2), m.group(0)
    counted_s = float(m.group(1)) - float(m.group(3))  # the controller's clock, late cycles aside
    write_gap_s = float(m.group(1)) - float(m.group(4))
    rest = child.wait_for_line(rf"arm at rest at t=[\d.]+ s, ([\d.]+) ms after the program stop at "
                               rf"t={re.escape(m.group(1))} s \(the command ramped from ([\d.]+) rad/s to "
                               rf"zero in ([\d.]+) ms\)", 10.0)  # fmt: skip
    stop = tuple(float(rest.group(i)) for i in (1, 2, 3))  # rest_ms, lead [rad/s], ramp_ms
    if stop[1] == 0.0:  # the arm was at rest at the SIGKILL: no ramp to judge, if a stall stopped it
        grown = {name: n - stops_resumed[name] for name, n in stops_killed.items() if n > stops_resumed[name]}
        raise_if_stalled(system, k_resumed, grown)
    return 1e3 * (t1 - t0), t_resumed - t1, write_gap_s, counted_s, stop, m.group(0)


def raise_if_stalled(system: System, k_resumed: int, own_stopped: dict[str, float]) -> None:
    """ArmAtRest if a HOLD or one of robot-ur's own stops (own_stops, by how much each counter grew) came
    after the reset's motion (robot tick k_resumed), before the SIGKILL. The limits may come in up to a
    second late. A HOLD before the SIGKILL judged a state robot-ur sent before its last one; the
    SIGKILL's own HOLD (on the stale state) judges the last one."""
    time.sleep(2.0)
    k_last = max(system.collector.state)
    held = [h for h in hold_spans(system.collector) if h.last_basis >= k_resumed and h.first_basis < k_last]
    if held:
        raise ArmAtRest(f"{len(held)} HOLDs {held} after the reset (state {k_resumed}, last state {k_last})")
    if own_stopped:
        raise ArmAtRest(f"robot-ur's own stops after the reset: {own_stopped}")
