"""Real-time habits for the hot loops: absolute deadlines, latency statistics, scheduling, paced GC."""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import time
from collections.abc import Callable

import numpy as np

log = logging.getLogger("upaa.realtime")

# SCHED_FIFO priorities: the hot path (robot clock, controller) and the supervisor, whose heartbeat gates
# every motion, above the estimator (a silent one has its fallback).
PRIORITY = {"robot": 30, "controller": 30, "supervisor": 30, "estimator": 10, "router": 30}
DEFAULT_PRIORITY = 10
_PR_SET_TIMERSLACK = 29  # prctl(2)
# Where SCHED_FIFO is refused (a container without an rtprio limit, or with no real-time CPU time in its
# cgroup): the process runs on, under the ordinary scheduler, and says so.
UNPRIORITISED = "unprioritised (SCHED_FIFO not permitted: no rtprio limit or real-time CPU time here)"
# Lockstep under SCHED_FIFO runs flat out. Where the kernel keeps nothing back for ordinary tasks, they
# starve beside it (an import took 41 s instead of 1.3 s beside one on 2 cores: docs/performance.md).
FLAT_OUT = (
    "lockstep flat out with no real-time throttling here: ordinary processes starve beside it "
    "(UPAA_RT_FIFO=realtime runs lockstep unprioritised)"
)


class Samples:
    """A preallocated ring of float samples: add() never allocates; the newest `capacity` are kept.

    The ring is written once at creation (np.full, not np.zeros): its pages are then resident from the
    start, so neither the first pass through them costs page faults nor RSS grows as the ring fills."""

    def __init__(self, capacity: int = 1 << 18) -> None:
        self._buf = np.full(capacity, 0.0)
        self._n = 0

    def add(self, value: float) -> None:
        self._buf[self._n % len(self._buf)] = value
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._buf))

    @property
    def total(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: len(self)].copy()

    def percentiles_us(self, prefix: str, scale: float = 1e6) -> dict[str, float]:
        """{prefix_p50_us, _p99_us, _p99.9_us, _max_us} of the samples (seconds by default)."""
        if not len(self):
            return {}
        us = self._buf[: len(self)] * scale
        p50, p99, p999 = np.percentile(us, (50, 99, 99.9))
        return {f"{prefix}_p50_us": float(p50), f"{prefix}_p99_us": float(p99),
                f"{prefix}_p99.9_us": float(p999), f"{prefix}_max_us": float(np.max(us))}  # fmt: skip


class Deadline:
    """Absolute 500 Hz deadlines: next += period; sleep(next - now); overruns counted.

    The robot's clock never re-anchors (it catches up: a tick is simulated time). skip_missed drops the
    deadlines a stall used up instead of running them back to back (a loop whose ticks mean nothing
    in themselves, such as the supervisor's heartbeat)."""

    def __init__(self, period_s: float, skip_missed: bool = False) -> None:
        self.period, self.skip_missed = period_s, skip_missed
        self.next = time.monotonic()
        self.periods = Samples()
        self._last = self.next
        self.overruns = 0

    def wait(self) -> int:
        """Sleep to the next deadline; returns 1 if it had already passed (an overrun)."""
        self.next += self.period
        left = self.next - time.monotonic()
        if left > 0:
            time.sleep(left)
        now = time.monotonic()
        self.periods.add(now - self._last)
        self._last = now
        late = int(left <= 0)
        if self.skip_missed and now - self.next > self.period:
            self.next = now
        self.overruns += late
        return late

    def metrics(self) -> dict[str, float]:
        if not len(self.periods):
            return {}
        p = self.periods.values() * 1e6
        return {"period_p50_us": float(np.percentile(p, 50)), "period_p99_us": float(np.percentile(p, 99)),
                "period_max_us": float(np.max(p)), "period_std_us": float(np.std(p)),
                "overruns": float(self.overruns)}  # fmt: skip


class LatencyLog:
    """End-to-end latencies (state(k) published -> speedj(k) received) and deadline misses, those
    while RUNNING apart from the others (start-up, HOLD)."""

    def __init__(self) -> None:
        self.samples = Samples()
        self.misses = 0
        self.running_misses = 0
        self.running_ticks = 0
        self.recorded_seq = -1  # the newest command whose latency has been taken

    def record_upto(self, newest: int, latency_s: Callable[[int], float | None], keep: int) -> None:
        """Take the latency of each command after recorded_seq up to newest (the last `keep` at most).

        A command that came after its deadline counts when it comes: timed only at the next tick,
        the late ones would never count, and the percentiles would stop at one period.
        latency_s(seq): that command's latency [s], or None if it never came.
        """
        for seq in range(max(self.recorded_seq + 1, newest - keep + 1), newest + 1):
            seconds = latency_s(seq)
            if seconds is not None:
                self.samples.add(seconds)
        self.recorded_seq = max(self.recorded_seq, newest)

    def miss(self, running: bool = True) -> None:
        self.misses += 1
        self.running_misses += running

    def metrics(self) -> dict[str, float]:
        out = {"misses": float(self.misses), "running_misses": float(self.running_misses),
               "running_ticks": float(self.running_ticks), "samples": float(self.samples.total)}  # fmt: skip
        out.update(self.samples.percentiles_us("e2e"))
        return out


