"""`upaa bench sim`: the in-process pushing run's real-time factor and its tick beside the bare physics."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from upaa.services.bench.stats import row

PHYSICS_TICKS = 2000  # ticks of the bare physics, measured before and after the run
TICK_RATIO_TARGET = 2.5  # the in-process tick at most this many bare physics ticks


def physics_tick_us(cfg, ticks: int = PHYSICS_TICKS) -> float:
    """The median time [us] of one tick of the plant alone, no controller.

    MuJoCo: the same model and scene, `mj_step` over the tick's sub-steps (four at 0.5 ms), from the
    start pose with the box at rest on the table. The point mass: its own step, tracking a constant
    command (it has no physics below that)."""
    import numpy as np

    from upaa.services.robot.sim import make_plant

    plant = make_plant(cfg)
    plant.reset()
    dt, clock = cfg.robot.dt_s, time.perf_counter_ns
    times = np.empty(ticks, dtype=np.int64)
    if cfg.robot.env == "mujoco":
        import mujoco

        m, d = plant.model, plant.data
        n = max(1, math.ceil(dt / plant.h - 1e-9))  # as MujocoUr10ePlant.step rounds dt
        for k in range(ticks):
            t0 = clock()
            mujoco.mj_step(m, d, n)
            times[k] = clock() - t0
    else:
        qd = np.zeros(plant.n_joints)
        qd[cfg.task.axis] = cfg.task.speed
        for k in range(ticks):
            t0 = clock()
            plant.step(qd, dt, k * dt)
            times[k] = clock() - t0
    return float(np.median(times)) / 1e3


def measure(cfg) -> dict[str, float]:
    """The run's real-time factor and its median tick beside the median physics tick.

    Medians of per-tick times, so that a shared machine's preemptions (which the mean of a run
    would carry) do not decide the ratio; the real-time factor is the whole run's."""
    import numpy as np

    from upaa.services.runs.inprocess import run_inprocess

    before = physics_tick_us(cfg)
    stamps: list[int] = []
    w0 = time.perf_counter()
    res = run_inprocess(cfg, on_tick=lambda _k: stamps.append(time.perf_counter_ns()))
    wall = time.perf_counter() - w0
    physics = 0.5 * (before + physics_tick_us(cfg))
    tick = float(np.median(np.diff(stamps))) / 1e3
    return {
        "sim_time_s": res.summary["sim_time_s"],
        "wall_s": wall,
        "rtf": res.summary["sim_time_s"] / wall,
        "ticks": res.summary["ticks"],
        "tick_us": tick,
        "physics_tick_us": physics,
        "ratio": tick / physics,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    from upaa.common.config import load_config

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        d = details[env] = measure(cfg)
        rows.append(row(f"in-process pushing real-time factor ({env})", d["rtf"], "", None, "x"))
        rows.append(row(f"in-process tick p50 ({env})", d["tick_us"], "", None, "us"))
        physics = "mj_step x 4 sub-steps" if env == "mujoco" else "the plant's own step"
        rows.append(
            row(f"bare physics tick p50 ({env}: {physics})", d["physics_tick_us"], "reference", None, "us")
        )
        target, met = (
            (f"<= {TICK_RATIO_TARGET}", d["ratio"] <= TICK_RATIO_TARGET) if env == "mujoco" else ("", None)
        )
        rows.append(row(f"in-process tick / bare physics tick, p50s ({env})", d["ratio"], target, met))
    return {"rows": rows, "details": details}
