"""`upaa up`: an embedded router and the four services as child processes, recorded into a summary."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from common import messages, zenoh_config
from common.config import ENV_PREFIX, Config, dump_toml
from common.keys import Keys
from common.reference import nominal_duration_s
from common.series import Series
from common.summary import summarize
from common.types import Limits, RobotState, Telemetry
from services.sim import RunResult, initial_limits, max_ticks
from services.supervisor.core import SupervisorCore

START_ORDER = ("supervisor", "estimator", "controller", "robot")
STOP_ORDER = ("robot", "controller", "estimator", "supervisor")  # the robot stops first


class UpError(RuntimeError):
    """The distributed run could not start or complete; the message says why."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGINT to the process group, then SIGKILL after timeout_s."""
        if not self.alive():
            return
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 2.0)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                self.proc.wait(wait)
                return
            except subprocess.TimeoutExpired:
                continue

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def spawn(name: str, args: list[str], workdir: Path) -> Child:
    log_path = workdir / f"{name}.log"
    log = open(log_path, "w")  # noqa: SIM115 - owned by the child for its lifetime
    env = {k: v for k, v in os.environ.items() if not k.startswith(ENV_PREFIX)}  # merged into the file
    cmd = [sys.executable, "-m", "services.cli", *args]
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True, env=env
    )
    return Child(name, proc, log_path)


