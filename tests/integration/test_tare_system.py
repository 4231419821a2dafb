"""`upaa tare` on a running system, for both F/T sources: refused while RUNNING, a new bias after a veto."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.integration.realtime import cfg, newest, speed, story, wait_until
from upaa.common import faults
from upaa.common.wire.messages import Lifecycle
from upaa.services.controller.core import RUNNING_REFUSAL
from upaa.services.runs.distributed import System
from upaa.services.shell import client

pytestmark = pytest.mark.integration

BIAS_AT_S = 30.0  # robot time [s] at which the sensor gains ft.bias's offset: after start-up, before the tare
CAN_LSB_N = 1.0 / 64.0  # the CAN frames' force resolution (docs/ft_can.md)


def newest_limits(system: System):
    return system.collector.limits[max(system.collector.limits)]


def running(system: System) -> bool:
    return bool(system.collector.limits) and newest_limits(system).lifecycle == Lifecycle.RUNNING


def newest_telemetry(system: System):
    return system.collector.telemetry[max(system.collector.telemetry)][0]


def refused_while_running(system: System) -> dict:
    """The reply to a tare asked while RUNNING. A HOLD (a stall of the loaded host) may come between the
    look at the lifecycle and the controller's tick: the run is still under way, and refused the same."""
    wait_until(system, lambda: running(system), 10.0, "RUNNING")
    (reply,) = client.tare(system.endpoint, system.cfg.robot.id)
    assert reply["reason"] == RUNNING_REFUSAL and not reply["accepted"], reply
    return reply


def service_status(system: System, service: str) -> dict:
    return next(r.status for r in client.status(system.endpoint, system.cfg.robot.id) if r.service == service)


def controller_metrics(system: System) -> dict:
    return service_status(system, "controller")["metrics"]


def reset_granted(system: System) -> None:
    """One reset, granted. One that meets a stale input (a stall of the loaded host) waits for it to be
    fresh, up to supervisor.hold_max_ms, in the supervisor: nothing here asks again."""
    client.reset(system.endpoint, system.cfg.robot.id)
    try:
        wait_until(system, lambda: not newest_limits(system).veto, 5.0, "the granted reset")
    except AssertionError as exc:
        error = service_status(system, "supervisor")["last_error"]
        raise AssertionError(f"{exc}: {error}; {story(system)}") from None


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
        (done,) = client.tare(ep, rid)  # a stall of the sensor shorter than a HOLD's restarts its window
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
