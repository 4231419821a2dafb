"""`upaa bench`: timings written as JSON and a markdown table, each beside its target and a reference.

The machine has other work on it, so absolute times drift: every benchmark runs its reference in the
same invocation (the transport floor beside the loop, numpy beside the controller tick) and reports
ratios as well as times, with the load average before and after.

    upaa bench [transport|loop|lockstep|core|sim|host ...] [--out out/bench]   (default: all of them)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

BENCH_NAMES = ("transport", "loop", "lockstep", "core", "sim", "host")
LOOP_SETS = (  # a long straight push on the point mass: >= 60 s of RUNNING, no veto, no early end
    "task.back_and_forth=false",
    "supervisor.workspace_max=[1.6, 10.0, 1.5]",
    "tank.initial_j=300",
    "tank.t_max_j=400",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `upaa bench` options (the CLI adds --config and --set)."""
    p.add_argument("which", nargs="*", default=[], help=f"any of {', '.join(BENCH_NAMES)} (default: all)")
    p.add_argument("--out", default="out/bench", help="output folder")
    p.add_argument("--ticks", type=int, default=20000, help="controller ticks timed by `core`")
    p.add_argument("--pings", type=int, default=5000, help="pings per transport probe (at 500 Hz)")
    p.add_argument("--loop-s", type=float, default=65.0, help="seconds of realtime run per `loop` setting")
    p.add_argument("--loop-env", choices=["pointmass", "mujoco"], default="pointmass")
    p.add_argument("--host-s", type=float, default=20.0, help="seconds per phase of `host` (idle, busy)")
    p.add_argument(
        "--lowlatency",
        choices=["both", "off", "on"],
        default="both",
        help="Zenoh transport settings measured by transport and loop",
    )
    p.add_argument(
        "--profile", action="store_true", help="loop: one more run with py-spy on controller and robot"
    )


# -- statistics and rows -------------------------------------------------------------------------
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


# -- processes -------------------------------------------------------------------------------------
def _spawn(name: str, module: str, args: list[str], workdir: Path):
    from services.up import Child

    log_path = workdir / f"{name}.log"
    log = open(log_path, "w")  # noqa: SIM115 - owned by the child for its lifetime
    proc = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )
    return Child(name, proc, log_path)


def cpu_seconds(pid: int | str = "self") -> float:
    """utime + stime of a process (all its threads) [s], from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def settings(args: argparse.Namespace) -> list[bool]:
    return {"both": [False, True], "off": [False], "on": [True]}[args.lowlatency]


def tag(lowlatency: bool) -> str:
    return "lowlatency on" if lowlatency else "lowlatency off"


# -- transport -------------------------------------------------------------------------------------
def transport_probe(lowlatency: bool, pings: int) -> dict[str, Any]:
    """Router + echo + ping processes with the project's sessions; one-hop and round-trip statistics."""
    from common import zenoh_config
    from services.up import wait_for_line

    extra = ["--lowlatency"] if lowlatency else []
    with tempfile.TemporaryDirectory(prefix="upaa-bench-") as tmp:
        workdir, port = Path(tmp), zenoh_config.free_port()
        ep = zenoh_config.endpoint(port)
        children = []
        try:
            children.append(_spawn("router", "services.router", ["--port", str(port), *extra], workdir))
            wait_for_line(children[0], "router listening", 30.0)
            children.append(
                _spawn("echo", "services.bench_probe", ["echo", "--connect", ep, *extra], workdir)
            )
            wait_for_line(children[1], "echo ready", 30.0)
            out = workdir / "ping.json"
            cmd = [
                sys.executable,
                "-m",
                "services.bench_probe",
                "ping",
                "--connect",
                ep,
                "--n",
                str(pings),
                "--out",
                str(out),
                *extra,
            ]
            subprocess.run(cmd, check=True, timeout=60 + pings * 0.004, stdin=subprocess.DEVNULL)
            raw = json.loads(out.read_text())
        finally:
            for child in reversed(children):
                child.stop()
    return {
        "lowlatency": lowlatency,
        "direct_peer_link": raw["direct_peer_link"],
        "sent": raw["sent"],
        "received": raw["received"],
        "one_hop": percentiles_us(raw["one_hop_ns"]),
        "round_trip": percentiles_us(raw["round_trip_ns"]),
        "ping_pacing": raw["pacing"],
    }


