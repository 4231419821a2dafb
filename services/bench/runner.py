"""The benchmarks by name, and the JSON and markdown files `upaa bench` writes for each."""

from __future__ import annotations

import argparse
import json
import time
from importlib import import_module
from pathlib import Path
from typing import Any

from upaa.services.bench.stats import load, machine  # light: numpy is imported where it is used

# modules of upaa.services.bench; LONG ones (20 minutes by default) run only when named
BENCH_NAMES = ("transport", "loop", "lockstep", "core", "sim", "host", "soak")
LONG = ("soak",)


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.0f}"
    return str(v)


def markdown(name: str, result: dict[str, Any]) -> str:
    mach, lo = result["machine"], result["load"]
    lines = [
        f"## {name}",
        "",
        f"{mach['cpu']}, {mach['cores_usable']} cores, Linux {mach['kernel']}, Python {mach['python']}, "
        f"eclipse-zenoh {mach['eclipse-zenoh']}; load average (1, 5, 15 min) before {lo['before']}, "
        f"after {lo['after']}; {result['wall_s']:.0f} s.",
        "",
        "| measure | value | unit | target | met |",
        "|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        met = {True: "yes", False: "**no**", None: ""}[r["met"]]
        lines.append(f"| {r['measure']} | {_cell(r['value'])} | {r['unit']} | {r['target']} | {met} |")
    return "\n".join(lines) + "\n"


def run_benchmarks(which: list[str], out: Path, args: argparse.Namespace) -> int:
    which = list(which) or [n for n in BENCH_NAMES if n not in LONG]
    unknown = [w for w in which if w not in BENCH_NAMES]
    if unknown:
        raise SystemExit(f"upaa bench: unknown benchmark {unknown[0]!r}; choose from {list(BENCH_NAMES)}")
    out.mkdir(parents=True, exist_ok=True)
    mach = machine()
    for name in which:
        before, t0 = load(), time.monotonic()
        body = import_module(f"upaa.services.bench.{name}").run(args)
        result = {
            "benchmark": name,
            "machine": mach,
            "load": {"before": before, "after": load()},
            "wall_s": time.monotonic() - t0,
            **body,
        }
        (out / f"{name}.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
        table = markdown(name, result)
        (out / f"{name}.md").write_text(table)
        print(table, flush=True)
    return 0
