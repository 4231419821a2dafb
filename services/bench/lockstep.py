"""`upaa bench lockstep`: the distributed lockstep run's real-time factor, and the CPU its processes use.

Lockstep runs flat out, so on a machine with few cores the processes' CPU per tick, not the hops'
latency alone, can bound it: the CPU rows show how close to all cores the run came."""

from __future__ import annotations

import argparse
import os
from typing import Any

from upaa.services.bench.stats import row


def run(args: argparse.Namespace) -> dict[str, Any]:
    from upaa.common.config import load_config
    from upaa.services.runs.distributed import System

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', "task.distance=0.8", *args.sets])
        with System(cfg, "lockstep") as system:
            end = system.wait_for_end()
            times = [system.collector.state_t[k] for k in sorted(system.collector.state_t) if k <= end]
            cpu = system.procs.percent()  # from the first telemetry on, by process (this one: "recorder")
        ticks = len(times) - 1
        wall = times[-1] - times[0]
        rtf = ticks * cfg.robot.dt_s / wall
        rows.append(row(f"lockstep real-time factor ({env})", rtf, ">= 1 (aim 2)", rtf >= 1.0, "x"))
        rows.append(
            row(f"lockstep ticks per second ({env})", ticks / wall, ">= 500", ticks / wall >= 500, "1/s")
        )
        total = sum(cpu.values())
        cores = os.cpu_count() or 1
        rows.append(
            row(f"lockstep CPU, all processes ({env})", total, f"diagnostic, of {100 * cores}", None, "%")
        )
        busiest = max(cpu, key=cpu.get)
        rows.append(
            row(f"lockstep CPU, busiest process ({env}: {busiest})", cpu[busiest], "diagnostic", None, "%")
        )
        details[env] = {"ticks": ticks, "wall_s": wall, "rtf": rtf, "cpu_percent": cpu, "cores": cores}
    return {"rows": rows, "details": details}
