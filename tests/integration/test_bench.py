"""`upaa bench` runs and writes what it promises (how fast is for the benchmark to say, not a test)."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys

import pytest

from tests.integration import procs
from upaa.services.bench import host as bench_host

pytestmark = pytest.mark.integration


def test_bench_writes_json_and_a_table_for_each_benchmark(tmp_path):
    done = subprocess.run([sys.executable, "-m", "upaa", "bench", "host", "core", "--host-s", "0.5",
                           "--ticks", "200", "--out", str(tmp_path)], cwd=procs.REPO, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    for name in ("host", "core"):
        result = json.loads((tmp_path / f"{name}.json").read_text())
        assert result["benchmark"] == name and result["machine"]["cores"] >= 1
        numbers = [r["value"] for r in result["rows"] if isinstance(r["value"], int | float)]
        assert numbers and all(math.isfinite(v) for v in numbers)
        table = (tmp_path / f"{name}.md").read_text()
        assert table.startswith(f"## {name}\n") and "| measure | value |" in table
        assert len(table.splitlines()) >= 6 + len(result["rows"])
    core = json.loads((tmp_path / "core.json").read_text())["details"]
    for env in ("pointmass", "mujoco"):  # the reference beside the step: 100 calls after each 100 steps
        assert core[env]["tick"]["n"] == 200 and core[env]["reference"]["n"] == 200
    host = json.loads((tmp_path / "host.json").read_text())["details"]
    for phase in ("idle", "busy"):  # 0.5 s of 2 ms periods: about 250, none shorter than a period
        assert host[phase]["n"] == 250 and host[phase]["period_ms"]["p50"] >= 1.9


def test_bench_host_stops_its_busy_loops(monkeypatch):
    started = []
    real = bench_host.busy_loops
    monkeypatch.setattr(bench_host, "busy_loops", lambda n: started.extend(real(n)) or started)
    args = argparse.Namespace(host_s=0.2, config=None, sets=[])
    result = bench_host.run(args)
    assert len(started) >= 1 and all(p.poll() is not None for p in started)
    assert {r["measure"] for r in result["rows"]} >= {"wake-up period max (every core busy)"}


def test_bench_soak_runs_both_phases_and_reports_every_figure(tmp_path):
    argv = [sys.executable, "-m", "upaa", "bench", "soak", "--duration", "4", "--out", str(tmp_path)]
    done = subprocess.run(argv, cwd=procs.REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "soak alone: tick" in done.stderr and "soak every core busy: tick" in done.stderr  # progress
    result = json.loads((tmp_path / "soak.json").read_text())
    alone, busy = result["details"]["phases"]
    for phase in (alone, busy):
        assert phase["sim_time_s"] >= 3.0 and phase["latched_vetoes"] in (0, 1)
        assert set(phase["cpu_percent"]) == {"router", "robot", "controller", "supervisor", "estimator",
                                             "recorder"}  # fmt: skip
        assert set(phase["rss_growth_mb"]) == set(phase["cpu_percent"])
        assert phase["e2e_latency_us"]["p50"] > 0.0 and phase["holds"] >= 0 and phase["steal_ms"] >= 0.0
    measures = {r["measure"] for r in result["rows"]}
    assert {"latched vetoes (alone)", "latched vetoes (every core busy)", "CPU total (alone)",
            "RSS growth robot (alone)", "deadline misses while RUNNING (alone)",
            "steal time (every core busy)"} <= measures  # fmt: skip


def bench_json(out, name: str, setting: str) -> dict:
    """`upaa bench NAME --set SETTING --out OUT`, run to its end; the JSON it wrote."""
    argv = [sys.executable, "-m", "upaa", "bench", name, "--set", setting, "--out", str(out)]
    done = subprocess.run(argv, cwd=procs.REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads((out / f"{name}.json").read_text())


def test_bench_sim_reports_the_tick_beside_the_bare_physics(tmp_path):
    details = bench_json(tmp_path, "sim", "task.distance=0.01")["details"]
    for env in ("mujoco", "pointmass"):
        d = details[env]
        assert {"rtf", "tick_us", "physics_tick_us", "ratio"} <= set(d)
        # the tick contains the physics (and more), so it cannot be shorter
        assert d["rtf"] > 0.0 and d["physics_tick_us"] > 0.0 and d["tick_us"] > d["physics_tick_us"]
        assert d["ratio"] == pytest.approx(d["tick_us"] / d["physics_tick_us"])
        # the reference was timed beside the run, block by block, on every one of its ticks
        assert d["replayed_ticks"] == d["ticks"] > 0
    # MuJoCo's reference replays the run's own commands: the same physics, to the bit, as the run had
    assert details["mujoco"]["replay_stray_m"] == 0.0 and details["mujoco"]["physics_rest_tick_us"] > 0.0
    # where the tick goes: each core's step, and the rest; the robot's step does the physics and more
    for env in ("mujoco", "pointmass"):
        parts = details[env]["parts_us"]
        cores = {"controller", "estimator", "supervisor", "robot core and plant"}
        assert set(parts) == {*cores, "rest of the tick"}
        assert min(parts.values()) > 0.0 and parts["robot core and plant"] > details[env]["physics_tick_us"]


def test_bench_lockstep_reports_the_real_time_factor_and_each_process_cpu(tmp_path):
    result = bench_json(tmp_path, "lockstep", "task.distance=0.1")
    for env in ("mujoco", "pointmass"):
        d = result["details"][env]
        # a 0.1 m push at the default task speed: about 550 ticks, each one counted by the recorder
        assert d["ticks"] > 400 and d["wall_s"] > 0.0
        assert d["rtf"] == pytest.approx(d["ticks"] * 0.002 / d["wall_s"])
        cpu = d["cpu_percent"]
        assert set(cpu) == {"router", "robot", "controller", "estimator", "supervisor", "recorder"}
        assert all(math.isfinite(v) and v >= 0.0 for v in cpu.values())
        # every service handled each tick's messages: each used CPU (a dead one would read 0)
        assert min(cpu[s] for s in ("robot", "controller", "estimator", "supervisor")) > 0.0
        assert d["cores"] >= 1
    measures = {r["measure"] for r in result["rows"]}
    assert {"lockstep CPU, all processes (mujoco)", "lockstep real-time factor (pointmass)"} <= measures
