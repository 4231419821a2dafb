"""`upaa up` stays up after a veto: `upaa kill` mid-push, `upaa reset`, and the push completes."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.integration import procs
from upaa.services.shell import client, zenoh_config

pytestmark = pytest.mark.integration

DISTANCE_M = 0.3  # a 3 s push at the shipped 0.1 m/s
VETO_LINE = r"^upaa up: veto (\w+) latched at supervisor tick (\d+): `upaa reset` to resume, Ctrl-C to end$"
RESET_LINE = r"^upaa up: reset at supervisor tick (\d+) cleared veto kill: the push goes on$"


def newest(endpoint: str, key: str) -> dict | None:
    msgs = list(client.echo(endpoint, "r0", key, count=1, timeout_s=10.0))
    return msgs[0] if msgs else None


def box(endpoint: str) -> float | None:
    """The box's position along the push (base Y) [m], from the simulation's truth."""
    truth = newest(endpoint, "robot/truth")
    return truth["box_pos"][1] if truth else None


def wait_for(predicate, timeout_s: float, what: str, up: procs.Child):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        assert up.popen.poll() is None, f"upaa up ended before {what}:\n{up.output()}"
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}:\n{up.output()}")


def test_upaa_up_waits_at_a_kill_and_the_push_goes_on_after_a_reset(tmp_path) -> None:
    port, out = zenoh_config.free_port(), tmp_path / "up.json"
    up = procs.start_module("upaa", "up", "--env", "pointmass", "--port", str(port), "--summary", str(out),
                            "--set", f"task.distance={DISTANCE_M}")  # fmt: skip
    ep = zenoh_config.endpoint(port)
    try:
        up.wait_for_line(r"^upaa up: router on tcp/127\.0\.0\.1:\d+$", timeout_s=120)
        box0 = wait_for(lambda: box(ep), 60.0, "the robot", up)  # at rest before RUNNING
        # a running tick mid-push: a HOLD (the named fail-safe event) freezes the task clock and
        # sends telemetry with running false, so the test waits it out rather than reading one tick
        tel = wait_for(lambda: (t := newest(ep, "controller/telemetry")) and t["tau_s"] > 1.2 and t["running"]
                       and t, 60.0, "the push", up)  # fmt: skip
        assert tel["tau_s"] < 2.7, {k: tel[k] for k in ("seq", "tau_s", "running")}  # 3 s of task time in all
        client.kill(ep, "r0", reason="test")
        veto = up.wait_for_line(VETO_LINE, timeout_s=10)
        assert veto.group(1) == "kill", up.output()
        # still up: the robot stops and stays stopped; the supervisor keeps its tank
        still = lambda: np.linalg.norm(newest(ep, "robot/state")["actual_TCP_speed"][:3]) < 1e-3  # noqa: E731
        assert wait_for(still, 5.0, "the stop", up)
        box_stopped = box(ep)
        vetoed = newest(ep, "supervisor/limits")
        assert vetoed["veto"] and vetoed["veto_reason"] == "kill"
        frozen_tau = newest(ep, "controller/telemetry")["tau_s"]
        time.sleep(1.0)
        assert up.popen.poll() is None and newest(ep, "controller/telemetry")["tau_s"] == frozen_tau
        client.reset(ep, "r0")
        reset = up.wait_for_line(RESET_LINE, timeout_s=10)
        after = newest(ep, "supervisor/limits")
        assert not after["veto"] and after["tank_energy_j"] <= vetoed["tank_energy_j"]  # not refilled
        code = up.popen.wait(timeout=120)  # the 5 s protective-stop unlock, then the rest of the push
    finally:
        up.stop(timeout_s=30)
    assert code == 0, up.output()
    s = json.loads(out.read_text())
    (entry,) = s["vetoes"]
    assert entry == {"tick": int(veto.group(2)), "reason": "kill", "reset_tick": int(reset.group(1))}
    assert (
        entry["reset_tick"] > entry["tick"] == s["veto_tick"] and s["veto_reason"] == "kill" and s["vetoed"]
    )
    # the push went on from where it stopped, to its end: the task clock did not restart (its 3 s are
    # 1500 RUNNING ticks, plus the one that reaches the end, before and after the veto together; a restart
    # would add the 600+ ticks before the kill), and the box moved on after the reset. A tick whose
    # telemetry or state the recorder lost (realtime, a loaded host) is not in running_ticks: the summary
    # counts those
    lost = s["unrecorded_ticks"]
    assert lost >= 0 and 1500 - lost <= s["running_ticks"] <= 1502, s
    before, after = box_stopped - box0, s["box_travel_m"] - (box_stopped - box0)
    assert before > 0.005 and after > 0.01, (box0, box_stopped, s)
