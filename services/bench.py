"""`upaa bench`: timings written as JSON and a markdown table, each beside a reference run."""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from common.config import Config, load_config
from common.types import Lifecycle
from services.sim import initial_limits, make_cores, run_inprocess
from services.supervisor.core import SupervisorInputs


def percentiles_us(samples_ns: np.ndarray) -> dict[str, float]:
    us = samples_ns / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(np.max(us)), "n": int(len(us))}  # fmt: skip


def time_calls(fn: Callable[[], Any], n: int) -> np.ndarray:
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def controller_tick_times(cfg: Config, ticks: int) -> np.ndarray:
    """The controller step (admittance, valves, adaptation and IK) inside a real closed loop."""
    cores = make_cores(cfg)
    state, limits, p_prev, pending = cores.robot.reset(), initial_limits(cores.supervisor), None, None
    cores.supervisor.arm()
    times = np.empty(ticks, dtype=np.int64)
    clock, n = time.perf_counter_ns, 0
    for k in range(ticks + cfg.ft.tare_ticks + 2):
        t0 = clock()
        out = cores.controller.step(state, limits)
        dt_ns = clock() - t0
        if out.telemetry.running and n < ticks:
            times[n], n = dt_ns, n + 1
        p_plus = cores.estimator.step(out.telemetry)
        limits_k = cores.supervisor.step(k, SupervisorInputs(out.telemetry, state, p_prev))
        state = cores.robot.tick(pending, limits_k.lifecycle == Lifecycle.RUNNING, limits_k.veto)
        pending, limits, p_prev = out.speedj, limits_k, p_plus
    return times[:n]


def bench_core(args: argparse.Namespace) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        rows[f"controller tick ({env}, incl. IK)"] = percentiles_us(controller_tick_times(cfg, args.ticks))
    a, b = np.ones(3), np.full(3, 2.0)
    rows["reference: 20 numpy ops on 3-vectors"] = percentiles_us(
        time_calls(lambda: [a * b + a for _ in range(10)], args.ticks)
    )
    return {"target": "controller tick p50 <= 50 us (issue 2), <= 100 us incl. IK (issue 7)", "rows": rows}


def bench_sim(args: argparse.Namespace) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        t0 = time.perf_counter()
        res = run_inprocess(cfg)
        wall = time.perf_counter() - t0
        sim_s = res.summary["sim_time_s"]
        row = {"sim_time_s": sim_s, "wall_s": wall, "real_time_factor": sim_s / wall}
        rows[f"in-process pushing ({env})"] = row
    return {"target": "MuJoCo in-process real-time factor >= 10", "rows": rows}


BENCHES: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {"core": bench_core, "sim": bench_sim}


def markdown(name: str, result: dict[str, Any]) -> str:
    rows = result["rows"]
    cols = sorted({c for r in rows.values() for c in r})
    lines = [f"## {name}", "", f"Target: {result['target']}", "", "| measure | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]  # fmt: skip
    for label, r in rows.items():
        cells = [f"{r[c]:.3g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_benchmarks(which: list[str], out: Path, args: argparse.Namespace) -> int:
    unknown = [w for w in which if w not in BENCHES]
    if unknown:
        raise SystemExit(f"upaa bench: unknown benchmark {unknown[0]!r}; choose from {sorted(BENCHES)}")
    out.mkdir(parents=True, exist_ok=True)
    machine = {"python": platform.python_version(), "machine": platform.machine(), "cpus": _cpus()}
    for name in which:
        result = {"benchmark": name, "machine": machine, **BENCHES[name](args)}
        (out / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
        table = markdown(name, result)
        (out / f"{name}.md").write_text(table)
        print(table)
    return 0


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))
