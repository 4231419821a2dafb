"""`upaa bench soak`: a long realtime back-and-forth push on MuJoCo, alone and then beside busy cores."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any

from upaa.services.bench.host import busy_loops, steal_ms, stop
from upaa.services.bench.stats import row

SOAK_SETS = (  # back and forth over the table (the arm reaches less than a metre); a tank for 10 min
    'robot.env="mujoco"',
    "task.back_and_forth=true",
    "task.distance=0.4",
    "tank.initial_j=300",
    "tank.t_max_j=400",
)
SERVICES = ("router", "robot", "controller", "supervisor", "estimator")
RSS_MB_PER_10_MIN = 2.0
CPU_TARGET = 80.0  # [% of one core], the six processes together
MISS_TARGET = 0.001  # while RUNNING, alone


def soak_config(args: argparse.Namespace):
    from upaa.common.config import load_config

    return load_config(args.config, [*SOAK_SETS, f"task.duration_s={args.duration}", *args.sets])


def soak_phase(cfg, label: str, warm_s: float, on_end: Callable[[], None] = lambda: None) -> dict[str, Any]:
    """One realtime run to its end (or its veto), with a progress line; the figures of the phase.

    RSS growth is measured from warm_s into the run (start-up allocations are not growth) to its end.
    on_end runs as soon as the run has ended, before the summary is built (the busy loops stop there:
    beside them the summary of a 10-minute phase took over 10 minutes)."""
    from upaa.services.runs.distributed import System
    from upaa.services.runs.progress import ProgressLine
    from upaa.services.shell.procstat import ProcessWindow

    line = ProgressLine(f"soak {label}")
    steal0_ms = steal_ms()
    with System(cfg, "realtime") as system:
        rss = ProcessWindow(system.procs.pids)

        def progress(k: int, n_max: int, fields: dict[str, float]) -> None:
            if not rss.opened and system.procs.elapsed_s() >= warm_s:
                rss.open()
            line(k, n_max, fields)

        end = system.wait_for_end(progress)
        on_end()
        growth, rss_s, stolen_ms = rss.rss_growth_mb(), rss.elapsed_s(), steal_ms() - steal0_ms
        line.done()
        print(f"soak {label}: the run ended at tick {end}; building its summary", file=sys.stderr, flush=True)
        result = system.result(end, stop_first=True)
    s = result.summary
    return {
        "label": label,
        "rss_window_s": rss_s,
        "sim_time_s": s["sim_time_s"],
        "latched_vetoes": int(s["vetoed"]),
        "veto_reason": s["veto_reason"],
        "holds": s["holds"],
        "longest_hold_ms": s["longest_hold_ms"],
        "hold_time_s": s["hold_time_s"],
        "deadline_miss_ratio": s["deadline_miss_ratio"],
        "startup_missed_ticks": s["startup_missed_ticks"],
        "e2e_latency_us": s["e2e_latency_us"],
        "cpu_percent": s["cpu_percent"],
        "rss_growth_mb": growth if rss_s > 0 else {},
        "box_travel_m": s["box_travel_m"],
        "steal_ms": stolen_ms,  # the host's time taken from this VM over the phase (all CPUs)
    }


def phase_rows(p: dict[str, Any], alone: bool) -> list[dict]:
    name = p["label"]
    per_10_min = 600.0 / max(p["rss_window_s"], 1.0)
    miss = p["deadline_miss_ratio"]
    cpu_total = sum(p["cpu_percent"].values())
    rows = [
        row(f"run length ({name})", p["sim_time_s"], "", unit="s"),
        row(
            f"latched vetoes ({name})",
            p["latched_vetoes"],
            "0",
            p["latched_vetoes"] == 0,
            unit=p["veto_reason"] or "count",
        ),  # fmt: skip
        row(f"holds ({name})", p["holds"], "", unit="count"),
        row(f"longest hold ({name})", p["longest_hold_ms"], "", unit="ms"),
        row(
            f"deadline misses while RUNNING ({name})",
            miss,
            f"<= {MISS_TARGET:g}" if alone else "",
            miss <= MISS_TARGET if alone and miss is not None else None,  # None: the robot did not answer
        ),  # fmt: skip
        row(f"missed ticks outside RUNNING ({name})", p["startup_missed_ticks"], "", unit="count"),
        row(f"steal time ({name})", p["steal_ms"], "diagnostic: the host's, not the guest's", unit="ms"),
    ]
    rows += [
        row(f"e2e {q} ({name})", p["e2e_latency_us"].get(q), "", unit="us") for q in ("p50", "p99", "p99.9")
    ]
    rows.append(row(f"CPU total ({name})", cpu_total, f"<= {CPU_TARGET:g}" if alone else "",
                    cpu_total <= CPU_TARGET if alone else None, "% of one core"))  # fmt: skip
    rows += [row(f"CPU {proc} ({name})", pct, "", unit="%") for proc, pct in p["cpu_percent"].items()]
    for proc, mb in p["rss_growth_mb"].items():
        if proc in SERVICES:
            rate = mb * per_10_min
            rows.append(row(f"RSS growth {proc} ({name})", rate, f"<= {RSS_MB_PER_10_MIN:g}",
                            rate <= RSS_MB_PER_10_MIN, "MB / 10 min"))  # fmt: skip
        else:  # the recorder keeps every message of the run by design: reported, not a target
            rows.append(row(f"RSS growth {proc}, the whole run kept ({name})", mb * per_10_min, "",
                            unit="MB / 10 min"))  # fmt: skip
    return rows


def run(args: argparse.Namespace) -> dict[str, Any]:
    cfg = soak_config(args)
    print(f"upaa bench soak: {args.duration:g} s alone, then {args.duration:g} s beside busy cores",
          file=sys.stderr)  # fmt: skip
    warm_s = min(60.0, 0.2 * args.duration)
    alone = soak_phase(cfg, "alone", warm_s)
    loops = busy_loops(len(os.sched_getaffinity(0)))
    try:
        busy = soak_phase(cfg, "every core busy", warm_s, on_end=lambda: stop(loops))
    finally:
        stop(loops)
    rows = phase_rows(alone, True) + phase_rows(busy, False)
    return {"rows": rows, "details": {"duration_s": args.duration, "phases": [alone, busy]}}
