"""The real ur_rtde receive client reads the running stand-in (robot.rtde_port) and gets the Zenoh state."""

from __future__ import annotations

import errno
import socket
import time

import pytest

from tests.integration.test_rtde_server import EXPLICIT, UR_RTDE_PORT, check_matches, samples, ur_client
from upaa.common.config import load_config
from upaa.services.runs.distributed import System

pytestmark = pytest.mark.integration


def port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return False
            raise
    return True


def wait_free(port: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not port_free(port):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.2)
    return True


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(0.05)


def test_ur_rtde_reads_the_running_stand_in_tick_for_tick() -> None:
    pytest.importorskip("rtde_receive")
    if not wait_free(UR_RTDE_PORT):
        pytest.skip(f"127.0.0.1:{UR_RTDE_PORT} is taken; ur_rtde cannot use another port")
    sets = ['robot.env="pointmass"', "task.distance=0.5", f"robot.rtde_port={UR_RTDE_PORT}"]
    cfg = load_config(overrides=sets)
    with System(cfg, "realtime") as system:  # realtime: lockstep's SCHED_FIFO starves status
        deadline = time.monotonic() + 60
        while not system.collector.state and time.monotonic() < deadline:
            system.check_alive()
            time.sleep(0.05)
        with ur_client("--samples", "40") as default, ur_client("--variables", ",".join(EXPLICIT),
                                                                "--samples", "40") as explicit:  # fmt: skip
            default.wait_for_line(r"^bye$", timeout_s=60)
            explicit.wait_for_line(r"^bye$", timeout_s=60)
            status = system.status("robot", 5.0)
        # garbage: disconnected and counted, and the stand-in keeps running
        with socket.create_connection(("127.0.0.1", UR_RTDE_PORT), timeout=5.0) as s:
            s.sendall(b"\x00\x03Z")
            assert s.recv(10) == b""
        ticks = max(system.collector.state)
        time.sleep(0.3)
        system.check_alive()
        assert max(system.collector.state) > ticks, "the stand-in stopped after a garbage client"
        # the test's own subscriber (an ordinary process beside SCHED_FIFO services) may lag: wait
        # until it holds the newest tick the RTDE clients read, then index the Zenoh state by time
        newest_ts = max(s["ts"] for child in (default, explicit) for s in samples(child))
        states = system.collector.state  # the newest seq is the newest timestamp: one decode a poll
        wait_until(lambda: states[max(states)].timestamp >= newest_ts, 30.0, "the subscriber to catch up")
        by_ts = {st.timestamp: st for st in system.collector.state.copy().values()}
        garbage = None
        for _ in range(20):  # metrics are refreshed every 250 ticks (0.5 s)
            reply = system.status("robot", 1.0)
            if reply is not None and reply.metrics.get("rtde_garbage_disconnects", 0.0) >= 1.0:
                garbage = reply.metrics
                break
            time.sleep(0.2)
    for child in (default, explicit):
        got = samples(child)
        assert len(got) >= 40
        seen = [s for s in got if s["ts"] in by_ts]  # realtime: the test's own subscriber may miss a tick
        assert len(seen) >= 0.8 * len(got)
        check_matches(seen, by_ts)
    assert status is not None and status.metrics["rtde_connections"] >= 1.0
    assert garbage is not None, "the robot's status never reported the garbage client"
    assert garbage["rtde_garbage_disconnects"] == 1.0 and garbage["rtde_connections"] >= 3.0
