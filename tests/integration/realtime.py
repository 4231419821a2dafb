"""Helpers for the realtime system tests: a system under way, waiting on it, and when the robot stopped.

Realtime tests run the shipped limits. A stall of the host may bring a HOLD (the robot stops and the
run re-arms by itself) or a latched stale_* veto, which reruns the test (STALE_LATCH below).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from upaa.common.config import load_config
from upaa.common.wire.messages import SAFETY_MODE_PROTECTIVE_STOP, Lifecycle, RobotState
from upaa.services.runs.distributed import RunCollector, System

POINTMASS = ['robot.env="pointmass"']
# Under way for 2 minutes inside the shipped workspace and tank: the 1.57 m push, then back and forth
# (60 s of it leaves 6.6 J of the 25 J tank in process; the box is pushed once, the way back is free)
LONG = [*POINTMASS, "task.back_and_forth=true", "task.duration_s=120"]
STOPPED = 1e-3  # [m/s]: "stopped" is a TCP speed below 1 mm/s

# The one failure an integration test is run again for: a latched stale_* veto named in it. That is the
# supervisor's fail-safe answer to inputs older than its limits, or to the 11th HOLD in a minute, and on
# a VM whose host takes its vCPUs away for tens of ms (steal time) a realtime run meets it with nothing
# wrong in the code under test (docs/performance.md, "Stalls of the host"). At most STALE_RERUNS times
# per test (conftest.py); pytest counts the reruns in its last line and names each one (-rR). Every
# other failure fails at once, and the limits stay the shipped ones.
STALE_LATCH = r"\bstale_(state|telemetry|heartbeat|ft)\b"
STALE_RERUNS = 2


def cfg(*sets, controller="upaa"):
    return load_config(overrides=list(sets), controller=controller)


def speed(state: RobotState) -> float:
    return float(np.linalg.norm(state.actual_TCP_speed[:3]))


def wait_until(system, predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        system.check_alive()
        time.sleep(0.002)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; the supervisor: {story(system)}")


def newest(system: System) -> tuple[RobotState, float]:
    k = max(system.collector.state)
    return system.collector.state[k], system.collector.state_t[k]


def first_stopped_after(system: System, t0: float, latched: bool = False):
    """An upper bound on the robot's own time of the first state it produced after t0 with a TCP
    speed below 1 mm/s; latched: one that also reports the latched protective stop (safety_mode 3).

    A kill or a veto is judged by its latched stop: a HOLD (the named fail-safe event of a stalled
    host) may have stopped the arm already, before the veto reached the robot.

    The realtime stand-in stamps state.timestamp with its measured time since its start, at each
    tick. Every state arrives after it was made, so its start is at most min(arrival - timestamp),
    and start + timestamp bounds the tick's time from above, to within the fastest delivery. The
    figure leaves out how long the stopped state took to reach this process (up to seconds on a
    loaded CI machine).
    """
    states, arrivals = dict(system.collector.state), dict(system.collector.state_t)
    start = min(arrivals[k] - states[k].timestamp for k in arrivals if k in states)
    for k in sorted(states):
        t = start + states[k].timestamp
        if (
            t > t0
            and speed(states[k]) < STOPPED
            and (not latched or states[k].safety_mode == SAFETY_MODE_PROTECTIVE_STOP)
        ):
            return t
    return None


def moving_system(*sets: str, mode: str = "realtime") -> System:
    """A started system whose push is under way; the caller closes it (it closes itself on failure)."""
    system = System(cfg(*(sets or LONG)), mode).__enter__()
    try:
        wait_until(system, lambda: pushing(system), 60.0, "the push")
    except BaseException:
        system.close()
        raise
    return system


def pushing(system: System) -> bool:
    veto = system.collector.veto()
    assert veto is None, f"a veto latched before the push was under way: {story(system)}"
    return bool(system.collector.state) and speed(newest(system)[0]) > 0.03


class HoldSpan(NamedTuple):
    """One HOLD in the limits: its first supervisor tick and cause, and the robot ticks it judged."""

    tick: int
    cause: str
    first_basis: int
    last_basis: int


def hold_spans(collector: RunCollector) -> list[HoldSpan]:
    """Every HOLD in the collected limits, in order."""
    limits, spans, previous = collector.limits.copy(), [], None
    for k in sorted(limits):
        lim = limits[k]
        if lim.lifecycle == Lifecycle.HOLD:
            if previous is None or previous.lifecycle != Lifecycle.HOLD:
                spans.append(HoldSpan(k, lim.hold_reason, lim.basis_seq, lim.basis_seq))
            spans[-1] = spans[-1]._replace(last_basis=lim.basis_seq)
        previous = lim
    return spans


def first_running(collector: RunCollector) -> int:
    """The first tick the controller ran (its telemetry said running), -1 if none: for failure messages."""
    return min((k for k, (t, _raw) in collector.telemetry.copy().items() if t.running), default=-1)


def lost_progress_m(collector: RunCollector, end: int) -> float:
    """How far x_d's restarts moved the one-way push back along its axis up to tick end [m].

    A HOLD re-anchors x_d at the measured pose (as does a re-anchor when the arm did not follow:
    services/controller/core.py), so the push's x_d path gets shorter by the lead it had, and the box,
    which stops with the arm, moves that much less: after a restart the arm must build the same lead
    again before it pushes. The shift is read from the telemetry: origin(k) = x_d(k) - speed *
    min(tau, leg) along the axis, tau the task clock tick k used (the one after the tick before)."""
    task = collector.cfg.task
    assert not task.back_and_forth, "x_d's origin is read here for a one-way push only"
    tel = {k: t for k, (t, _raw) in collector.telemetry.copy().items() if k <= end}
    running = [k for k in sorted(tel) if tel[k].running]

    def origin(k: int) -> float:
        before = [j for j in tel if j < k]
        tau = tel[max(before)].tau_s if before else 0.0  # a lost sample moves this by a tick, 0.2 mm
        return float(tel[k].x_d[task.axis]) - task.speed * min(tau, task.distance / task.speed)

    return origin(running[0]) - origin(running[-1]) if running else 0.0


def holds_after(system: System, seq: int) -> list[tuple[int, str]]:
    """(first supervisor tick, cause) of every HOLD in the limits after supervisor tick seq."""
    return [(h.tick, h.cause) for h in hold_spans(system.collector) if h.tick > seq]


def replayed_holds(system: System, end: int, physics_clock: bool = False) -> list[str]:
    """supervisor.stale_state windows that replay the run's holds before robot tick end: each from the
    robot tick its first HOLD judged (basis_seq), as long as the hold less the fresh ticks it took to
    re-arm (the resume_ticks-th fresh tick re-arms; at least one tick stale). Half a tick early, so
    that float rounding of the window's bounds never moves a tick.

    The times are robot ticks x dt, the stand-in's physics clock; physics_clock: the states' own
    timestamps since state(0) instead (a UR's clock, which runs on while robot-ur's ticks fall behind)."""
    dt, resume = system.cfg.robot.dt_s, system.cfg.supervisor.resume_ticks
    states = system.collector.state
    k0 = min(states) if physics_clock else 0  # state(0), unless the collector joined after it
    t0 = states[k0].timestamp - k0 * dt if physics_clock else 0.0
    at = (lambda k: states[k].timestamp - t0) if physics_clock else (lambda k: k * dt)  # noqa: E731
    return [f"supervisor.stale_state@{at(h.first_basis) - 0.5 * dt:.4f}"
            f"+{max(dt, at(h.last_basis) - at(h.first_basis) + (2 - resume) * dt):.4f}"
            for h in hold_spans(system.collector) if h.first_basis < end]  # fmt: skip


def faults_set(specs: list[str]) -> str:
    """The --set override that configures these faults."""
    return "scenario.faults=[" + ", ".join(f'"{spec}"' for spec in specs) + "]"


def story(system: System) -> str:
    """The supervisor's lifecycle changes, for an assertion message: "tick LIFECYCLE[:reason]" each."""
    limits, out, previous = system.collector.limits.copy(), [], None
    for k in sorted(limits):
        lim = limits[k]
        now = (Lifecycle(lim.lifecycle).name, lim.hold_reason or lim.veto_reason)
        if now != previous:
            out.append(f"{k} {now[0]}" + (f":{now[1]}" if now[1] else ""))
        previous = now
    return ", ".join(out[-12:])
