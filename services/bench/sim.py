"""`upaa bench sim`: the in-process pushing run's real-time factor and its tick beside the bare physics."""

from __future__ import annotations

import argparse
import time
from typing import Any

from upaa.services.bench.stats import row

PHYSICS_TICKS = 2000  # ticks of the physics at rest, measured before and after the run
BLOCK_TICKS = 250  # the reference replays the run's ticks in blocks of this many (0.5 s of the run)
TICK_RATIO_TARGET = 2.5  # the in-process tick at most this many bare physics ticks
# The tick's parts, each a core's step: (name, the core's attribute in Cores, its step method)
PARTS = (("controller", "controller", "step"), ("estimator", "estimator", "step"),
         ("supervisor", "supervisor", "step"), ("robot core and plant", "robot", "tick"))  # fmt: skip


def rest_physics_tick_us(cfg, ticks: int = PHYSICS_TICKS) -> float:
    """MuJoCo: the median time [us] of `mj_step` over a tick's sub-steps (four at 0.5 ms) from the start
    pose with the box at rest on the table, no controller. As many contacts as a push, but the
    warm-started solver converges in about one iteration instead of two or three, so less work than
    a push: a diagnostic (the reference is BesideTheRun's replay)."""
    import mujoco
    import numpy as np

    from upaa.services.robot.sim import make_plant

    plant = make_plant(cfg)
    plant.reset()
    m, d, n, clock = plant.model, plant.data, plant.substeps(cfg.robot.dt_s), time.perf_counter_ns
    times = np.empty(ticks, dtype=np.int64)
    for k in range(ticks):
        t0 = clock()
        mujoco.mj_step(m, d, n)
        times[k] = clock() - t0
    return float(np.median(times)) / 1e3


class BesideTheRun:
    """The reference, timed beside the run it is the reference of: every BLOCK_TICKS ticks the run
    pauses (in its on_tick hook, not in a timed tick) while a second plant replays those ticks.

    The host's speed drifts over seconds here (the numpy reference of `bench core` doubles between
    runs), and a reference timed after the run met another phase than the run did: the ratio swung
    2.8-4.1x between invocations of the same code. Block by block, subject and reference share each
    phase.

    MuJoCo: each tick's ctrl and xfrc_applied, as the run's plant stepped with them, are set on a
    fresh plant, and only `mj_step` over the tick's sub-steps is timed (then the plant's anti-windup
    window, as its step does): the physics of the very push (contacts, solver iterations), hot. The
    replayed box must follow the run's (stray_m, 0: the same physics to the bit). The point mass: the
    plant's own step, timed, on the command the run's plant was given."""

    def __init__(self, cfg) -> None:
        from upaa.services.robot.sim import make_plant

        self.cfg, self.plant, self.clock = cfg, make_plant(cfg), time.perf_counter_ns
        self.plant.reset()
        self.mujoco = cfg.robot.env == "mujoco"
        self.run_plant = self.robot = None
        self.pending: list = []  # the block's ticks not replayed yet
        self.times: list[int] = []  # per replayed tick [ns]
        self.starts: list[int] = []  # per run tick: when its hook began, and ended [ns]
        self.ends: list[int] = []
        self.stray_m = 0.0  # the replayed box's largest stray from the run's [m]
        self.box_run: list = []  # MuJoCo: the run's box, tick by tick

    def instrument(self, cores) -> None:
        self.robot, self.run_plant = cores.robot, cores.robot.plant

    def on_tick(self, _k: int) -> None:
        t_in = self.clock()
        if self.mujoco:
            d = self.run_plant.data
            self.pending.append((d.ctrl.copy(), d.xfrc_applied.copy()))
            self.box_run.append(d.qpos[6:9].copy())  # the box at the state this tick made
        else:
            self.pending.append((self.robot.qd_cmd.copy(), (self.robot.seq - 1) * self.robot.dt))
        if len(self.pending) >= BLOCK_TICKS:
            self.replay()
        self.starts.append(t_in)
        self.ends.append(self.clock())

    def replay(self) -> None:
        """The pending ticks on the reference plant, each timed."""
        import numpy as np

        plant, clock, dt = self.plant, self.clock, self.cfg.robot.dt_s
        if self.mujoco:
            import mujoco

            m, d, n = plant.model, plant.data, plant.substeps(dt)
            k0 = len(self.times)
            for i, (ctrl, push) in enumerate(self.pending):
                d.ctrl[:], d.xfrc_applied[:] = ctrl, push
                t0 = clock()
                mujoco.mj_step(m, d, n)
                self.times.append(clock() - t0)
                plant.window_reference()  # as the plant's step does after its sub-steps
                stray = float(np.abs(d.qpos[6:9] - self.box_run[k0 + i]).max())
                self.stray_m = max(self.stray_m, stray)
        else:
            for qd, t in self.pending:
                t0 = clock()
                plant.step(qd, dt, t)
                self.times.append(clock() - t0)
        self.pending.clear()

    def tick_us(self) -> float:
        """The run's median tick [us]: from the end of one tick's hook to the start of the next's."""
        import numpy as np

        return float(np.median(np.subtract(self.starts[1:], self.ends[:-1]))) / 1e3

    def hook_s(self) -> float:
        """The time the run spent in this hook [s] (the replay and its recording), which is no tick's."""
        import numpy as np

        return float(np.subtract(self.ends, self.starts).sum()) / 1e9

    def physics_tick_us(self) -> float:
        """The reference: the median replayed tick [us]."""
        import numpy as np

        return float(np.median(self.times)) / 1e3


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
    """The run's real-time factor and its median tick beside the median physics tick, timed beside it.

    Medians of per-tick times, so that a shared machine's preemptions (which the mean of a run
    would carry) do not decide the ratio; the real-time factor is the whole run's, less the time the
    run paused for the reference. The reference is the replayed push on MuJoCo and the plant's own
    step on the point mass (BesideTheRun)."""
    from upaa.services.runs.inprocess import run_inprocess

    before = rest_physics_tick_us(cfg) if cfg.robot.env == "mujoco" else 0.0
    beside = BesideTheRun(cfg)
    w0 = time.perf_counter()
    res = run_inprocess(cfg, on_tick=beside.on_tick, instrument=beside.instrument)
    wall = time.perf_counter() - w0 - beside.hook_s()
    beside.replay()  # the last block
    out = {
        "sim_time_s": res.summary["sim_time_s"],
        "wall_s": wall,
        "rtf": res.summary["sim_time_s"] / wall,
        "ticks": res.summary["ticks"],
        "tick_us": beside.tick_us(),
        "physics_tick_us": beside.physics_tick_us(),
        "replayed_ticks": len(beside.times),  # the reference replayed every tick of the run
    }
    if cfg.robot.env == "mujoco":
        out["physics_rest_tick_us"] = 0.5 * (before + rest_physics_tick_us(cfg))
        out["replay_stray_m"] = beside.stray_m
    out["ratio"] = out["tick_us"] / out["physics_tick_us"]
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
            physics = "the plant's own step, the run's commands replayed"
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
