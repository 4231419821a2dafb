"""The distributed system with a real router and processes: equivalence, kill switch, crashes, garbage."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from tests.integration import procs
from tests.integration.realtime import (
    POINTMASS,
    STOPPED,
    cfg,
    faults_set,
    first_stopped_after,
    moving_system,
    newest,
    replayed_holds,
    speed,
    wait_until,
)
from upaa.common.wire import codec
from upaa.common.wire.messages import Limits, RobotState, SpeedJ
from upaa.services.runs.distributed import System, run_distributed
from upaa.services.runs.inprocess import first_divergence, run_inprocess
from upaa.services.shell import client as tools

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("env", ["pointmass", "mujoco"])
def test_lockstep_run_equals_the_inprocess_run(env):
    c = cfg(f'robot.env="{env}"', "task.distance=0.2")
    local, remote = run_inprocess(c, record_digests=True), run_distributed(c, "lockstep")
    assert first_divergence(local.digests, remote.digests) is None
    assert remote.summary["ticks"] == local.summary["ticks"] and remote.summary["unrecorded_ticks"] == 0
    for key, value in local.summary.items():  # telemetry_sha256 included: in-process runs record it here
        if isinstance(value, float):
            assert remote.summary[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert remote.summary[key] == value, key


def test_realtime_run_completes_and_reports_its_deadline_misses():
    sets = (*POINTMASS, "task.distance=0.3")
    with System(cfg(*sets), "realtime") as system:
        end = system.wait_for_end()
        s = system.result(end).summary
        held = replayed_holds(system, end)
    assert not s["vetoed"] and s["veto_reason"] == "", s  # holds are allowed; a latched veto never
    # A hold re-anchors x_d, which shortens the push: the in-process reference has the same holds
    # (supervisor.stale_state, docs/faults.md). Late commands are applied late, so the realtime push
    # differs a little from it.
    local = run_inprocess(cfg(*sets, faults_set(held))).summary
    assert local["holds"] == len(held) and not local["vetoed"], (held, local)
    travel = (s["box_travel_m"], local["box_travel_m"])
    print(f"box travel realtime {travel[0]:.4f} m, in process {travel[1]:.4f} m; holds {held}")
    assert s["box_travel_m"] == pytest.approx(local["box_travel_m"], abs=0.03), held
    assert 0.0 <= s["deadline_miss_ratio"] <= 1.0 and s["startup_missed_ticks"] >= 0
    assert s["holds"] >= 0 and s["hold_time_s"] >= 0.0 and s["longest_hold_ms"] >= 0.0
    assert set(s["cpu_percent"]) == {"router", "robot", "controller", "supervisor", "estimator", "recorder"}
    busy = {n: v for n, v in s["cpu_percent"].items() if n != "router"}  # the router only brokers: ~0 %
    assert all(v > 0.0 for v in busy.values()) and s["cpu_percent"]["router"] >= 0.0, s["cpu_percent"]
    assert 0.0 < s["e2e_latency_us"]["p50"] <= s["e2e_latency_us"]["p99"] <= s["e2e_latency_us"]["max"]


def test_kill_stops_the_robot_within_100_ms_and_reset_resumes_only_when_clear():
    system = moving_system()
    try:
        sent = tools.kill(system.endpoint, system.cfg.robot.id, reason="test")
        t0 = sent.message["t_monotonic"]
        t1 = wait_until(
            system, lambda: first_stopped_after(system, t0, latched=True), 10.0, "the robot to stop"
        )
        assert t1 - t0 <= 0.100, f"stopped {1e3 * (t1 - t0):.1f} ms after the kill"
        held, _ = newest(system)
        time.sleep(0.5)
        now, _ = newest(system)
        assert speed(now) < STOPPED
        assert np.linalg.norm(now.actual_TCP_pose[:3] - held.actual_TCP_pose[:3]) < 1e-3
        assert now.safety_mode == 3  # PROTECTIVE_STOP, latched
        tools.reset(system.endpoint, system.cfg.robot.id)
        # the protective stop may not be unlocked for 5 s: no motion before then
        time.sleep(max(0.0, 4.5 - (time.monotonic() - t1)))
        assert speed(newest(system)[0]) < STOPPED
        wait_until(system, lambda: speed(newest(system)[0]) > 0.01, 10.0, "motion to resume after reset")
    finally:
        system.close()


@pytest.mark.parametrize(("victim", "limit_ms"), [("controller", "watchdog"), ("supervisor", "heartbeat")])
def test_losing_a_process_stops_the_robot(victim, limit_ms):
    system = moving_system()
    try:
        budget_s = 0.050 + 1e-3 * (system.cfg.robot.watchdog_ms if limit_ms == "watchdog"
                                   else system.cfg.supervisor.heartbeat_timeout_ms)  # fmt: skip
        t0 = time.monotonic()
        os.killpg(system.child(victim).proc.pid, signal.SIGKILL)
        t1 = wait_until(
            system_without(system, victim), lambda: first_stopped_after(system, t0), 10.0, "a stop"
        )
        assert t1 - t0 <= budget_s, f"stopped {1e3 * (t1 - t0):.1f} ms after SIGKILL of the {victim}"
        time.sleep(0.5)
        for child in system.children:
            assert child.alive() or child.name == victim, f"{child.name} died too"
    finally:
        system.close()


def test_losing_the_estimator_engages_the_fallback_within_100_ms():
    lim = estimator_killed()
    assert not lim.veto, lim.veto_reason
    assert np.all(lim.p_plus_w <= cfg().controller.p_max)


def estimator_killed() -> Limits:
    """SIGKILL the estimator of a moving system, check the fallback's timing; the limits 0.5 s later."""
    system = moving_system()
    try:
        t0 = time.monotonic()
        os.killpg(system.child("estimator").proc.pid, signal.SIGKILL)

        def engaged():  # when the supervisor engaged it, by its own time.monotonic() (the same clock)
            st = system.status("supervisor", 0.5)
            return st is not None and st.metrics.get("estimator_fallback") == 1.0 and st.metrics[
                "estimator_fallback_since_s"]  # fmt: skip

        # the time is the supervisor's own: a longer wait (status replies can be late) does not change it
        t1 = wait_until(system_without(system, "estimator"), engaged, 10.0, "the estimator fallback")
        assert t1 - t0 <= 0.100, f"fallback after {1e3 * (t1 - t0):.1f} ms"
        time.sleep(0.5)
        assert all(c.alive() for c in system.children if c.name != "estimator")
        return system.collector.limits[max(system.collector.limits)]
    finally:
        system.close()