def wait_for_line(child: Child, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in child.log_path.read_text(errors="replace"):
            return
        if not child.alive():
            break
        time.sleep(0.05)
    raise UpError(f"{child.name} did not start:\n{child.tail()}")


@dataclass
class Recorder:
    """Every state, truth, telemetry and limits message of the run, by seq (raw and decoded)."""

    cfg: Config
    state: dict[int, RobotState] = field(default_factory=dict)
    box: dict[int, Any] = field(default_factory=dict)
    telemetry: dict[int, tuple[Telemetry, bytes]] = field(default_factory=dict)
    limits: dict[int, Limits] = field(default_factory=dict)

    def attach(self, session: zenoh.Session) -> list[Any]:
        k = Keys(self.cfg.robot.id)

        def on(kind: type, store):
            def callback(sample: zenoh.Sample) -> None:
                try:
                    raw = sample.payload.to_bytes()
                    store(messages.decode(kind, raw), raw)
                except messages.DecodeError:
                    pass

            return callback

        def put(store: dict, value):
            return lambda m, raw: store.__setitem__(m.seq, value(m, raw))

        return [
            session.declare_subscriber(k.state, on(RobotState, put(self.state, lambda m, r: m))),
            session.declare_subscriber(k.truth, on(messages.Truth, put(self.box, lambda m, r: m.box_pos))),
            session.declare_subscriber(k.telemetry, on(Telemetry, put(self.telemetry, lambda m, r: (m, r)))),
            session.declare_subscriber(k.limits, on(Limits, put(self.limits, lambda m, r: m))),
        ]

    def progress_fields(self) -> dict[str, float]:
        axis = self.cfg.task.axis
        k = max(self.box) if self.box else None
        travel = float(self.box[k][axis] - self.box[min(self.box)][axis]) if k is not None else 0.0
        lim = self.limits[max(self.limits)] if self.limits else None
        return {"box_travel_m": travel, "p_plus_w": float(lim.p_plus_w[axis]) if lim else 0.0,
                "tank_j": lim.tank_energy_j if lim else 0.0}  # fmt: skip

    def veto(self) -> Limits | None:
        """The first limits that carried a veto (its seq is the supervisor's own counter)."""
        vetoed = [k for k, lim in self.limits.items() if lim.veto]
        return self.limits[min(vetoed)] if vetoed else None

    def end_tick(self, duration_s: float, n_max: int) -> int | None:
        """The tick where the in-process runner would stop: x_d done, a veto, or the timeout."""
        veto = self.veto()
        for k in sorted(self.telemetry):
            tel = self.telemetry[k][0]
            if tel.tau_s >= duration_s or k >= n_max - 1 or (veto is not None and tel.limits_seq >= veto.seq):
                return k
        return None


def build_result(rec: Recorder, end: int, extra: dict[str, Any]) -> RunResult:
    cfg = rec.cfg
    first = initial_limits(SupervisorCore(cfg))
    series = Series(end + 1)
    digests = []
    for k in range(end + 1):
        if k not in rec.telemetry or k not in rec.state or k not in rec.box:
            continue  # realtime may skip a state; lockstep never does
        tel, raw = rec.telemetry[k]
        lim = first if tel.limits_seq < 0 else rec.limits.get(tel.limits_seq, first)
        series.record(tel, lim, rec.state[k], rec.box[k])
        digests.append(hashlib.sha256(raw).hexdigest()[:16])
    data = series.data()
    summary = summarize(data, cfg.task.axis, cfg.controller.kind, cfg.scenario.name, cfg.robot.dt_s)
    summary.update(extra)
    return RunResult(summary, data, tuple(digests))


def robot_metrics(session: zenoh.Session, cfg: Config) -> dict[str, float]:
    for reply in session.get(Keys(cfg.robot.id).status("robot"), timeout=2.0):
        if reply.ok is not None:
            return messages.decode(messages.Status, reply.ok.payload).metrics
    return {}


def latency_fields(m: dict[str, float], ticks: int) -> dict[str, Any]:
    return {
        "deadline_miss_ratio": m.get("misses", 0.0) / max(ticks, 1),
        "e2e_latency_us": {q: m.get(f"e2e_{q}_us") for q in ("p50", "p99", "p99.9", "max")},
    }


def run_distributed(cfg: Config, mode: str = "lockstep", progress=None, lowlatency: bool = False,
                    timeout_s: float | None = None) -> RunResult:  # fmt: skip
    """Run the scenario over Zenoh: router + supervisor + estimator + controller + robot."""
    duration, n_max = nominal_duration_s(cfg.task), max_ticks(cfg)
    timeout_s = timeout_s or 120.0 + 20.0 * n_max * cfg.robot.dt_s
    children: list[Child] = []
    with tempfile.TemporaryDirectory(prefix="upaa-up-") as tmp:
        workdir = Path(tmp)
        (workdir / "config.toml").write_text(dump_toml(cfg))
        port = zenoh_config.free_port()
        endpoint = zenoh_config.endpoint(port)
        router = spawn("router", ["run", "router", "--port", str(port)], workdir)
        children.append(router)
        session = None
        try:
            wait_for_line(router, "router listening", 30.0)
            session = zenoh.open(zenoh_config.build("client", connect=[endpoint]))
            rec = Recorder(cfg)
            handles = rec.attach(session)
            common = ["--connect", endpoint, "--mode", mode, "--config", str(workdir / "config.toml")]
            common += ["--lowlatency"] if lowlatency else []
            for name in START_ORDER:
                children.append(spawn(name, ["run", name, *common], workdir))
            end = _wait_for_end(rec, children, duration, n_max, timeout_s, progress)
            metrics = robot_metrics(session, cfg)
            _stop_all(children)
            for h in handles:
                h.undeclare()
            extra = latency_fields(metrics, int(metrics.get("ticks", end + 1)))
            veto = rec.veto()
            extra["veto_reason"] = veto.veto_reason if veto else ""
            return build_result(rec, end, extra)
        finally:
            _stop_all(children)
            if session is not None:
                session.close()


def _wait_for_end(rec, children, duration, n_max, timeout_s, progress) -> int:
    deadline = time.monotonic() + timeout_s
    while True:
        end = rec.end_tick(duration, n_max)
        if end is not None:
            return end
        dead = [c for c in children if not c.alive()]
        if dead:
            logs = "\n".join(f"--- {c.name}:\n{c.tail(8)}" for c in children)
            raise UpError(f"{dead[0].name} exited with {dead[0].proc.returncode}\n{logs}")
        if time.monotonic() > deadline:
            raise UpError(f"the run did not finish within {timeout_s:.0f} s")
        if progress is not None and rec.telemetry:
            progress(max(rec.telemetry), n_max, rec.progress_fields())
        time.sleep(0.2)


def _stop_all(children: list[Child]) -> None:
    by_name = {c.name: c for c in children}
    for name in (*STOP_ORDER, "router"):
        if name in by_name:
            by_name[name].stop()
