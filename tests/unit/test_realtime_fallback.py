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
