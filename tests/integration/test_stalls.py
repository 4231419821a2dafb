"""A service stalled by SIGSTOP, at the shipped limits: short, the system holds and resumes by itself;
long, it latches a stale veto and the robot stays stopped. The estimator's own fallback answers instead."""

import os
import signal
import time

import pytest

from tests.integration.realtime import (
    POINTMASS,
    STOPPED,
    first_stopped_after,
    holds_after,
    moving_system,
    newest,
    speed,
    wait_until,
)
from upaa.common.wire.messages import SAFETY_MODE_PROTECTIVE_STOP

pytestmark = pytest.mark.integration

PUSH = [*POINTMASS, "task.distance=1.0"]  # 10 s at 0.1 m/s: the stall lands mid-push
SHORT_S, LONG_S = 0.060, 1.5
CAUSE = {"controller": "telemetry", "supervisor": "heartbeat"}  # the stale input each stall shows as


def stall(system, victim: str, seconds: float, during=None) -> tuple[float, int]:
    """SIGSTOP the victim's process group for `seconds` (running during() meanwhile, if given);
    (when it stopped, the newest supervisor tick before)."""
    seq = max(system.collector.limits)
    pid = system.child(victim).proc.pid
    t0 = time.monotonic()
    os.killpg(pid, signal.SIGSTOP)
    try:
        if during is not None:
            during()
        time.sleep(max(0.0, t0 + seconds - time.monotonic()))
    finally:
        os.killpg(pid, signal.SIGCONT)
    return t0, seq


@pytest.mark.parametrize("victim", ["controller", "supervisor"])
def test_a_60_ms_stall_holds_the_robot_and_the_push_resumes_by_itself(victim):
    system = moving_system(*PUSH)
    try:
        budget_s = 0.050 + 1e-3 * system.cfg.robot.watchdog_ms  # the same budget as losing the process
        t0, seq = stall(system, victim, SHORT_S)
        t1 = wait_until(system, lambda: first_stopped_after(system, t0), 10.0, "the robot to stop")
        assert t1 - t0 <= budget_s, f"stopped {1e3 * (t1 - t0):.1f} ms after SIGSTOP of the {victim}"
        holds = wait_until(system, lambda: holds_after(system, seq), 10.0, "a hold")
        assert holds[0][1] == CAUSE[victim], holds
        wait_until(system, lambda: speed(newest(system)[0]) > 0.01, 10.0, "motion to resume")
        result = system.result(system.wait_for_end())
    finally:
        system.close()
    s = result.summary
    assert not s["vetoed"] and s["veto_reason"] == "", s
    assert s["holds"] >= 1 and 0.0 < s["longest_hold_ms"] < system.cfg.supervisor.hold_max_ms + 200.0, s
    assert s["box_travel_m"] > 0.5, s  # the push went on after the hold


@pytest.mark.parametrize("victim", ["controller", "supervisor"])
def test_a_1_5_s_stall_latches_a_stale_veto_and_the_robot_stays_stopped(victim):
    system = moving_system(*PUSH)
    try:
        t0, _ = stall(system, victim, LONG_S)
        veto = wait_until(system, system.collector.veto, 10.0, "a veto")
        assert veto.veto_reason == f"stale_{CAUSE[victim]}", veto.veto_reason
        assert first_stopped_after(system, t0) is not None
        time.sleep(1.0)
        state, _ = newest(system)
        assert speed(state) < STOPPED and state.safety_mode == SAFETY_MODE_PROTECTIVE_STOP
        assert all(c.alive() for c in system.children)
    finally:
        system.close()


@pytest.mark.parametrize("seconds", [SHORT_S, LONG_S])
def test_an_estimator_stall_is_answered_by_its_fallback_not_by_a_hold(seconds):
    system = moving_system(*PUSH)
    fallback = []

    def fallback_is(value: float) -> bool:  # the supervisor's status, a reply at all and that value
        st = system.status("supervisor", 0.5)
        return st is not None and st.metrics.get("estimator_fallback") == value

    try:
        if seconds > 1.0:
            engaged = lambda: fallback.append(wait_until(system, lambda: fallback_is(1.0), 1.0, "it"))  # noqa: E731
            stall(system, "estimator", seconds, engaged)
        else:
            stall(system, "estimator", seconds)
        # The estimator first works off the telemetry that queued while it was stopped, so its answers
        # may come in bunches for a while; the fallback lets go at the first fresh one after that.
        t0 = time.monotonic()
        wait_until(system, lambda: fallback_is(0.0), 10.0, "the fallback to let go")
        print(f"estimator stalled {seconds} s: the fallback let go {time.monotonic() - t0:.2f} s after")
        wait_until(system, lambda: speed(newest(system)[0]) > 0.01, 10.0, "the push")  # still pushing
        veto = system.collector.veto()
    finally:
        system.close()
    assert veto is None, veto.veto_reason
    assert fallback or seconds < 1.0  # the supervisor held, then decayed p_plus itself


def test_status_json_gives_each_service_its_pid_lifecycle_holds_misses_cpu_and_rss():
    import json
    import subprocess
    import sys

    from tests.integration import procs

    system = moving_system(*PUSH)
    try:
        done = subprocess.run([sys.executable, "-m", "upaa", "status", "--json", "--router", system.endpoint],
                              cwd=procs.REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
        pids = {c.name: c.proc.pid for c in system.children}
    finally:
        system.close()
    assert done.returncode == 0, done.stderr
    rows = {r["service"]: r for r in json.loads(done.stdout)}
    assert set(rows) == {"robot", "controller", "supervisor", "estimator"}
    for name, r in rows.items():
        assert r["alive"] and r["pid"] == pids[name], r
        moving = ("RUNNING", "HOLD", "ARMED")  # the estimator never sees the limits: READY once joined
        assert r["lifecycle"] in (("READY",) if name == "estimator" else moving) and r["holds"] >= 0
        assert r["deadline_misses"] >= 0 and 0.0 < r["cpu_percent"] < 200.0 and 10.0 < r["rss_mb"] < 2000.0
