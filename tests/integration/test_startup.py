"""Start-up never hangs: the system starts, reaches RUNNING and stops 20 times in a row."""

import time

import pytest

from tests.integration.realtime import POINTMASS, cfg, story
from tests.integration.test_system import running as alive
from upaa.services.runs.distributed import System

pytestmark = pytest.mark.integration
STARTS = 20
RUNNING_WITHIN_S = 60.0  # the services' own peer timeout: a hang would show as PeersNotReady after it


def test_twenty_start_ups_in_a_row_each_reach_running():
    c = cfg(*POINTMASS, "task.distance=0.2")
    took = []
    for i in range(STARTS):
        t0 = time.monotonic()
        with System(c, "realtime") as system:
            while not any(tel.running for tel, _ in system.collector.telemetry.copy().values()):
                system.check_alive()
                late = time.monotonic() - t0 >= RUNNING_WITHIN_S
                assert not late, f"start {i + 1} never reached RUNNING ({story(system)})"
                time.sleep(0.05)
            pids = [c.proc.pid for c in system.children]
        took.append(time.monotonic() - t0)
        assert all(not alive(p) for p in pids), f"start {i + 1} left a process behind"
    assert len(took) == STARTS
