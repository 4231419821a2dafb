"""`upaa bench sim`: the in-process pushing run's real-time factor."""

from __future__ import annotations

import argparse
import time
from typing import Any

from upaa.services.bench.stats import row


def run(args: argparse.Namespace) -> dict[str, Any]:
    from upaa.common.config import load_config
    from upaa.services.runs.inprocess import run_inprocess

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        t0 = time.perf_counter()
        res = run_inprocess(cfg)
        wall = time.perf_counter() - t0
        rtf = res.summary["sim_time_s"] / wall
        target = ">= 10 (earlier bench target)" if env == "mujoco" else ""
        rows.append(
            row(
                f"in-process pushing real-time factor ({env})",
                rtf,
                target,
                rtf >= 10 if env == "mujoco" else None,
                "x",
            )
        )
        details[env] = {"sim_time_s": res.summary["sim_time_s"], "wall_s": wall, "rtf": rtf}
    return {"rows": rows, "details": details}
