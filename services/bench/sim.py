"""`upaa bench sim`: the in-process pushing run's real-time factor and its tick beside the bare physics."""

from __future__ import annotations

import argparse
import time
from typing import Any

from upaa.services.bench.stats import row

PHYSICS_TICKS = 2000  # ticks of the physics at rest, measured before and after the run
TICK_RATIO_TARGET = 2.5  # the in-process tick at most this many bare physics ticks
# The tick's parts, each a core's step: (name, the core's attribute in Cores, its step method)
PARTS = (("controller", "controller", "step"), ("estimator", "estimator", "step"),
         ("supervisor", "supervisor", "step"), ("robot core and plant", "robot", "tick"))  # fmt: skip


def physics_tick_us(cfg, ticks: int = PHYSICS_TICKS) -> float:
    """The median time [us] of one tick of the plant alone, no controller, holding still.

    MuJoCo: the same model and scene, `mj_step` over the tick's sub-steps (four at 0.5 ms), from the
    start pose with the box at rest on the table: as many contacts as a push, but the warm-started
    solver converges in about one iteration instead of two or three, so less work than a push (a
    diagnostic; the reference is replayed_physics). The point mass: its own step, tracking a constant
    command (it has no physics below)."""
    import numpy as np

    from upaa.services.robot.sim import make_plant

    plant = make_plant(cfg)
    plant.reset()
    dt, clock = cfg.robot.dt_s, time.perf_counter_ns
    times = np.empty(ticks, dtype=np.int64)
    if cfg.robot.env == "mujoco":
        import mujoco

        m, d, n = plant.model, plant.data, plant.substeps(dt)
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


def replayed_physics(cfg) -> tuple[float, float]:
    """MuJoCo: (the median time [us] of `mj_step` over a tick's sub-steps, replaying the pushing run's
    own commands tick by tick with no controller, how far the replayed box strays from the run's [m]).

    The run is repeated untimed to record each tick's ctrl and xfrc_applied; the replay sets them on
    a fresh plant and times only `mj_step`, so it does the physics of the very push (contacts,
    solver iterations) the in-process tick does. A stray of 0 shows that it did."""
    import mujoco
    import numpy as np

    from upaa.services.robot.sim import make_plant
    from upaa.services.robot.sim.mujoco_plant import latest_plant
    from upaa.services.runs.inprocess import run_inprocess

    ctrls, pushes = [], []

    def record(_k: int) -> None:
        d = latest_plant().data
        ctrls.append(d.ctrl.copy())
        pushes.append(d.xfrc_applied.copy())

    box_run = run_inprocess(cfg, on_tick=record).series["box"]  # row k: the box at state(k)
    plant = make_plant(cfg)
    plant.reset()
    m, d, n, clock = plant.model, plant.data, plant.substeps(cfg.robot.dt_s), time.perf_counter_ns
    times = np.empty(len(ctrls), dtype=np.int64)
    box = np.empty((len(ctrls), 3))
    for k, (ctrl, push) in enumerate(zip(ctrls, pushes, strict=True)):
        d.ctrl[:], d.xfrc_applied[:] = ctrl, push
        t0 = clock()
        mujoco.mj_step(m, d, n)
        times[k] = clock() - t0
        plant.window_reference()  # as the plant's step does after its sub-steps
        box[k] = d.qpos[6:9]  # the box at state(k + 1)
    stray_m = float(np.abs(box[:-1] - box_run[1:]).max()) if len(box) > 1 else 0.0
    return float(np.median(times)) / 1e3, stray_m


