"""`upaa tare` on a running system, for both F/T sources: refused while RUNNING, a new bias after a veto."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

from tests.integration.realtime import cfg, newest, speed, story, wait_until
from upaa.common import faults
from upaa.common.wire.messages import Lifecycle
from upaa.services.controller.core import RUNNING_REFUSAL, SILENT_REFUSAL
from upaa.services.runs.distributed import System
from upaa.services.shell import client

pytestmark = pytest.mark.integration

BIAS_AT_S = 30.0  # robot time [s] at which the sensor gains ft.bias's offset: after start-up, before the tare
HOLD_RETRIES = 3
CAN_LSB_N = 1.0 / 64.0  # the CAN frames' force resolution (docs/ft_can.md)


def newest_limits(system: System):
    return system.collector.limits[max(system.collector.limits)]


def running(system: System) -> bool:
    return bool(system.collector.limits) and newest_limits(system).lifecycle == Lifecycle.RUNNING


def newest_telemetry(system: System):
    return system.collector.telemetry[max(system.collector.telemetry)][0]


def running_steadily(system: System, for_s: float) -> int:
    """Wait until the system has been RUNNING with no new HOLD for for_s (holds come in bursts on a
    loaded host, most often just after start-up); the holds so far."""
    seen = {"since": time.monotonic(), "holds": -1}

    def steady() -> bool:
        lim = newest_limits(system)
        if lim.lifecycle != Lifecycle.RUNNING or lim.holds != seen["holds"]:
            seen.update(since=time.monotonic(), holds=lim.holds)
        return time.monotonic() - seen["since"] >= for_s

    wait_until(system, steady, 30.0, f"{for_s} s of RUNNING with no HOLD")
    return seen["holds"]


def refused_while_running(system: System) -> dict:
    """The reply to a tare asked after a second of RUNNING with no HOLD. A HOLD (a stall of the loaded
    host) between the look at the lifecycle and the controller's tick is the one fail-safe event
    retried, at most HOLD_RETRIES times: a tare in a HOLD is allowed, or cut short when RUNNING
    returns. (A CI run met a HOLD with each of 3 tares asked 1-4 s after start-up, without the wait.)"""
    for _ in range(HOLD_RETRIES):
        holds = running_steadily(system, 1.0)
        (reply,) = client.tare(system.endpoint, system.cfg.robot.id)
        if reply["reason"] == RUNNING_REFUSAL:
            assert not reply["accepted"]
            return reply
        wait_until(system, lambda: running(system), 10.0, "RUNNING after the HOLD")
        assert newest_limits(system).holds > holds, f"neither refused nor in a HOLD: {reply}"
        print(f"tare at tick {reply['tick']} met a HOLD ({reply['reason'] or 'accepted'}); asking again")
    raise AssertionError(f"a HOLD met each of {HOLD_RETRIES} tares asked while RUNNING")


def service_status(system: System, service: str) -> dict:
    return next(r.status for r in client.status(system.endpoint, system.cfg.robot.id) if r.service == service)


def controller_metrics(system: System) -> dict:
    return service_status(system, "controller")["metrics"]


def tare_while_vetoed(system: System) -> dict:
    """The reply to a tare; one refused because the F/T source fell silent in its window (a stall of the
    loaded host) is the fail-safe event retried, at most HOLD_RETRIES times."""
    for _ in range(HOLD_RETRIES):
        (reply,) = client.tare(system.endpoint, system.cfg.robot.id)
        if reply["reason"] != SILENT_REFUSAL:
            return reply
        print(f"tare at tick {reply['tick']}: {reply['reason']}; asking again")
    raise AssertionError(f"the F/T source fell silent in each of {HOLD_RETRIES} tare windows")


def reset_granted(system: System) -> None:
    """A reset, until the veto clears. One refused because an input was stale at that tick (a stall of
    the loaded host; the supervisor says so in its last_error) is the fail-safe event retried, at most
    HOLD_RETRIES times."""
    for _ in range(HOLD_RETRIES):
        client.reset(system.endpoint, system.cfg.robot.id)
        with contextlib.suppress(AssertionError):
            wait_until(system, lambda: not newest_limits(system).veto, 2.0, "the granted reset")
            return
        error = service_status(system, "supervisor")["last_error"]
        assert "reset refused" in error and "stale_" in error, (error, story(system))
        print(f"{error}; resetting again")
    raise AssertionError(f"each of {HOLD_RETRIES} resets was refused for a stale input")


@pytest.mark.parametrize("source", ["rtde", "can"])
def test_tare_is_refused_while_running_and_takes_a_new_bias_while_vetoed(source):
    still = ['robot.env="pointmass"', "task.speed=0.0", "task.duration_s=600", f'ft.source="{source}"',
             f'scenario.faults=["ft.bias@{BIAS_AT_S}"]']  # fmt: skip
    with System(cfg(*still), "realtime") as system:
        ep, rid = system.endpoint, system.cfg.robot.id
        wait_until(system, lambda: running(system), 60.0, "RUNNING")
        assert newest(system)[0].timestamp < BIAS_AT_S - 5.0, "start-up took too long for this test's clock"
        refused = refused_while_running(system)
        assert np.allclose(refused["bias_n"], 0.0, atol=CAN_LSB_N)  # the start-up tare of a still sensor
        wait_until(system, lambda: newest(system)[0].timestamp > BIAS_AT_S - 2.0, 60.0, "the robot's clock")
        client.kill(ep, rid)
        wait_until(system, lambda: newest_limits(system).veto, 5.0, "the veto")
        # 1 s past the bias: the robot's clock is its wall clock, and its ticks may trail it after a stall
        wait_until(system, lambda: newest(system)[0].timestamp > BIAS_AT_S + 1.0, 10.0, "the bias")
        done = tare_while_vetoed(system)
        assert done["accepted"] and done["source"] == source, done
        assert np.allclose(done["bias_n"], faults.FT_BIAS_N, atol=CAN_LSB_N), (
            done,
            controller_metrics(system),
        )
        tel = wait_until(
            system, lambda: (t := newest_telemetry(system)).seq > done["tick"] and t, 30.0, "telemetry"
        )
        assert np.array_equal(tel.ft_bias, done["bias_n"])
        assert controller_metrics(system)["ft_bias_y_n"] == done["bias_n"][1]
        reset_granted(system)
        wait_until(system, lambda: running(system), 15.0, "RUNNING again (the 5 s unlock)")
        time.sleep(0.5)
        # a running tick (the newest telemetry may be one a HOLD stopped, the fail-safe event)
        try:
            tel = wait_until(system, lambda: (t := newest_telemetry(system)).running and t, 10.0, "running")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {story(system)}") from None
        assert np.all(np.abs(tel.w_ext) < 0.1), tel.w_ext  # the new bias is tared away
        assert speed(newest(system)[0]) < 1e-3  # so the still task holds still
