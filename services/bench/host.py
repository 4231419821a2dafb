"""`upaa bench host`: the machine's own wake-up jitter, idle and with every core busy, against the limits.

A SCHED_FIFO thread (where permitted) sleeps to absolute 2 ms deadlines, as the services do, first on
an idle machine (the reference) and then beside one busy SCHED_OTHER loop per core (the subject). On a
virtual machine the host can take a vCPU away from a busy guest whatever the guest's priorities: what
the steal time shows. A wake-up that late eats into the 20 ms staleness limits of the supervisor and
the robot's watchdog, so a stall near them means stale_* vetoes on that machine.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from upaa.services.bench.stats import row

PERIOD_S = 0.002  # the 500 Hz tick
LATE_MS = (5.0, 10.0)  # wake-up periods counted as stalls


class Jitter(NamedTuple):
    """Periods between successive wake-ups and the steal time over the same seconds."""

    periods_ms: np.ndarray
    steal_ms: float
    fifo: bool


def steal_ms() -> float:
    """The kernel's cumulative steal time (all CPUs) [ms], from /proc/stat; 0 where it has none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return 0.0
    return 1e3 * int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def wakeups(seconds: float, priority: int = 50) -> Jitter:
    """This thread at SCHED_FIFO `priority` if permitted, on the services' own 2 ms Deadline clock."""
    from upaa.services.shell.realtime import Deadline

    fifo = False
    old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        fifo = True
    steal0 = steal_ms()
    try:
        clock = Deadline(PERIOD_S)
        for _ in range(max(2, int(seconds / PERIOD_S))):
            clock.wait()
    finally:
        if fifo:
            os.sched_setscheduler(0, old_policy, old_param)
    return Jitter(1e3 * clock.periods.values(), steal_ms() - steal0, fifo)


def busy_loops(n: int) -> list[subprocess.Popen]:
    """n ordinary (SCHED_OTHER) processes spinning; the caller stops them by PID."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL,
                             start_new_session=True) for _ in range(n)]  # fmt: skip


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            p.kill()
        p.wait(5.0)


def rows_for(label: str, j: Jitter, limit_ms: float) -> list[dict]:
    p, worst = j.periods_ms, float(np.max(j.periods_ms))
    out = [
        row(f"wake-up period p99 ({label})", float(np.percentile(p, 99)), "2 ms nominal", unit="ms"),
        row(f"wake-up period p99.9 ({label})", float(np.percentile(p, 99.9)), "", unit="ms"),
        row(f"wake-up period max ({label})", worst, f"< {limit_ms:g} (staleness)", worst < limit_ms, "ms"),
    ]
    out += [row(f"wake-up periods over {late:g} ms ({label})", int(np.sum(p > late)), "", unit="count")
            for late in LATE_MS]  # fmt: skip
    out.append(row(f"steal time ({label})", j.steal_ms, "diagnostic: the host's, not the guest's", unit="ms"))
    return out


def summary(j: Jitter) -> dict[str, Any]:
    p50, p99, p999, worst = np.percentile(j.periods_ms, (50, 99, 99.9, 100))
    return {"fifo": j.fifo, "steal_ms": j.steal_ms, "n": int(len(j.periods_ms)),
            "period_ms": {"p50": p50, "p99": p99, "p99.9": p999, "max": worst}}  # fmt: skip


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Idle reference, then the same probe beside one busy loop per usable core."""
    from upaa.common.config import load_config

    limit_ms = float(load_config(args.config, args.sets).supervisor.heartbeat_timeout_ms)
    idle = wakeups(args.host_s)
    loops = busy_loops(len(os.sched_getaffinity(0)))
    try:
        busy = wakeups(args.host_s)
    finally:
        stop(loops)
    rows = [row("SCHED_FIFO 50 granted", str(idle.fifo), "else these are SCHED_OTHER figures")]
    rows += rows_for("idle, reference", idle, limit_ms) + rows_for("every core busy", busy, limit_ms)
    return {"rows": rows, "details": {"idle": summary(idle), "busy": summary(busy)}}
