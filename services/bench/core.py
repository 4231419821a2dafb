"""`upaa bench core`: the controller step in a closed loop, beside a numpy reference, and its wire costs."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from upaa.services.bench.stats import percentiles_us, row, time_calls

if TYPE_CHECKING:
    import numpy as np

REFERENCE_EVERY = 100  # timed controller steps between blocks of the reference
REFERENCE_CALLS = 100  # reference calls in each block


def reference_calls() -> Callable[[], Any]:
    """The load-independent reference: 20 numpy operations on 3-vectors, one call."""
    import numpy as np

    a, b = np.ones(3), np.full(3, 2.0)
    return lambda: [a * b + a for _ in range(10)]


def controller_tick_times(cfg, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """The controller step (admittance, valves, adaptation and IK) inside a real closed loop, and the
    numpy reference timed beside it: REFERENCE_CALLS calls after every REFERENCE_EVERY timed steps.

    The host's speed drifts over seconds here, so a reference timed before or after the loop met
    another phase than the step did (one invocation's three references were 18.7, 24.2 and 19.4 us).
    Beside it, both share each phase. The first block runs untimed, before the loop (a VM's first
    calls can be twice as slow, which would flatter the ratio)."""
    import numpy as np

    from upaa.common.tick import initial_limits
    from upaa.common.wire.messages import Lifecycle
    from upaa.services.runs.inprocess import make_cores
    from upaa.services.supervisor.core import SupervisorInputs

    cores = make_cores(cfg)
    state, limits, p_prev, pending = cores.robot.reset(), initial_limits(cfg), None, None
    cores.supervisor.arm()
    times = np.empty(ticks, dtype=np.int64)
    reference, refs = reference_calls(), []
    time_calls(reference, REFERENCE_CALLS)
    clock, n = time.perf_counter_ns, 0
    for k in range(ticks + cfg.ft.tare_ticks + 2):
        t0 = clock()
        out = cores.controller.step(state, limits)
        dt_ns = clock() - t0
        if out.telemetry.running and n < ticks:
            times[n], n = dt_ns, n + 1
            if n % REFERENCE_EVERY == 0:
                refs.append(time_calls(reference, REFERENCE_CALLS))
        p_plus = cores.estimator.step(out.telemetry)
        limits_k = cores.supervisor.step(k, SupervisorInputs(out.telemetry, state, p_prev))
        state = cores.robot.tick(pending, limits_k.lifecycle == Lifecycle.RUNNING, limits_k.veto)
        pending, limits, p_prev = out.speedj, limits_k, p_plus
    if not refs:  # fewer timed steps than a block: one after them
        refs.append(time_calls(reference, REFERENCE_CALLS))
    return times[:n], np.concatenate(refs)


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
    from upaa.common.config import load_config

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        step_ns, reference_ns = controller_tick_times(cfg, args.ticks)
        s, ref = percentiles_us(step_ns), percentiles_us(reference_ns)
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
        label = f"reference: 20 numpy ops on 3-vectors p50 ({env}, beside the step)"
        rows.append(row(label, ref["p50_us"], "reference", unit="us"))
        wire = wire_times(cfg, min(args.ticks, 5000))
        for label, w in wire.items():
            rows.append(row(f"{label} p50 ({env})", w["p50_us"], "diagnostic", unit="us"))
        details[env] = {"tick": s, "reference": ref, "wire": wire}
    return {"rows": rows, "details": details}
