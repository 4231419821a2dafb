"""`upaa bench loop`: a realtime distributed run's end-to-end latency beside the transport floor."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from upaa.services.bench.stats import load, row
from upaa.services.bench.transport import settings, tag, transport_probe
from upaa.services.shell.procstat import cpu_seconds

LOOP_SETS = (  # a long straight push on the point mass: >= 60 s of RUNNING, no veto, no early end
    "task.back_and_forth=false",
    "supervisor.workspace_max=[1.6, 10.0, 1.5]",
    "tank.initial_j=300",
    "tank.t_max_j=400",
)


def loop_config(args: argparse.Namespace):
    from upaa.common.config import load_config

    speed = 0.1
    sets = [f'robot.env="{args.loop_env}"', *LOOP_SETS, f"task.speed={speed}"]
    if args.loop_env == "pointmass":
        sets.append(f"task.distance={speed * args.loop_s:.3f}")
    else:  # the arm reaches less than a metre: back and forth over the table for loop_s
        sets += ["task.back_and_forth=true", "task.distance=0.4", f"task.duration_s={args.loop_s}"]
    return load_config(args.config, [*sets, *args.sets])


def _low_fifo() -> None:
    """py-spy itself at SCHED_FIFO 5: above ordinary load, below every service (else it gets no samples)."""
    with contextlib.suppress(PermissionError, OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))


def pyspy(pid: int, out: Path, seconds: float) -> subprocess.Popen | None:
    """py-spy (if installed) sampling a process without stopping it, as raw collapsed stacks."""
    exe = Path(sys.executable).with_name("py-spy")
    if not exe.exists():
        return None
    cmd = [
        str(exe),
        "record",
        "--nonblocking",
        "-r",
        "500",
        "-d",
        str(int(seconds)),
        "-f",
        "raw",
        "-o",
        str(out),
        "-p",
        str(pid),
    ]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=_low_fifo,
    )


HOT = {"controller": "on_state", "robot": "run_realtime"}  # the stacks that are the hot path
IDLE = ("Deadline.wait", "Event.wait", "Condition.wait")


def top_frames(collapsed: Path, within: str = "", n: int = 15) -> list[tuple[str, float]]:
    """Self time by function, as shares of the samples whose stack passes through `within` (not idle)."""
    self_count: dict[str, int] = {}
    total = 0
    for line in collapsed.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit() or (within and within not in stack):
            continue
        leaf = stack.split(";")[-1]
        if any(leaf.startswith(idle) for idle in IDLE):
            continue
        leaf = leaf.split(" (", 1)[0] + " (" + leaf.rsplit("/", 1)[-1] if "/" in leaf else leaf
        self_count[leaf] = self_count.get(leaf, 0) + int(count)
        total += int(count)
    ranked = sorted(self_count.items(), key=lambda kv: -kv[1])[:n]
    return [
        (f"{name} [{total} samples]" if i == 0 else name, round(100.0 * c / max(total, 1), 1))
        for i, (name, c) in enumerate(ranked)
    ]


def start_view(endpoint: str, workdir: Path):
    """`upaa view` as its own process, as a person would run it, serving a web viewer on free ports."""
    from upaa.services.runs.children import spawn, wait_for_line

    child = spawn("view", ["view", "--router", endpoint, "--web-port", "0", "--grpc-port", "0"], workdir)
    wait_for_line(child, "upaa view: showing", 300.0)  # rerun's import is slow on busy cores
    return child


def view_stats(child) -> dict[str, Any]:
    """What the view showed: its summary line, after SIGINT."""
    child.stop(15.0)
    lines = [line for line in child.log_path.read_text().splitlines() if line.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


def loop_run(cfg, lowlatency: bool, profile_dir: Path | None = None, view: bool = False) -> dict[str, Any]:
    """One realtime distributed run: the robot's latency figures, the controller's, CPU per process.

    With profile_dir, py-spy samples the controller and the robot for 20 s (the run is then perturbed).
    With view, `upaa view` watches it from its own process, joined before the services start."""
    from upaa.common.wire.keys import SERVICES
    from upaa.services.runs.distributed import System

    viewers: list[Any] = []
    workdir = tempfile.TemporaryDirectory(prefix="upaa-bench-view-")
    on_router = (lambda ep: viewers.append(start_view(ep, Path(workdir.name)))) if view else None
    with workdir, System(cfg, "realtime", lowlatency, on_router=on_router) as system:
        pids = {n: system.child(n).proc.pid for n in ("router", *SERVICES)}
        pids["recorder (bench process)"] = os.getpid()
        if viewers:
            pids["view"] = viewers[0].proc.pid
        first: dict[str, Any] = {}

        spies: dict[str, tuple[subprocess.Popen | None, Path]] = {}

        def progress(k: int, n_max: int, fields: dict[str, float]) -> None:
            if not first:  # the CPU window opens at the first telemetry
                first.update(t=time.monotonic(), cpu={n: cpu_seconds(p) for n, p in pids.items()})
                for name in ("controller", "robot") if profile_dir else ():
                    out = profile_dir / f"loop_{name}.pyspy.txt"
                    spies[name] = (pyspy(pids[name], out, 20), out)

        t_start = time.monotonic()
        end = system.wait_for_end(progress)
        t1, cpu1 = time.monotonic(), {n: cpu_seconds(p) for n, p in pids.items()}
        profiles = {}
        for name, (spy, out) in spies.items():
            if spy is not None:
                try:
                    spy.wait(30)
                except subprocess.TimeoutExpired:
                    os.killpg(spy.pid, 9)
                profiles[name] = top_frames(out, HOT[name]) if out.exists() else []
        robot, controller = system.status("robot", 3.0), system.status("controller", 3.0)
        result = system.result(end)
        shown = view_stats(viewers[0]) if viewers else {}
    wall = t1 - first.get("t", t_start)
    cpu = {n: 100.0 * (cpu1[n] - first["cpu"][n]) / wall for n in pids} if first else {}
    m = robot.metrics if robot else {}
    s = result.summary
    return {
        "lowlatency": lowlatency,
        "view": view,
        "view_shown": shown,
        "robot": m,
        "controller": controller.metrics if controller else {},
        "cpu_percent": cpu,
        "wall_s": wall,
        "sim_time_s": s["sim_time_s"],
        "ticks": s["ticks"],
        "vetoed": bool(s["vetoed"]),
        "veto_reason": s.get("veto_reason", ""),
        "deadline_miss_ratio": s["deadline_miss_ratio"],
        "box_travel_m": s["box_travel_m"],
        "profiles": profiles,
    }


def miss_ratio(run: dict[str, Any]) -> float:
    """The run's deadline miss ratio; NaN if the robot did not answer its status query (None)."""
    miss = run["deadline_miss_ratio"]
    return float("nan") if miss is None else miss


