"""The in-process runner: the four step cores in the distributed system's order and lags."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from upaa.common import faults
from upaa.common.config import Config, ConfigError
from upaa.common.law.reference import nominal_duration_s
from upaa.common.tick import initial_limits
from upaa.common.wire.codec import encode
from upaa.common.wire.messages import Lifecycle
from upaa.services.controller.core import ControllerCore
from upaa.services.controller.ft_source import HeldWrench, RtdeFtSource
from upaa.services.estimator.core import EstimatorCore
from upaa.services.robot.core import RtdeCore
from upaa.services.robot.sim import make_plant
from upaa.services.runs.series import Series
from upaa.services.runs.summary import summarize, veto_log
from upaa.services.supervisor.core import SupervisorCore, SupervisorInputs

Progress = Callable[[int, int, dict[str, float]], None]


@dataclass(frozen=True)
class RunResult:
    summary: dict[str, Any]
    series: dict[str, np.ndarray]
    digests: tuple[str, ...] = ()  # per tick: sha256 of the telemetry message as sent on the wire


@dataclass
class Cores:
    """The four step cores of one system, wired as the processes would be."""

    robot: RtdeCore
    controller: ControllerCore
    estimator: EstimatorCore
    supervisor: SupervisorCore


def make_cores(cfg: Config) -> Cores:
    return Cores(
        robot=RtdeCore(make_plant(cfg), cfg),
        controller=ControllerCore.for_robot(cfg),
        estimator=EstimatorCore(cfg),
        supervisor=SupervisorCore(cfg),
    )


def max_ticks(cfg: Config) -> int:
    run_s = nominal_duration_s(cfg.task) * cfg.task.timeout_factor
    return cfg.ft.tare_ticks + 2 + math.ceil(run_s / cfg.robot.dt_s)


def run_inprocess(
    cfg: Config,
    progress: Progress | None = None,
    on_tick: Callable[[int], None] | None = None,
    record_digests: bool = False,
    resets: frozenset[int] = frozenset(),
    after_veto_s: float = 0.0,
    instrument: Callable[[Cores], None] | None = None,
) -> RunResult:
    """Tick k: controller(state(k), limits(k-1)) -> speedj(k), telemetry(k); estimator -> p_plus(k);
    supervisor(telemetry(k), state(k), p_plus(k-1)) -> limits(k); robot applies speedj(k-1) over
    [t(k), t(k+1)) gated by limits(k), so speedj(k) acts over [t(k+1), t(k+2)).

    resets: the ticks at which an operator's reset reaches the supervisor (`upaa reset`). The run ends
    at the first veto, or after_veto_s later (to see the stop, and a reset refused or granted).
    instrument: called with the cores before the first tick (`upaa bench sim` times their steps)."""
    if faults.schedule(cfg.scenario.faults, "ft.silent"):
        raise ConfigError("ft.silent needs the CAN F/T sensor, which only `upaa up` runs")
    cores = make_cores(cfg)
    if instrument is not None:
        instrument(cores)
    after_ticks = round(after_veto_s / cfg.robot.dt_s)
    n_max = max_ticks(cfg) + after_ticks
    series = Series(n_max)
    state = cores.robot.reset()
    limits_prev = initial_limits(cfg)
    p_plus_prev = None
    pending = None
    digests: list[str] | None = [] if record_digests else None
    ft = HeldWrench(RtdeFtSource(cfg.ft.timeout_ms))  # the controller shell's F/T input (ft.source = "rtde")
    cores.supervisor.arm()
    duration_s = nominal_duration_s(cfg.task)
    for k in range(n_max):
        measured, ft_stale = ft.measured(state, state.timestamp)
        out = cores.controller.step(measured, limits_prev, ft_stale)
        p_plus = cores.estimator.step(out.telemetry)
        inputs = SupervisorInputs(out.telemetry, state, p_plus_prev, reset=k in resets)
        limits = cores.supervisor.step(k, inputs)
        series.record(out.telemetry, limits_prev, state, cores.robot.reading.box_pos)
        if digests is not None:
            digests.append(hashlib.sha256(encode(out.telemetry)).hexdigest()[:16])
        enabled = limits.lifecycle == Lifecycle.RUNNING
        if not limits.veto and cores.robot.protective:  # after a reset, as the robot shell's gate does
            cores.robot.unlock_protective_stop()  # refused for 5 s after the stop, as on a UR
        state = cores.robot.tick(pending, enabled, limits.veto)
        if on_tick is not None:
            on_tick(k)  # e.g. the viewer and frame writer (services/robot/sim/viewer.py)
        pending, limits_prev, p_plus_prev = out.speedj, limits, p_plus
        if progress is not None and k % 500 == 0:
            p_axis = float(limits.p_plus_w[cfg.task.axis])
            progress(
                k, n_max, {"tau_s": cores.controller.tau, "p_plus_w": p_axis, "tank_j": limits.tank_energy_j}
            )
        vetoes = cores.supervisor.vetoes
        if cores.controller.tau >= duration_s or (vetoes and k >= vetoes[0][0] + after_ticks):
            break
    data = series.data()
    summary = summarize(
        data, cfg.task.axis, cfg.controller.kind, cfg.scenario.name, cfg.robot.dt_s, cfg.scenario
    )
    first_veto = cores.supervisor.vetoes[0] if cores.supervisor.vetoes else (-1, "")
    summary["vetoed"] = summary["vetoed"] or first_veto[0] >= 0  # the veto tick ends the run
    summary["veto_tick"], summary["veto_reason"] = first_veto
    summary["veto_robot_tick"] = first_veto[0]  # in process the supervisor's tick is the robot's
    summary["vetoes"] = veto_log(cores.supervisor.vetoes, cores.supervisor.reset_ticks)
    summary.update(cores.supervisor.holds.totals(cores.supervisor.now_s)._asdict())
    if digests is not None:
        summary["telemetry_sha256"] = telemetry_sha256(digests)
    return RunResult(summary, data, tuple(digests or ()))


def telemetry_sha256(digests: tuple[str, ...] | list[str]) -> str:
    """One hash of a whole run: sha256 over every tick's telemetry digest, in tick order. Equal for two
    runs exactly when every tick's telemetry is, bit for bit (first_divergence finds where not)."""
    return hashlib.sha256("".join(digests).encode()).hexdigest()


def first_divergence(a: tuple[str, ...], b: tuple[str, ...]) -> int | None:
    """The first tick whose telemetry differs between two runs (None if they agree)."""
    for k, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return k
    return None if len(a) == len(b) else min(len(a), len(b))
