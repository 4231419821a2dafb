"""Shared machinery of the experiments: output folder, per-run files, manifest, progress, resume."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import multiprocessing
import platform
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from upaa.common.config import Config, load_config
from upaa.services.runs.inprocess import RunResult, run_inprocess
from upaa.services.runs.progress import ProgressLine
from upaa.services.runs.series import save_npz
from upaa.services.runs.summary import write_summary

REPO = Path(__file__).resolve().parents[2]


class ExperimentError(RuntimeError):
    """An experiment cannot run as asked (e.g. a malformed --masses list)."""


def _git(*cmd: str) -> str | None:
    try:
        out = subprocess.run(["git", *cmd], cwd=REPO, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def version_info() -> dict[str, Any]:
    """The package version and, when the code runs from a git checkout, its commit."""
    try:
        version = importlib.metadata.version("upaa")
    except importlib.metadata.PackageNotFoundError:
        version = None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "upaa_version": version,
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def stopped_early(data: Mapping[str, np.ndarray], cfg: Config) -> bool:
    """The run ended before its reference did and before the timeout: the supervisor vetoed it.

    (RunResult's summary can miss such a veto: the runner stops on the veto before recording it.)
    """
    from upaa.common.law.reference import nominal_duration_s
    from upaa.services.runs.inprocess import max_ticks

    task, a = cfg.task, cfg.task.axis
    goal = task.speed * nominal_duration_s(task)
    if not task.back_and_forth:
        goal = min(goal, task.distance)
    travel = float(data["x_d"][-1, a] - data["x_d"][0, a])
    short = len(data["t"]) < max_ticks(cfg) and abs(travel) < goal - 2.0 * task.speed * cfg.robot.dt_s
    return bool(np.any(data["vetoed"] > 0.5)) or (not task.back_and_forth and short)


def load_run(out: Path, name: str) -> RunResult:
    summary = json.loads((out / f"{name}.json").read_text())
    with np.load(out / f"{name}.npz") as npz:
        series = {key: npz[key] for key in npz.files}
    return RunResult(summary, series)


def execute(
    out: Path, name: str, cfg: Config, distributed: bool, progress: ProgressLine | None = None
) -> tuple[RunResult, float]:
    """Run one configuration and write <name>.json/.npz; (the result, its wall time [s]). Top-level,
    so that --jobs can run it in a worker process."""
    start = time.monotonic()
    if distributed:
        from upaa.services.runs.distributed import run_distributed

        result = run_distributed(cfg, progress=progress)  # lockstep: bit-equal to in-process
    else:
        result = run_inprocess(cfg, progress)
    if progress:
        progress.done()
    wall = time.monotonic() - start
    if stopped_early(result.series, cfg) and not result.summary["vetoed"]:
        result.summary["vetoed"] = True  # the runner stops on a veto before it records the row
    write_summary(out / f"{name}.json", result.summary)
    save_npz(out / f"{name}.npz", result.series)
    return result, wall


@dataclass
class Experiment:
    """One experiment's output folder: each run is written as it ends and logged in manifest.json."""

    name: str
    out: Path
    args: argparse.Namespace
    planned: int = 0
    manifest: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        old = self.out / "manifest.json"
        runs = json.loads(old.read_text()).get("runs", {}) if self.resume and old.exists() else {}
        self.manifest = {
            "experiment": self.name,
            "command": ["upaa", *sys.argv[1:]] if Path(sys.argv[0]).name == "upaa" else sys.argv,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "status": "running",
            **version_info(),
            "runs": runs,
            "outputs": [],
        }
        self.done = 0
        self.write_manifest()

    @property
    def resume(self) -> bool:
        return bool(getattr(self.args, "resume", False))

    def config(
        self, sets: Sequence[str] = (), controller: str | None = None, fixed: Sequence[str] = ()
    ) -> Config:
        """The file, the experiment's defaults (sets), --env, the user's --set, then what the
        experiment varies from run to run (fixed), which the user's --set must not override."""
        env = [f'robot.env="{self.args.env}"'] if getattr(self.args, "env", None) else []
        user = getattr(self.args, "sets", None) or []
        merged = [*sets, *env, *user, *fixed]
        return load_config(getattr(self.args, "config", None), merged, controller=controller)

    def write_manifest(self) -> None:
        self.manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        tmp = self.out / "manifest.json.tmp"
        tmp.write_text(json.dumps(self.manifest, indent=2, default=list) + "\n")
        tmp.replace(self.out / "manifest.json")

    def log(self, text: str) -> None:
        if not getattr(self.args, "quiet", False):
            print(text, file=sys.stderr, flush=True)

    def run(self, name: str, cfg: Config) -> RunResult:
        """Run (or, with --resume, reload) one configuration and write <name>.json/.npz at once."""
        self.done += 1
        tag = f"[{self.done}/{self.planned or '?'}] {self.name}/{name}"
        if self._finished(name, cfg):
            self.log(f"{tag}: finished earlier, reloaded")
            return load_run(self.out, name)
        distributed = bool(getattr(self.args, "distributed", False))
        progress = None if getattr(self.args, "quiet", False) else ProgressLine(tag)
        result, wall = execute(self.out, name, cfg, distributed, progress)
        self._record(tag, name, cfg, result.summary, wall)
        return result

    def run_all(self, runs: Sequence[tuple[str, Config]]) -> list[RunResult]:
        """Every (name, config) as run() does, --jobs of them at a time in worker processes. Each run is
        deterministic in process, so the results are those of a serial run; each is recorded in the
        manifest as it ends, so --resume picks up after an interruption."""
        jobs = int(getattr(self.args, "jobs", 1) or 1)
        if jobs <= 1:
            return [self.run(name, cfg) for name, cfg in runs]
        if getattr(self.args, "distributed", False):
            raise ExperimentError("--jobs runs configurations in process; leave out --distributed")
        todo = [(name, cfg) for name, cfg in runs if not self._finished(name, cfg)]
        self.done += len(runs) - len(todo)
        if len(todo) < len(runs):
            self.log(f"{len(runs) - len(todo)} run(s) finished earlier, reloaded")
        spawn = multiprocessing.get_context("spawn")  # a clean interpreter: no inherited MuJoCo or locks
        with ProcessPoolExecutor(max_workers=jobs, mp_context=spawn) as pool:
            futures = {pool.submit(execute, self.out, name, cfg, False): (name, cfg) for name, cfg in todo}
            for future in as_completed(futures):
                name, cfg = futures[future]
                result, wall = future.result()
                self.done += 1
                self._record(f"[{self.done}/{self.planned or len(runs)}] {self.name}/{name}", name, cfg,
                             result.summary, wall)  # fmt: skip
        return [load_run(self.out, name) for name, _ in runs]

    def _finished(self, name: str, cfg: Config) -> bool:
        """With --resume: this configuration's files are there from an earlier run of the same config."""
        entry = self.manifest["runs"].get(name, {})
        files = (self.out / f"{name}.json", self.out / f"{name}.npz")
        return self.resume and entry.get("config_hash") == cfg.hash() and all(f.exists() for f in files)

    def _record(self, tag: str, name: str, cfg: Config, s: Mapping[str, Any], wall: float) -> None:
        self.manifest["runs"][name] = {
            "config_hash": cfg.hash(),
            "config": cfg.to_dict(),
            "mode": "distributed" if getattr(self.args, "distributed", False) else "inprocess",
            "wall_s": round(wall, 3),
            "files": [f"{name}.json", f"{name}.npz"],
        }
        self.write_manifest()
        self.log(
            f"{tag}: done in {wall:.1f} s, sim {s['sim_time_s']:.1f} s, median|eps| "
            f"{s['median_abs_eps']:.3f}, box {s['box_travel_m']:.3f} m, vetoed {s['vetoed']}"
        )

    def finish(self, outputs: Sequence[Path], status: str = "complete") -> None:
        self.manifest["outputs"] = sorted({*self.manifest["outputs"], *(p.name for p in outputs)})
        self.manifest["status"] = status
        self.write_manifest()


def fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def summary_table(summaries: Mapping[str, Mapping[str, Any]]) -> str:
    """Rows = summary fields, columns = runs."""
    names = list(summaries)
    keys = [k for k in next(iter(summaries.values())) if k not in ("controller", "scenario")]
    return md_table(["field", *names], [[k, *(summaries[n].get(k) for n in names)] for k in keys])


def provenance(exp: Experiment) -> str:
    m = exp.manifest
    commit = (m["git_commit"] or "unknown")[:12] + (" (dirty tree)" if m["git_dirty"] else "")
    hashes = ", ".join(f"{n}: `{r['config_hash']}`" for n, r in m["runs"].items())
    return (
        f"Command: `{' '.join(m['command'])}`  \nupaa {m['upaa_version']}, commit {commit}.  \n"
        f"Config hashes: {hashes}. Full configs in `manifest.json`.\n"
    )


def save_figure(fig: Any, path: Path, dpi: int = 100) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
