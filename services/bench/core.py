"""`upaa bench core`: the controller step in a closed loop, beside a numpy reference, and its wire costs."""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING, Any

from upaa.services.bench.stats import percentiles_us, row, time_calls

if TYPE_CHECKING:
    import numpy as np


def controller_tick_times(cfg, ticks: int) -> np.ndarray:
    """The controller step (admittance, valves, adaptation and IK) inside a real closed loop."""
    import numpy as np

    from upaa.common.tick import initial_limits
    from upaa.common.wire.messages import Lifecycle
    from upaa.services.runs.inprocess import make_cores
    from upaa.services.supervisor.core import SupervisorInputs

    cores = make_cores(cfg)
    state, limits, p_prev, pending = cores.robot.reset(), initial_limits(cfg), None, None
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


def wire_times(cfg, n: int) -> dict[str, dict[str, float]]:
    """What the controller process adds around the step: decode state(k), encode speedj and telemetry."""
    from upaa.common.tick import initial_limits
    from upaa.common.wire import codec
    from upaa.common.wire.messages import RobotState
    from upaa.services.runs.inprocess import make_cores

    cores = make_cores(cfg)
    state = cores.robot.reset()
    out = cores.controller.step(state, initial_limits(cfg))
    raw = codec.encode(state)
    return {
        "decode state(k)": percentiles_us(
            time_calls(lambda: codec.decode(RobotState, raw, n=len(state.actual_q)), n)
        ),
        "encode speedj(k)": percentiles_us(time_calls(lambda: codec.encode(out.speedj), n)),
        "encode telemetry(k)": percentiles_us(time_calls(lambda: codec.encode(out.telemetry), n)),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    from upaa.common.config import load_config

    rows, details = [], {}
    a, b = np.ones(3), np.full(3, 2.0)
    envs = ("pointmass", "mujoco")

    def reference() -> dict[str, float]:
        return percentiles_us(time_calls(lambda: [a * b + a for _ in range(10)], args.ticks))

    subjects, refs = {}, []
    for env in envs:  # the reference before, between and after the two subjects
        refs.append(reference())
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        subjects[env] = (cfg, percentiles_us(controller_tick_times(cfg, args.ticks)))
    refs.append(reference())
    # the fastest of the three: a VM's first calls can be twice as slow, which would flatter the ratio
    ref = min(refs, key=lambda r: r["p50_us"])
    for env in envs:
        cfg, s = subjects[env]
        rows.append(
            row(f"controller tick incl. IK p50 ({env})", s["p50_us"], "<= 100", s["p50_us"] <= 100, "us")
        )
        rows.append(row(f"controller tick incl. IK p99 ({env})", s["p99_us"], "", unit="us"))
        ratio = s["p50_us"] / ref["p50_us"]
        rows.append(
            row(
                f"controller tick p50 / numpy reference p50 ({env})",
                ratio,
                "<= 4 (load-independent)",
                ratio <= 4,
            )
        )
        wire = wire_times(cfg, min(args.ticks, 5000))
        for label, w in wire.items():
            rows.append(row(f"{label} p50 ({env})", w["p50_us"], "diagnostic", unit="us"))
        details[env] = {"tick": s, "wire": wire}
    rows.append(row("reference: 20 numpy ops on 3-vectors p50", ref["p50_us"], "reference", unit="us"))
    details["reference"] = {**ref, "p50_us_of_each_run": [r["p50_us"] for r in refs]}
    return {"rows": rows, "details": details}