class system_without:  # noqa: N801 - reads as a phrase at the call site
    """The system, with one child expected dead (check_alive ignores it)."""

    def __init__(self, system: System, victim: str) -> None:
        self.system, self.victim = system, victim

    def check_alive(self) -> None:
        dead = [c.name for c in self.system.children if not c.alive() and c.name != self.victim]
        assert not dead, f"{dead} died"


def garbage_payloads(n_joints: int) -> list[bytes]:
    bad_state = RobotState(0.0, 1, *[np.zeros(n_joints + 4)] * 2, *[np.zeros(6)] * 3)
    nan_speedj = codec.encode(SpeedJ(1, np.zeros(n_joints), 1.0)).replace(
        b"\x00" * 8, b"\x00\x00\x00\x00\x00\x00\xf8\x7f", 1
    )
    return [
        os.urandom(64),  # random bytes
        codec.encode(bad_state),  # wrong shapes
        nan_speedj,  # a NaN inside a valid-looking command
        b"\x92\x01\x02",  # msgpack, but not a map
        codec.encode(Limits(1, np.full(7, np.nan), 1.0, 1.0, 1.0)),  # NaN and a wrong length
        bytes(100_000),  # over the 64 KiB limit: rejected before decoding
    ]


def test_malformed_payloads_change_nothing():
    c = cfg(*POINTMASS, "task.distance=0.2")
    local = run_inprocess(c, record_digests=True)
    with System(c, "lockstep") as system:
        keys = system.keys
        targets = [keys.state, keys.speedj, keys.limits, keys.telemetry, keys.p_plus, keys.kill, keys.reset,
                   keys.stop, keys.veto, keys.truth]  # fmt: skip
        stop = threading.Event()

        def spray():
            pubs = [system.session.declare_publisher(k) for k in targets]
            while not stop.is_set():
                for pub in pubs:
                    for payload in garbage_payloads(3):
                        pub.put(payload)
                time.sleep(0.05)  # 20 Hz: the test is about rejection, not about load
            for pub in pubs:
                pub.undeclare()

        thread = threading.Thread(target=spray, daemon=True)
        thread.start()
        try:
            end = system.wait_for_end()
            # every service logs (rate-limited) and counts what it drops; the log needs no query,
            # which a full-speed lockstep run answers late
            rejected = {name: "dropped bad message" in system.child(name).log_path.read_text()
                        for name in ("robot", "controller", "supervisor", "estimator")}  # fmt: skip
        finally:
            stop.set()
            thread.join(5.0)
        remote = system.result(end)
    assert all(rejected.values()), rejected
    assert first_divergence(local.digests, remote.digests) is None
    assert remote.summary["median_abs_eps"] == local.summary["median_abs_eps"]
    assert remote.summary["box_travel_m"] == local.summary["box_travel_m"]
    assert not remote.summary["vetoed"]


ORPHAN_SCRIPT = """
import os, sys, time
from upaa.common.config import load_config
from upaa.services.runs.distributed import System
system = System(load_config(overrides=['robot.env="pointmass"']), "lockstep").__enter__()
time.sleep(3)
print(" ".join(str(c.proc.pid) for c in system.children), flush=True)
os.kill(os.getpid(), 9)
"""


def running(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def pids_of_a_killed_parent(script: str) -> list[int]:
    """Run script in a child Python that prints its children's PIDs and then SIGKILLs itself."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         cwd=str(procs.REPO))  # fmt: skip
    return [int(p) for p in out.stdout.split()] or pytest.fail(out.stderr[-2000:])


def assert_all_die(pids: list[int], timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [p for p in pids if running(p)]
    for p in alive:  # never leave them behind, even when failing
        os.kill(p, signal.SIGKILL)
    assert not alive, f"children still running after their parent died: {alive}"


def test_no_child_outlives_a_killed_orchestrator():
    """SIGKILL of `upaa up` itself: every child gets SIGKILL from the kernel (PR_SET_PDEATHSIG)."""
    pids = pids_of_a_killed_parent(ORPHAN_SCRIPT)
    assert len(pids) == 5
    assert_all_die(pids)


PROCS_ORPHAN_SCRIPT = """
import os
from upaa.services.shell import zenoh_config
from tests.integration import procs
child = procs.start_module("upaa", "run", "router", "--port", str(zenoh_config.free_port()))
child.wait_for_line("router listening", timeout_s=30)
print(child.pid, flush=True)
os.kill(os.getpid(), 9)
"""


def test_no_test_child_outlives_a_killed_pytest():
    """The integration tests' own children (tests/integration/procs.py) die with their parent too."""
    pids = pids_of_a_killed_parent(PROCS_ORPHAN_SCRIPT)
    assert len(pids) == 1
    assert_all_die(pids)