def transport_rows(t: dict[str, Any], prefix: str = "") -> list[dict]:
    name, rows = tag(t["lowlatency"]), []
    ref = "reference (the floor)"
    for key, label in (("one_hop", "one hop"), ("round_trip", "ping-pong (two hops)")):
        s = t[key]
        for q in ("p50", "p99", "p99.9", "max"):
            rows.append(
                row(f"{prefix}transport {label} {q} ({name})", s.get(f"{q}_us", float("nan")), ref, unit="us")
            )
    lost = t["sent"] - t["received"]
    rows.append(row(f"{prefix}transport pings lost ({name})", float(lost), "0", lost == 0))
    rows.append(
        row(
            f"{prefix}transport direct peer-to-peer link ({name})",
            str(t["direct_peer_link"]),
            "True (router only for discovery)",
            bool(t["direct_peer_link"]),
        )
    )
    return rows


def bench_transport(args: argparse.Namespace) -> dict[str, Any]:
    probes = [transport_probe(ll, args.pings) for ll in settings(args)]
    rows = [r for t in probes for r in transport_rows(t)]
    return {
        "rows": rows,
        "details": {"probes": probes, "pings": args.pings, "payload_b": 200, "rate_hz": 500},
    }


# -- loop ------------------------------------------------------------------------------------------
def loop_config(args: argparse.Namespace):
    from common.config import load_config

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


