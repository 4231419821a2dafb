"""What every benchmark reports with: percentiles, table rows, timed calls, the machine and its load."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np


def percentiles_us(samples_ns: np.ndarray) -> dict[str, float]:
    import numpy as np

    us = np.asarray(samples_ns, dtype=float) / 1e3
    if not len(us):
        return {"n": 0}
    p50, p99, p999 = np.percentile(us, (50, 99, 99.9))
    return {
        "p50_us": float(p50),
        "p99_us": float(p99),
        "p99.9_us": float(p999),
        "max_us": float(np.max(us)),
        "n": int(len(us)),
    }


def row(measure: str, value: float | str, target: str = "", met: bool | None = None, unit: str = "") -> dict:
    return {"measure": measure, "value": value, "unit": unit, "target": target, "met": met}


def time_calls(fn: Callable[[], Any], n: int) -> np.ndarray:
    import numpy as np

    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def machine() -> dict[str, Any]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version

        zenoh_version = version("eclipse-zenoh")
    except Exception:  # noqa: BLE001 - only a label
        zenoh_version = "?"
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "eclipse-zenoh": zenoh_version,
        "machine": platform.machine(),
    }


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]
