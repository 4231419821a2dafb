"""The run summary (its fields are a contract other tools rely on), computed from a recorded series."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from upaa.common.config import ScenarioConfig
from upaa.services.runs.changes import changes, follow

LAST_WINDOW_S = 2.0


def summarize(
    data: dict[str, np.ndarray],
    axis: int,
    controller: str,
    scenario: str,
    dt: float,
    varying: ScenarioConfig,
) -> dict[str, Any]:
    """Every contract field (docs/architecture.md, "The run summary"); per-axis ones are the push axis'.

    varying: the scenario whose friction patches and mass steps are the run's changes."""
    run = data["running"] > 0.5
    if not np.any(run):
        raise ValueError("the run never reached RUNNING: nothing to summarize")
    t = data["t"]
    eps = np.abs(data["eps"][run, axis])
    last = run & (t >= t[run][-1] - LAST_WINDOW_S)
    box = data["box"][:, axis]
    followed = follow(data, changes(data, varying, axis), axis, dt)
    return {
        "controller": controller,
        "scenario": scenario,
        "ticks": int(len(t)),
        "running_ticks": int(np.sum(run)),
        "sim_time_s": float(len(t) * dt),
        "median_abs_eps": float(np.median(eps)),
        "p95_abs_eps": float(np.percentile(eps, 95)),
        "peak_requested_power_w": float(np.max(data["p"][run, axis])),
        "final_p_plus_w": float(data["p_plus"][-1, axis]),
        "mean_gamma_last_2s": float(np.mean(data["gamma"][last, axis])),
        "mean_p_plus_last_2s_w": float(np.mean(data["p_plus"][last, axis])),
        "mean_applied_power_last_2s_w": float(np.mean(data["applied_power_w"][last])),
        "max_kp": float(np.max(data["kp"][run, axis])),
        "max_w_ff_n": float(np.max(np.abs(data["w_ff"][run, axis]))),
        "box_travel_m": float(box[-1] - box[0]),
        "final_tracking_error_m": float(np.linalg.norm(data["x_err"][-1])),
        "tank_min_j": float(np.min(data["tank_energy_j"])),
        "vetoed": bool(np.any(data["vetoed"] > 0.5)),
        "p_plus_settle_s": [f.p_plus_settle_s for f in followed],
        "changes": [f._asdict() for f in followed],
    }


def veto_log(vetoes: list[tuple[int, str]], reset_ticks: list[int]) -> list[dict[str, Any]]:
    """The summary's `vetoes`: every latch as {tick, reason, reset_tick}, reset_tick the supervisor tick of
    the reset that cleared it (None while it still holds); vetoes and resets alternate."""
    return [
        {"tick": tick, "reason": reason, "reset_tick": reset_ticks[i] if i < len(reset_ticks) else None}
        for i, (tick, reason) in enumerate(vetoes)
    ]


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n")