def loop_run(cfg, lowlatency: bool, profile_dir: Path | None = None) -> dict[str, Any]:
    """One realtime distributed run: the robot's latency figures, the controller's, CPU per process.

    With profile_dir, py-spy samples the controller and the robot for 20 s (the run is then perturbed)."""
    from services.up import System

    with System(cfg, "realtime", lowlatency) as system:
        names = ["router", "robot", "controller", "supervisor", "estimator"]
        pids = {n: system.child(n).proc.pid for n in names}
        pids["recorder (bench process)"] = os.getpid()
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
    wall = t1 - first.get("t", t_start)
    cpu = {n: 100.0 * (cpu1[n] - first["cpu"][n]) / wall for n in pids} if first else {}
    m = robot.metrics if robot else {}
    s = result.summary
    return {
        "lowlatency": lowlatency,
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


def loop_run_retrying(cfg, lowlatency: bool, profile_dir: Path | None = None) -> dict[str, Any]:
    """loop_run, once more if start-up failed with two peers never seeing each other (seen a few times
    here with Zenoh 1.10.2 peers that start together; reported, not root-caused)."""
    from services.up import UpError

    try:
        return loop_run(cfg, lowlatency, profile_dir)
    except UpError as exc:
        if "peers not ready" not in str(exc):
            raise
        print(f"upaa bench: start-up failed, retrying once: {str(exc).splitlines()[0]}", file=sys.stderr)
        return loop_run(cfg, lowlatency, profile_dir)


def loop_rows(run: dict[str, Any], floor: dict[str, Any], min_s: float) -> list[dict]:
    m, c, name = run["robot"], run["controller"], tag(run["lowlatency"])
    rt_p99 = floor["round_trip"]["p99_us"]
    hop_p50 = floor["one_hop"]["p50_us"]
    p50, p99, p999 = (m.get(f"e2e_{q}_us", float("nan")) for q in ("p50", "p99", "p99.9"))
    ratio = p50 / (2.0 * hop_p50)
    miss = run["deadline_miss_ratio"]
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


def bench_loop(args: argparse.Namespace) -> dict[str, Any]:
    cfg = loop_config(args)
    rows, details = [], []
    for ll in settings(args):
        floor = transport_probe(ll, args.pings)  # the floor, in this same invocation
        run = loop_run_retrying(cfg, ll)
        rows += loop_rows(run, floor, min(60.0, args.loop_s))
        details.append({"floor": floor, "run": run, "load_after": load()})
    out = {"rows": rows, "details": {"runs": details, "env": args.loop_env, "loop_s": args.loop_s}}
    if args.profile:  # a separate, shorter run: sampling perturbs what it measures
        short = argparse.Namespace(**{**vars(args), "loop_s": 25.0})
        prof = loop_run_retrying(loop_config(short), False, Path(args.out))
        out["profile"] = {
            "note": "py-spy --nonblocking at 250 Hz for 20 s; self-time shares [%]; e2e perturbed",
            "e2e_p50_us": prof["robot"].get("e2e_p50_us"),
            **prof["profiles"],
        }
        for proc, frames in prof["profiles"].items():
            for name, share in frames[:10]:
                out["rows"].append(row(f"profile {proc}: {name}", share, "py-spy self time", unit="%"))
    return out


# -- lockstep --------------------------------------------------------------------------------------
def bench_lockstep(args: argparse.Namespace) -> dict[str, Any]:
    from common.config import load_config
    from services.up import System

    rows, details = [], {}
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', "task.distance=0.8", *args.sets])
        with System(cfg, "lockstep") as system:
            end = system.wait_for_end()
            times = [system.rec.state_t[k] for k in sorted(system.rec.state_t) if k <= end]
        ticks = len(times) - 1
        wall = times[-1] - times[0]
        rtf = ticks * cfg.robot.dt_s / wall
        rows.append(row(f"lockstep real-time factor ({env})", rtf, ">= 1 (aim 2)", rtf >= 1.0, "x"))
        rows.append(
            row(f"lockstep ticks per second ({env})", ticks / wall, ">= 500", ticks / wall >= 500, "1/s")
        )
        details[env] = {"ticks": ticks, "wall_s": wall, "rtf": rtf}
    return {"rows": rows, "details": details}


# -- core and sim ----------------------------------------------------------------------------------
def controller_tick_times(cfg, ticks: int) -> np.ndarray:
    """The controller step (admittance, valves, adaptation and IK) inside a real closed loop."""
    import numpy as np

    from common.types import Lifecycle
    from services.sim import initial_limits, make_cores
    from services.supervisor.core import SupervisorInputs

    cores = make_cores(cfg)
    state, limits, p_prev, pending = cores.robot.reset(), initial_limits(cores.supervisor), None, None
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
    from common import messages
    from common.types import RobotState
    from services.sim import initial_limits, make_cores

    cores = make_cores(cfg)
    state = cores.robot.reset()
    out = cores.controller.step(state, initial_limits(cores.supervisor))
    raw = messages.encode(state)
    return {
        "decode state(k)": percentiles_us(
            time_calls(lambda: messages.decode(RobotState, raw, n=len(state.actual_q)), n)
        ),
        "encode speedj(k)": percentiles_us(time_calls(lambda: messages.encode(out.speedj), n)),
        "encode telemetry(k)": percentiles_us(time_calls(lambda: messages.encode(out.telemetry), n)),
    }


def bench_core(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    from common.config import load_config

    rows, details = [], {}
    a, b = np.ones(3), np.full(3, 2.0)
    ref = percentiles_us(time_calls(lambda: [a * b + a for _ in range(10)], args.ticks))
    for env in ("pointmass", "mujoco"):
        cfg = load_config(args.config, [f'robot.env="{env}"', *args.sets])
        s = percentiles_us(controller_tick_times(cfg, args.ticks))
        rows.append(
            row(f"controller tick incl. IK p50 ({env})", s["p50_us"], "<= 100", s["p50_us"] <= 100, "us")
        )
        rows.append(row(f"controller tick incl. IK p99 ({env})", s["p99_us"], "", unit="us"))
        rows.append(
            row(
                f"controller tick p50 / numpy reference p50 ({env})",
                s["p50_us"] / ref["p50_us"],
                "ratio (load-independent)",
            )
        )
        wire = wire_times(cfg, min(args.ticks, 5000))
        for label, w in wire.items():
            rows.append(row(f"{label} p50 ({env})", w["p50_us"], "diagnostic", unit="us"))
        details[env] = {"tick": s, "wire": wire}
    rows.append(row("reference: 20 numpy ops on 3-vectors p50", ref["p50_us"], "reference", unit="us"))
    details["reference"] = ref
    return {"rows": rows, "details": details}


def bench_sim(args: argparse.Namespace) -> dict[str, Any]:
    from common.config import load_config
    from services.sim import run_inprocess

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


def bench_host(args: argparse.Namespace) -> dict[str, Any]:
    from services import bench_host  # a module of its own: the machine, not upaa

    return bench_host.run(args)


BENCHES: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "transport": bench_transport,
    "loop": bench_loop,
    "lockstep": bench_lockstep,
    "core": bench_core,
    "sim": bench_sim,
    "host": bench_host,
}


# -- output ----------------------------------------------------------------------------------------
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
    which = list(which) or list(BENCH_NAMES)
    unknown = [w for w in which if w not in BENCHES]
    if unknown:
        raise SystemExit(f"upaa bench: unknown benchmark {unknown[0]!r}; choose from {list(BENCH_NAMES)}")
    out.mkdir(parents=True, exist_ok=True)
    mach = machine()
    for name in which:
        before, t0 = load(), time.monotonic()
        body = BENCHES[name](args)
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