def loop_rows(run: dict[str, Any], floor: dict[str, Any], min_s: float) -> list[dict]:
    m, c, name = (
        run["robot"],
        run["controller"],
        tag(run["lowlatency"]) + (", view attached" if run["view"] else ""),
    )
    rt_p99 = floor["round_trip"]["p99_us"]
    hop_p50 = floor["one_hop"]["p50_us"]
    p50, p99, p999 = (m.get(f"e2e_{q}_us", float("nan")) for q in ("p50", "p99", "p99.9"))
    ratio = p50 / (2.0 * hop_p50)
    miss = miss_ratio(run)
    ok_run = run["sim_time_s"] >= min_s and not run["vetoed"]
    rows = [
        row(
            f"loop run length, no veto ({name})",
            run["sim_time_s"],
            f">= {min_s:g} s, not vetoed",
            ok_run,
            "s",
        ),
        row(f"loop e2e p50 ({name})", p50, "", unit="us"),
        row(
            f"loop e2e p99 ({name})",
            p99,
            f"<= two-hop floor p99 + 500 = {rt_p99 + 500:.0f}",
            p99 <= rt_p99 + 500,
            "us",
        ),
        row(f"loop e2e p99.9 ({name})", p999, "< 2000", p999 < 2000, "us"),
        row(f"loop e2e max ({name})", m.get("e2e_max_us", float("nan")), "", unit="us"),
        row(f"loop deadline miss ratio ({name})", miss, "<= 0.001", miss <= 0.001),
        row(
            f"loop e2e p50 / (2 x one-hop p50 = {2 * hop_p50:.0f} us) ({name})", ratio, "<= 1.5", ratio <= 1.5
        ),
        row(
            f"loop two-hop floor p50 / p99, same run ({name})",
            f"{floor['round_trip']['p50_us']:.0f} / {rt_p99:.0f}",
            "reference",
            unit="us",
        ),
    ]
    for q in ("p50", "p99", "max", "std"):
        rows.append(
            row(
                f"robot clock period {q} ({name})",
                m.get(f"period_{q}_us", float("nan")),
                "2000 (reference: UR C++ on PREEMPT_RT worst 2400-2800)" if q != "std" else "",
                unit="us",
            )
        )
    for key, label in (("wait", "zenoh callback -> step start"), ("compute", "step start -> speedj sent")):
        rows.append(
            row(
                f"controller {label} p50 / p99 ({name})",
                f"{c.get(f'{key}_p50_us', float('nan')):.0f} / {c.get(f'{key}_p99_us', float('nan')):.0f}",
                "diagnostic",
                unit="us",
            )
        )
    for proc, pct in run["cpu_percent"].items():
        rows.append(row(f"CPU {proc} ({name})", pct, "", unit="%"))
    return rows