class GcPacer:
    """Controlled collection: the automatic collector is off; tick() collects the young generation
    every `every` calls (at a point the loop chose, off its critical path), and generation 1 ten
    times less often. Objects alive at start-up are frozen and never scanned.
    """

    def __init__(self, every: int = 500) -> None:
        self.every, self._n = every, 0
        self.times = Samples(4096)
        gc.collect()
        gc.freeze()
        gc.disable()

    def tick(self) -> None:
        self._n += 1
        if self._n % self.every:
            return
        t0 = time.perf_counter()
        gc.collect(1 if self._n % (10 * self.every) == 0 else 0)
        self.times.add(time.perf_counter() - t0)

    def metrics(self) -> dict[str, float]:
        return self.times.percentiles_us("gc")

    def close(self) -> None:
        """The automatic collector back on (for a loop that ends inside a longer-lived process)."""
        gc.enable()


_PM_QOS: list[int] = []  # the open /dev/cpu_dma_latency request, held for the process's lifetime


def hold_cpu_latency(us: int = 0) -> bool:
    """A PM QoS request: CPUs may not enter idle states slower to leave than `us` while this process
    lives (the kernel drops it when the file closes). On this VM an idle vCPU otherwise halts, and
    waking it costs a Zenoh hop ~180 us: one hop p50 measured 218 us without, 32 us with. Opt-in:
    the two realtime runs with it both ended in a stale_state veto (docs/performance.md)."""
    if _PM_QOS:
        return True
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
    except OSError:
        return False
    try:
        os.write(fd, int(us).to_bytes(4, "little", signed=True))
    except OSError:
        os.close(fd)
        return False
    _PM_QOS.append(fd)
    return True


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def rt_unthrottled(kernel: str = "/proc/sys/kernel") -> bool:
    """True where SCHED_FIFO tasks may take every CPU cycle: sched_rt_runtime_us -1 or its whole period
    (the default keeps 50 ms of each second for ordinary tasks). False where it cannot be read."""
    try:
        with open(f"{kernel}/sched_rt_runtime_us") as r, open(f"{kernel}/sched_rt_period_us") as p:
            runtime_us, period_us = int(r.read()), int(p.read())
    except (OSError, ValueError):
        return False
    return runtime_us < 0 or runtime_us >= period_us


def tune_process(service: str = "", realtime: bool = True, *, cpus: str | None = None) -> str:
    """Quietly, where permitted: SCHED_FIFO for every thread of the process (Zenoh's included, so its
    callbacks are not starved by ordinary load), a 1 us timer slack, optional CPU affinity, and a
    raised GC threshold. Returns a short description of what took effect.

    SCHED_FIFO unless $UPAA_RT_FIFO is "0" ("realtime": only in the realtime mode). Lockstep keeps it
    too: measured beside another real-time system on 2 cores, it ran at 85 ticks/s without and 270
    with. $UPAA_RT_CPU_LATENCY_US=0 adds a PM QoS idle-latency request (hold_cpu_latency; off by
    default, see docs/performance.md). cpus (e.g. "1" or "0,1") defaults to $UPAA_RT_CPUS.
    """
    gc.set_threshold(100_000, 50, 50)
    done = []
    want = os.environ.get("UPAA_RT_FIFO", "1")  # "0": never; "realtime": not in lockstep
    if want != "0" and (realtime or want != "realtime"):
        param = os.sched_param(PRIORITY.get(service, DEFAULT_PRIORITY))
        ok = 0
        for tid in _threads():
            with contextlib.suppress(PermissionError, OSError, AttributeError):
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
                ok += 1
        done.append(f"SCHED_FIFO {param.sched_priority} on {ok} threads" if ok else UNPRIORITISED)
        if ok and not realtime and rt_unthrottled():
            done.append(FLAT_OUT)
    latency = os.environ.get("UPAA_RT_CPU_LATENCY_US", "off")  # opt-in, e.g. "0" (see hold_cpu_latency)
    if latency != "off" and want != "0" and hold_cpu_latency(int(latency)):
        done.append(f"cpu idle latency <= {int(latency)} us")
    with contextlib.suppress(OSError, AttributeError):
        if ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1000, 0, 0, 0) == 0:
            done.append("timer slack 1 us")
    cpus = os.environ.get("UPAA_RT_CPUS", "") if cpus is None else cpus
    if cpus:
        with contextlib.suppress(PermissionError, OSError, ValueError, AttributeError):
            chosen = {int(c) for c in cpus.split(",") if c.strip()}
            for tid in _threads():
                os.sched_setaffinity(tid, chosen)
            done.append(f"cpus {sorted(chosen)}")
    summary = ", ".join(done) or "no real-time settings permitted"
    warn = UNPRIORITISED in done or FLAT_OUT in done
    (log.warning if warn else log.info)("%s: %s", service or "process", summary)
    return summary