def tick_parts_us(cfg) -> dict[str, float]:
    """Where the in-process tick's time goes: the p50 [us] of each core's step in a second run, each
    step wrapped by a timer (one adds about 0.3 us to the tick, 0.1 us of it inside the part it
    times), and of the rest of each tick (the runner, the F/T input, the series): the tick less its
    parts, tick by tick."""
    import numpy as np

    from upaa.services.runs.inprocess import run_inprocess

    clock = time.perf_counter_ns
    times: dict[str, list[int]] = {name: [] for name, _, _ in PARTS}

    def timed(step, out: list[int]):
        def call(*args):
            t0 = clock()
            result = step(*args)
            out.append(clock() - t0)
            return result

        return call

    def instrument(cores) -> None:
        for name, core, method in PARTS:
            obj = getattr(cores, core)
            setattr(obj, method, timed(getattr(obj, method), times[name]))

    stamps: list[int] = []
    run_inprocess(cfg, on_tick=lambda _k: stamps.append(clock()), instrument=instrument)
    parts = {name: np.asarray(v, dtype=np.int64) for name, v in times.items()}
    # stamps[k] follows tick k's robot step: stamps[k + 1] - stamps[k] is tick k + 1, all its parts
    rest = np.diff(stamps) - sum(v[1 : len(stamps)] for v in parts.values())
    out = {name: float(np.median(v)) / 1e3 for name, v in parts.items()}
    out["rest of the tick"] = float(np.median(rest)) / 1e3
    return out


def measure(cfg) -> dict[str, Any]:
    """The run's real-time factor and its median tick beside the median physics tick.

    Medians of per-tick times, so that a shared machine's preemptions (which the mean of a run
    would carry) do not decide the ratio; the real-time factor is the whole run's. The reference is
    the replayed push on MuJoCo and the plant's own step on the point mass."""
    import numpy as np

    from upaa.services.runs.inprocess import run_inprocess

    before = physics_tick_us(cfg)
    stamps: list[int] = []
    w0 = time.perf_counter()
    res = run_inprocess(cfg, on_tick=lambda _k: stamps.append(time.perf_counter_ns()))
    wall = time.perf_counter() - w0
    rest = 0.5 * (before + physics_tick_us(cfg))
    tick = float(np.median(np.diff(stamps))) / 1e3
    out = {
        "sim_time_s": res.summary["sim_time_s"],
        "wall_s": wall,
        "rtf": res.summary["sim_time_s"] / wall,
        "ticks": res.summary["ticks"],
        "tick_us": tick,
    }
    if cfg.robot.env == "mujoco":
        out["physics_rest_tick_us"] = rest
        out["physics_tick_us"], out["replay_stray_m"] = replayed_physics(cfg)
    else:
        out["physics_tick_us"] = rest
    out["ratio"] = tick / out["physics_tick_us"]
    out["parts_us"] = tick_parts_us(cfg)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from upaa.common.config import load_config

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        d = details[env] = measure(cfg)
        rows.append(row(f"in-process pushing real-time factor ({env})", d["rtf"], "", None, "x"))
        rows.append(row(f"in-process tick p50 ({env})", d["tick_us"], "", None, "us"))
        if env == "mujoco":
            physics = "mj_step x 4 sub-steps, the run's commands replayed"
            rest = "bare physics tick p50 (mujoco: from the start pose, the box at rest)"
            rows.append(row(rest, d["physics_rest_tick_us"], "diagnostic", None, "us"))
            stray = d["replay_stray_m"]
            rows.append(row("replayed box's largest stray from the run's", stray, "0", stray == 0.0, "m"))
        else:
            physics = "the plant's own step"
        rows.append(
            row(f"bare physics tick p50 ({env}: {physics})", d["physics_tick_us"], "reference", None, "us")
        )
        target, met = (
            (f"<= {TICK_RATIO_TARGET}", d["ratio"] <= TICK_RATIO_TARGET) if env == "mujoco" else ("", None)
        )
        rows.append(row(f"in-process tick / bare physics tick, p50s ({env})", d["ratio"], target, met))
        for name, us in d["parts_us"].items():
            label = f"tick part p50, {name} ({env}; a second, timed run)"
            rows.append(row(label, us, "diagnostic", unit="us"))
    return {"rows": rows, "details": details}