VIEW_SETTINGS = {"both": [False, True], "off": [False], "on": [True]}


def view_rows(bare: dict[str, Any], viewed: dict[str, Any]) -> list[dict]:
    """The view against no view, same setting, same invocation. The run with the view meets the same
    targets (its own rows); these say by how much it moved them."""
    name, shown = tag(bare["lowlatency"]), viewed["view_shown"]
    p99, p99_v = (r["robot"].get("e2e_p99_us", float("nan")) for r in (bare, viewed))
    miss, miss_v = miss_ratio(bare), miss_ratio(viewed)
    seen = f"{shown.get('shown', 0)} / {shown.get('received', 0)}"
    return [
        row(f"loop e2e p99, with view - without ({name})", p99_v - p99, "reference", unit="us"),
        row(f"loop deadline miss ratio, with view - without ({name})", miss_v - miss, "reference"),
        row(f"view: messages shown / received ({name})", seen, "reference"),
    ]


def run(args: argparse.Namespace) -> dict[str, Any]:
    cfg = loop_config(args)
    rows, details = [], []
    for ll in settings(args):
        floor = transport_probe(ll, args.pings)  # the floor, in this same invocation
        runs = [loop_run(cfg, ll, view=v) for v in VIEW_SETTINGS[args.loop_view]]
        for r in runs:
            rows += loop_rows(r, floor, min(60.0, args.loop_s))
        if len(runs) == 2:
            rows += view_rows(*runs)
        details.append({"floor": floor, "runs": runs, "load_after": load()})
    out = {"rows": rows, "details": {"runs": details, "env": args.loop_env, "loop_s": args.loop_s}}
    if args.profile:  # a separate, shorter run: sampling perturbs what it measures
        short = argparse.Namespace(**{**vars(args), "loop_s": 25.0})
        prof = loop_run(loop_config(short), False, Path(args.out))
        out["profile"] = {
            "note": "py-spy --nonblocking at 250 Hz for 20 s; self-time shares [%]; e2e perturbed",
            "e2e_p50_us": prof["robot"].get("e2e_p50_us"),
            **prof["profiles"],
        }
        for proc, frames in prof["profiles"].items():
            for name, share in frames[:10]:
                out["rows"].append(row(f"profile {proc}: {name}", share, "py-spy self time", unit="%"))
    return out
