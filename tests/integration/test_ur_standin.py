"""`upaa run robot --as-ur` answers ur_rtde 1.6.5's real RTDEControlInterface and DashboardClient.

The ports are ur_rtde's fixed ones (30004, 29999, 30003), so these tests hold ur_ports_lock while they run.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import pytest

from tests.integration import procs
from tests.integration.ur_ports_lock import STOPPED_LINE, ur_ports

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
dashboard_client = pytest.importorskip("dashboard_client")

HOST = "127.0.0.1"
# ur_rtde's default watchdog, 10 Hz: this test process is an ordinary one on a loaded host, and the
# protocol is what is under test here. The shipped 50 Hz runs in robot-ur (test_ur_end_to_end.py).
WATCHDOG_HZ = 10.0


@pytest.fixture(scope="module")
def simulated_ur() -> Iterator[procs.Child]:
    with ur_ports():
        child = procs.start_module("upaa", "run", "robot", "--as-ur", "--set", 'robot.env="mujoco"')
        try:
            child.wait_for_line(r"simulated UR on 127\.0\.0\.1", timeout_s=120)
            yield child
        finally:
            child.stop()


def wait(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.002)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_speedj_speedstop_and_the_watchdog_through_the_control_interface(simulated_ur: procs.Child) -> None:
    control = rtde_control.RTDEControlInterface(HOST, 500.0)
    receive = rtde_receive.RTDEReceiveInterface(HOST, 500.0)
    try:
        assert control.isProgramRunning()  # the upload was recognised and the script runs
        assert control.setWatchdog(WATCHDOG_HZ)  # a non-realtime command: READY, DONE, cleared
        t_end = time.monotonic() + 10.0  # a 0.1 s ramp at 2 rad/s^2; a loaded host's stalls on top
        while abs(receive.getActualQd()[5] - 0.2) > 2e-3:  # each speedJ writes the command register:
            assert control.speedJ([0.0, 0.0, 0.0, 0.0, 0.0, 0.2], 2.0, 0.0)  # it kicks the watchdog too
            assert time.monotonic() < t_end, receive.getActualQd()
            time.sleep(0.002)
        assert control.speedStop(10.0)
        for _ in range(50):  # still kicking: the program runs on while the arm stands
            control.kickWatchdog()
            time.sleep(0.002)
        wait(lambda: abs(receive.getActualQd()[5]) < 1e-3, 2.0, "speedStop to stop the joint")
        assert control.isProgramRunning()  # the positive control for the watchdog below
        control.speedJ([0.0, 0.0, 0.0, 0.0, 0.0, -0.1], 2.0, 0.0)
        # no more writes: the watchdog stops the program (and the arm) after 1/f, within a cycle
        wait(lambda: not control.isProgramRunning(), 5.0, "the watchdog to stop the program")
        m = simulated_ur.wait_for_line(STOPPED_LINE, 5.0)
        assert "watchdog" in m.group(2)
        late_s = float(m.group(1)) - float(m.group(3))  # the controller's clock; cycles it ran late
        period = 1.0 / WATCHDOG_HZ  # (whole cycles behind) are not counted
        assert period < late_s <= period + 0.002 + 1e-6, late_s
        wait(lambda: abs(receive.getActualQd()[5]) < 1e-3, 2.0, "the arm to stop after the watchdog")
        assert not control.speedJ([0.0] * 6, 2.0, 0.0)  # ur_rtde refuses: the program is not running
    finally:
        control.disconnect()
        receive.disconnect()


def test_protective_stop_dashboard_unlock_refused_for_5_s_then_reupload(simulated_ur: procs.Child) -> None:
    control = rtde_control.RTDEControlInterface(HOST, 500.0)
    receive = rtde_receive.RTDEReceiveInterface(HOST, 500.0)
    dashboard = dashboard_client.DashboardClient(HOST)
    dashboard.connect()
    try:
        assert control.isProgramRunning()
        assert re.fullmatch(r"5\.\d+\.\d+\.\d+", dashboard.polyscopeVersion())
        assert dashboard.safetystatus() == "Safetystatus: NORMAL"  # the positive control
        control.triggerProtectiveStop()  # returns False: ur_rtde sees the stop before DONE
        t0 = time.monotonic()
        wait(lambda: receive.isProtectiveStopped(), 2.0, "the protective stop")
        assert dashboard.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
        assert not control.isProgramRunning()
        refused = 0
        while True:
            try:
                dashboard.unlockProtectiveStop()
                break
            except RuntimeError as exc:
                assert "Cannot unlock protective stop until 5s" in str(exc)
                refused += 1
                time.sleep(0.25)
        took = time.monotonic() - t0
        assert refused >= 10 and 5.0 <= took < 5.0 + 3.0, (refused, took)  # slack: a loaded host's delivery
        wait(lambda: not receive.isProtectiveStopped(), 2.0, "the unlock")
        assert control.reuploadScript()  # it sends the script and does not wait for it to run
        wait(lambda: control.isProgramRunning(), 2.0, "the script to run again")
        assert control.speedStop(10.0)
    finally:
        control.stopScript()
        control.disconnect()
        receive.disconnect()
        dashboard.disconnect()
