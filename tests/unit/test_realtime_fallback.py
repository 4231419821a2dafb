"""tune_process where SCHED_FIFO is refused (a container without an rtprio limit): it runs on and says so."""

from __future__ import annotations

import gc
import logging
import os

import pytest

from upaa.services.shell import realtime


@pytest.fixture
def scheduler(monkeypatch):
    """os.sched_setscheduler replaced (the test process itself never changes policy); the calls made."""
    calls: list[int] = []
    thresholds = gc.get_threshold()
    monkeypatch.delenv("UPAA_RT_FIFO", raising=False)
    monkeypatch.delenv("UPAA_RT_CPUS", raising=False)
    yield calls, monkeypatch
    gc.set_threshold(*thresholds)


def test_refused_fifo_is_logged_as_unprioritised(scheduler, caplog):
    calls, monkeypatch = scheduler

    def refuse(tid, policy, param):
        calls.append(tid)
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.INFO, logger="upaa.realtime"):
        summary = realtime.tune_process("robot")
    assert calls, "every thread was asked for SCHED_FIFO"
    assert realtime.UNPRIORITISED in summary
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert any("robot: unprioritised" in r.getMessage() for r in warned)


def test_granted_fifo_is_logged_with_its_priority(scheduler, caplog):
    """The positive control: where it is granted, the log names the policy, not the fallback."""
    calls, monkeypatch = scheduler
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, policy, param: calls.append(tid))
    with caplog.at_level(logging.INFO, logger="upaa.realtime"):
        summary = realtime.tune_process("robot")
    assert f"SCHED_FIFO 30 on {len(calls)} threads" in summary and calls
    assert realtime.UNPRIORITISED not in summary
    assert all(r.levelno == logging.INFO for r in caplog.records if r.name == "upaa.realtime")


def test_lockstep_fifo_where_the_kernel_does_not_throttle_it_warns_of_starvation(scheduler, caplog):
    calls, monkeypatch = scheduler
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, policy, param: calls.append(tid))
    monkeypatch.setattr(realtime, "rt_unthrottled", lambda: True)
    with caplog.at_level(logging.INFO, logger="upaa.realtime"):
        lockstep = realtime.tune_process("robot", realtime=False)
        timed = realtime.tune_process("robot", realtime=True)  # control: realtime leaves idle time
    assert realtime.FLAT_OUT in lockstep and realtime.FLAT_OUT not in timed
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "UPAA_RT_FIFO=realtime" in warned[0]


BUDGETS = [("-1", "1000000", True), ("1000000", "1000000", True), ("950000", "1000000", False)]


@pytest.mark.parametrize(("runtime", "period", "unthrottled"), BUDGETS)
def test_rt_unthrottled_reads_the_kernels_real_time_budget(tmp_path, runtime, period, unthrottled):
    (tmp_path / "sched_rt_runtime_us").write_text(runtime + "\n")
    (tmp_path / "sched_rt_period_us").write_text(period + "\n")
    assert realtime.rt_unthrottled(str(tmp_path)) is unthrottled
    assert realtime.rt_unthrottled(str(tmp_path / "missing")) is False  # unreadable: no claim
