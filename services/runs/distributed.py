"""The distributed runner behind `upaa up`: a router and the four services as child processes,
collected into the same result as the in-process runner."""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from upaa.common.config import ENV_PREFIX, Config, dump_toml
from upaa.common.law.reference import nominal_duration_s
from upaa.common.tick import initial_limits
from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import Limits, RobotState, Status, Telemetry, Truth
from upaa.services.runs.children import Child, ChildError, spawn, wait_for_line
from upaa.services.runs.inprocess import RunResult, max_ticks, telemetry_sha256
from upaa.services.runs.series import Series
from upaa.services.runs.summary import summarize
from upaa.services.shell import security, zenoh_config
from upaa.services.shell.procstat import ProcessWindow
from upaa.services.shell.security import Credentials

START_ORDER = ("supervisor", "estimator", "controller", "robot")
STOP_ORDER = ("robot", "controller", "estimator", "supervisor")  # the robot stops first


class UpError(RuntimeError):
    """The distributed run could not start or complete; the message says why."""


class Lazy(Mapping):
    """seq -> message, held as raw payloads and decoded strictly when first read (then cached).

    The collector's subscribers only unpack a payload to find its seq; a payload that then fails the
    strict decoder is dropped when read, as if it had never arrived (KeyError)."""

    def __init__(self, decode: Callable[[bytes], Any]) -> None:
        self._decode = decode
        self._raw: dict[int, bytes] = {}
        self._done: dict[int, Any] = {}

    def put(self, seq: int, raw: bytes) -> None:
        self._done.pop(seq, None)
        self._raw[seq] = raw

    def __getitem__(self, seq: int) -> Any:
        try:
            return self._done[seq]
        except KeyError:
            raw = self._raw[seq]
        try:
            value = self._done[seq] = self._decode(raw)
        except codec.DecodeError:
            self._raw.pop(seq, None)
            raise KeyError(seq) from None
        return value

    def __contains__(self, seq: object) -> bool:
        return seq in self._raw

    def __iter__(self) -> Iterator[int]:
        return iter(list(self._raw))  # a snapshot: the subscriber thread keeps inserting

    def __len__(self) -> int:
        return len(self._raw)

    def copy(self) -> dict[int, Any]:
        """A snapshot as a plain dict, every entry decoded."""
        out = {}
        for seq in list(self._raw):
            with contextlib.suppress(KeyError):
                out[seq] = self[seq]
        return out


def _peek(raw: bytes, schema: str) -> dict[str, Any] | None:
    """The unpacked map of a payload of this schema with a valid seq, or None (no strict decode)."""
    try:
        obj = msgpack.unpackb(raw, **codec._UNPACK) if len(raw) <= codec.MAX_PAYLOAD else None
    except Exception:  # msgpack raises many types on garbage
        return None
    if type(obj) is not dict or obj.get("s") != schema or type(obj.get("seq")) is not int or obj["seq"] < 0:
        return None
    return obj


class RunCollector:
    """Every state, truth, telemetry and limits message of the run, by seq (raw, decoded when read).

    state, box, telemetry and limits are read-only mappings (Lazy): state[k] a RobotState, box[k] the
    box position, telemetry[k] (Telemetry, raw payload), limits[k] Limits; .copy() gives a plain dict.
    Decoding waits until something reads them (progress, the veto, the result after the run)."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.state = Lazy(lambda raw: codec.decode(RobotState, raw))
        self.state_t: dict[int, float] = {}  # time.monotonic() at arrival
        self.box = Lazy(lambda raw: codec.decode(Truth, raw).box_pos)
        self.telemetry = Lazy(lambda raw: (codec.decode(Telemetry, raw), raw))
        self.limits = Lazy(lambda raw: codec.decode(Limits, raw))
        self._ticks: dict[int, tuple[float, int]] = {}  # telemetry seq -> (tau_s, limits_seq), unchecked
        self._order: list[int] = []  # telemetry seqs in arrival order
        self._vetoed: set[int] = set()  # limits seqs that carry veto = true (before the strict decode)
        self._scan: tuple[int, int | None, int] = (0, None, -1)  # end_tick: position, previous, veto seq
        self.vetoes: list[dict[str, Any]] = []  # every latch {tick, reason, reset_tick}, as the limits say

    def attach(self, session: zenoh.Session) -> list[Any]:
        k = Keys(self.cfg.robot.id)

        def on(schema: str, store: Callable[[int, bytes, dict[str, Any]], None]):
            def callback(sample: zenoh.Sample) -> None:
                raw = sample.payload.to_bytes()
                obj = _peek(raw, schema)
                if obj is not None:
                    store(obj["seq"], raw, obj)

            return callback

        def state(seq: int, raw: bytes, obj: dict[str, Any]) -> None:
            self.state_t[seq] = time.monotonic()
            self.state.put(seq, raw)

        def telemetry(seq: int, raw: bytes, obj: dict[str, Any]) -> None:
            tau, lseq = obj.get("tau_s"), obj.get("limits_seq")
            if type(tau) is not float or type(lseq) is not int:
                return
            first = seq not in self._ticks
            self._ticks[seq] = (tau, lseq)
            if first:  # after its entry: end_tick may read any seq of the order at once
                self._order.append(seq)
            self.telemetry.put(seq, raw)

        def limits(seq: int, raw: bytes, obj: dict[str, Any]) -> None:
            if obj.get("veto") is True:
                self._vetoed.add(seq)
            self._log_veto(seq, obj)
            self.limits.put(seq, raw)

        return [
            session.declare_subscriber(k.state, on("state", state)),
            session.declare_subscriber(k.truth, on("truth", lambda seq, raw, obj: self.box.put(seq, raw))),
            session.declare_subscriber(k.telemetry, on("telemetry", telemetry)),
            session.declare_subscriber(k.limits, on("limits", limits)),
        ]

    def _log_veto(self, seq: int, obj: dict[str, Any]) -> None:
        """A veto starts at the first limits that carry it, and ends at the first after it that do not
        (a granted reset). One supervisor publishes them in order, so the callback sees them in order."""
        latched = obj.get("veto") is True
        open_ = bool(self.vetoes) and self.vetoes[-1]["reset_tick"] is None
        if latched and not open_:
            reason = obj.get("veto_reason") if type(obj.get("veto_reason")) is str else ""
            self.vetoes.append({"tick": seq, "reason": reason, "reset_tick": None})
        elif not latched and open_ and seq > self.vetoes[-1]["tick"]:
            self.vetoes[-1] = {**self.vetoes[-1], "reset_tick": seq}

    def vetoed_ticks(self) -> float:
        """Supervisor ticks spent vetoed so far (infinite while a veto holds): not the scenario's time."""
        log = list(self.vetoes)
        if log and log[-1]["reset_tick"] is None:
            return math.inf
        return float(sum(v["reset_tick"] - v["tick"] for v in log))

    def progress_fields(self) -> dict[str, float]:
        axis = self.cfg.task.axis
        seqs = list(self.box)
        travel = float(self.box[max(seqs)][axis] - self.box[min(seqs)][axis]) if seqs else 0.0
        lim = self.limits[max(self.limits)] if self.limits else None
        return {"box_travel_m": travel, "p_plus_w": float(lim.p_plus_w[axis]) if lim else 0.0,
                "tank_j": lim.tank_energy_j if lim else 0.0, "holds": lim.holds if lim else 0}  # fmt: skip

    def veto(self) -> Limits | None:
        """The first limits that carried a veto (its seq is the supervisor's own counter)."""
        for seq in sorted(self._vetoed.copy()):  # a snapshot in one step (callbacks keep adding)
            with contextlib.suppress(KeyError):  # KeyError: it failed the strict decoder
                lim = self.limits[seq]
                if lim.veto:
                    return lim
        return None

    def end_tick(self, duration_s: float, n_max: int, exit_on_veto: bool = True) -> int | None:
        """The tick where the in-process runner would stop: x_d done, a veto, or the timeout.

        exit_on_veto False (`upaa up`): a veto does not end the run, and the ticks spent vetoed (waiting
        for `upaa reset`) do not count towards the timeout. Incremental: each call looks only at the
        telemetry that arrived since the last one (from the start again if a veto appeared or a
        telemetry arrived out of seq order)."""
        if not exit_on_veto:
            return self._end_tick_staying_up(duration_s, n_max)
        veto = self.veto()
        veto_seq = veto.seq if veto is not None else -1
        pos, previous, scanned_veto = self._scan
        order = self._order[:]  # a snapshot: the subscriber thread keeps appending
        new = order[pos:]
        if veto_seq != scanned_veto or (previous is not None and new and min(new) <= previous):
            pos, previous, order = 0, None, sorted(set(order))
            new = order
        for k in new:
            tau, limits_seq = self._ticks[k]
            if veto is not None and limits_seq >= veto.seq:
                return previous  # the last tick the veto had not reached, as in process
            if tau >= duration_s or k >= n_max - 1:
                return k
            previous = k
        self._scan = (len(order), previous, veto_seq)
        return None

    def _end_tick_staying_up(self, duration_s: float, n_max: int) -> int | None:
        n_max = n_max + self.vetoed_ticks()
        order, pos = self._order[:], self._scan[0]  # a snapshot: the subscriber thread keeps appending
        for k in order[pos:]:
            tick = self._ticks.get(k)
            if tick is None:  # appended to the order a moment before its entry
                break
            if tick[0] >= duration_s or k >= n_max - 1:
                return k
            pos += 1
        self._scan = (pos, None, -1)
        return None

    def last_tick(self) -> int:
        """The newest telemetry's tick (-1 before the first): where a run ended by Ctrl-C ends."""
        return max(self._order, default=-1)


def build_result(rec: RunCollector, end: int, extra: dict[str, Any]) -> RunResult:
    """The in-process runner's result, from what the collector holds up to tick end."""
    cfg = rec.cfg
    first = initial_limits(cfg)
    series = Series(end + 1)
    digests, first_recorded = [], end + 1
    no_truth = np.full(3, np.nan) if not rec.box else None  # a real robot: no box_travel_m (NaN)
    for k in range(end + 1):
        if k not in rec.telemetry or k not in rec.state or (no_truth is None and k not in rec.box):
            continue  # realtime may skip a state; lockstep never does
        try:  # KeyError: a payload that failed the strict decoder
            (tel, raw), state = rec.telemetry[k], rec.state[k]
            box = rec.box[k] if no_truth is None else no_truth
        except KeyError:
            continue
        lim = first if tel.limits_seq < 0 else rec.limits.get(tel.limits_seq, first)
        series.record(tel, lim, state, box)
        first_recorded = min(first_recorded, k)
        digests.append(hashlib.sha256(raw).hexdigest()[:16])
    data = series.data()
    summary = summarize(
        data, cfg.task.axis, cfg.controller.kind, cfg.scenario.name, cfg.robot.dt_s, cfg.scenario
    )
    unrecorded = end + 1 - first_recorded - len(digests)  # realtime may lose a sample in flight
    summary.update(extra, unrecorded_ticks=unrecorded, telemetry_sha256=telemetry_sha256(digests))
    return RunResult(summary, data, tuple(digests))


def first_status(session: zenoh.Session, key: str, timeout_s: float) -> Status | None:
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return codec.decode(Status, reply.ok.payload)
    return None


def latency_fields(m: dict[str, float] | None) -> dict[str, Any]:
    """The robot's deadline figures: misses while RUNNING as a ratio, the others (start-up, HOLD) counted;
    all None if the robot did not answer (unknown, never a zero)."""
    if m is None:
        return {"deadline_miss_ratio": None, "startup_missed_ticks": None,
                "e2e_latency_us": dict.fromkeys(("p50", "p99", "p99.9", "max"))}  # fmt: skip
    running = m.get("running_misses", 0.0)
    return {
        "deadline_miss_ratio": running / max(m.get("running_ticks", 0.0), 1.0),
        "startup_missed_ticks": int(m.get("misses", 0.0) - running),
        "e2e_latency_us": {q: m.get(f"e2e_{q}_us") for q in ("p50", "p99", "p99.9", "max")},
    }


class System:
    """A running system: the router, the four services and a RunCollector (a context manager).

    Leaving the context stops every child by its process group, robot first, even on error.
    secure: the router checks usrpwd (the secrets folder, shell/security.py, generated on first use)
    and the shipped access control, every service is a client of it with its own identity, and the
    collector is the observer. router: join that running router instead of starting one (several
    robots on one network); service_routers: a service's own router, e.g. {"robot": ...} for a robot
    on another machine's router that is linked to the first.
    """

    def __init__(self, cfg: Config, mode: str = "lockstep", lowlatency: bool = False, port: int = 0,
                 secure: bool = False, router: str | None = None,
                 service_routers: dict[str, str] | None = None, robot_service: str = "robot",
                 on_router: Callable[[str], None] | None = None) -> None:  # fmt: skip
        """robot_service: the command behind the robot role, `robot` (the stand-in) or `robot-ur`.
        on_router: called with the endpoint once the router listens, before the services start."""
        if cfg.ft.source == "can" and not cfg.ft.can_channel:  # the stand-in's adapter, on a free port
            cfg = replace(
                cfg, ft=replace(cfg.ft, can_channel=f"socket://127.0.0.1:{zenoh_config.free_port()}")
            )
        self.cfg, self.mode, self.lowlatency, self.port, self.secure = cfg, mode, lowlatency, port, secure
        self.router, self.service_routers = router, dict(service_routers or {})
        self.robot_service, self.on_router = robot_service, on_router
        self.children: list[Child] = []
        self.session: zenoh.Session | None = None
        self.collector = RunCollector(cfg)
        self.keys = Keys(cfg.robot.id)
        self._tmp = tempfile.TemporaryDirectory(prefix="upaa-up-")
        self.workdir = Path(self._tmp.name)
        self.endpoint = ""
        self.procs: ProcessWindow | None = None  # opens at the first telemetry: start-up is not counted

    def __enter__(self) -> System:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        if self.children:
            raise UpError("this system has already been started")
        config = self.workdir / "config.toml"
        config.write_text(dump_toml(self.cfg))
        secure = ["--secure"] if self.secure else []
        env = {k: v for k, v in os.environ.items() if not k.startswith(ENV_PREFIX)}  # merged into the file
        if self.secure:  # first use generates them; every child reads the same folder
            env[security.SECRETS_ENV] = str(security.ensure_secrets().resolve())
        if self.router:
            self.endpoint = zenoh_config.check_endpoint(self.router)
        else:
            self.start_router(secure, env)
        if self.on_router is not None:
            self.on_router(self.endpoint)
        usrpwd = self.credentials("observer").usrpwd() if self.secure else None
        # A peer (not secure): the services send to it directly instead of through the router, which
        # then forwards nothing at 500 Hz. Secure: a client, so the router's access control sees it.
        zmode = "client" if self.secure else "peer"
        self.session = zenoh.open(zenoh_config.build(zmode, connect=[self.endpoint], usrpwd=usrpwd))
        self._handles = self.collector.attach(self.session)
        args = ["--mode", self.mode, "--config", str(config), *secure]
        args += ["--lowlatency"] if self.lowlatency else []
        for name in START_ORDER:  # one at a time: peers that start together can miss each other
            connect = ["--connect", self.service_routers.get(name, self.endpoint)]
            service = self.robot_service if name == "robot" else name
            self.children.append(spawn(name, ["run", service, *connect, *args], self.workdir, env=env))
            self.wait_alive(name, 60.0)
        pids = {c.name: c.proc.pid for c in self.children}
        self.procs = ProcessWindow({**pids, "recorder": os.getpid()})  # the recorder: this process

    def start_router(self, secure: list[str], env: dict[str, str]) -> None:
        """The embedded router on --port (0: a free one), until close()."""
        port = self.port or zenoh_config.free_port()
        if not port_is_free(port):
            raise UpError(
                f"port {port} on 127.0.0.1 is in use (another router?); pass --port 0 for a free one"
            )
        self.endpoint = zenoh_config.endpoint(port)
        router = spawn("router", ["run", "router", "--listen", self.endpoint, *secure], self.workdir, env=env)
        self.children.append(router)
        try:
            wait_for_line(router, "router listening", 30.0)
        except ChildError as exc:
            raise UpError(str(exc)) from None

    def wait_alive(self, name: str, timeout_s: float) -> None:
        """Until the service's liveliness token is seen (it declares it once it has subscribed)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            replies = self.session.liveliness().get(self.keys.alive(name), timeout=0.5)
            if any(r.ok is not None for r in replies):
                return
            self.check_alive()
            time.sleep(0.05)
        raise UpError(f"{name} did not come alive within {timeout_s:.0f} s:\n{self.child(name).tail()}")

    def credentials(self, identity: str) -> Credentials | None:
        """An identity's credentials from the secrets folder in secure mode (None otherwise)."""
        return Credentials.from_file(identity) if self.secure else None

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def status(self, service: str, timeout_s: float = 1.0) -> Status | None:
        """The service's status reply, or None. Asked on the collector's session, then on a fresh one:
        a collector behind its samples (a busy machine) gets the reply only after them, as seen after a
        secure push and beside busy cores; a fresh session has its own link."""
        found = first_status(self.session, self.keys.status(service), timeout_s)
        if found is not None:
            return found
        auth = self.credentials("observer").usrpwd() if self.secure else None
        with zenoh_config.session(zenoh_config.build("client", connect=[self.endpoint], usrpwd=auth)) as s:
            return first_status(s, self.keys.status(service), timeout_s)

    def check_alive(self) -> None:
        dead = [c for c in self.children if not c.alive()]
        if dead:
            logs = "\n".join(f"--- {c.name}:\n{c.tail(8)}" for c in self.children)
            raise UpError(f"{dead[0].name} exited with {dead[0].proc.returncode}\n{logs}")

    def wait_for_end(self, progress=None, timeout_s: float | None = None, exit_on_veto: bool = True,
                     on_veto: Callable[[dict[str, Any]], None] | None = None) -> int:  # fmt: skip
        """The last tick of the scenario, as the in-process runner would have it.

        exit_on_veto False: a veto waits for `upaa reset` (the wall-clock timeout stands still while
        vetoed); on_veto(entry) is called once when each veto latches and once when it is reset."""
        duration, n_max = nominal_duration_s(self.cfg.task), max_ticks(self.cfg)
        timeout_s = timeout_s or 120.0 + 20.0 * n_max * self.cfg.robot.dt_s
        deadline, now, told = time.monotonic() + timeout_s, time.monotonic(), []
        while True:
            if self.collector.telemetry and not self.procs.opened:
                self.procs.open()
            end = self.collector.end_tick(duration, n_max, exit_on_veto)
            if end is not None:
                return end
            self.check_alive()
            log, before, now = list(self.collector.vetoes), now, time.monotonic()
            if not exit_on_veto and log and log[-1]["reset_tick"] is None:
                deadline += now - before  # waiting for a person is not the run being slow
            for entry in (e for e in log if on_veto is not None and e not in told):
                told.append(entry)
                on_veto(entry)
            if time.monotonic() > deadline:
                raise UpError(f"the run did not finish within {timeout_s:.0f} s")
            if progress is not None and self.collector.telemetry:
                progress(max(self.collector.telemetry), n_max, self.collector.progress_fields())
            time.sleep(0.2)

    def result(self, end: int, stop_first: bool = False) -> RunResult:
        """The run's result up to tick end. stop_first: the services are stopped once their own figures
        are in, so that they do not compete with the build (minutes for a 10-minute run)."""
        cpu = self.procs.percent() if self.procs else {}
        status = self.status("robot", 2.0)
        extra = latency_fields(status.metrics if status else None)
        extra.update(self.hold_fields(), cpu_percent=cpu)
        veto = self.collector.veto()
        extra["veto_reason"] = veto.veto_reason if veto else ""
        extra["veto_tick"] = veto.seq if veto else -1
        extra["veto_robot_tick"] = veto.basis_seq if veto else -1  # the robot tick the veto judged
        extra["vetoes"] = list(self.collector.vetoes)
        if stop_first:
            self.close()
        result = build_result(self.collector, end, extra)
        result.summary["vetoed"] = result.summary["vetoed"] or veto is not None
        return result

    def hold_fields(self) -> dict[str, Any]:
        """holds, hold_time_s and longest_hold_ms from the supervisor (if silent: its limits' count)."""
        status = self.status("supervisor", 2.0)
        if status is not None and "holds" in status.metrics:
            m = status.metrics
            return {"holds": int(m["holds"]), "hold_time_s": m["hold_time_s"],
                    "longest_hold_ms": m["longest_hold_ms"]}  # fmt: skip
        limits = self.collector.limits.copy()
        holds = limits[max(limits)].holds if limits else 0
        return {"holds": holds, "hold_time_s": None, "longest_hold_ms": None}

    def close(self) -> None:
        order = (*STOP_ORDER, "router")
        for child in sorted(self.children, key=lambda c: order.index(c.name)):
            child.stop()
        if self.session is not None:
            self.session.close()
            self.session = None
        self._tmp.cleanup()


def port_is_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:port (a socket in TIME_WAIT does not count, as for the router)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def run_distributed(cfg: Config, mode: str = "lockstep", progress=None, lowlatency: bool = False,
                    timeout_s: float | None = None, port: int = 0, on_start=None,
                    secure: bool = False, router: str | None = None, exit_on_veto: bool = True,
                    on_veto=None) -> RunResult:  # fmt: skip
    """Run the scenario over Zenoh: a router (or the one at router) and the four services.

    exit_on_veto (scripts, tests, benchmarks): the run ends at the first veto. False (`upaa up`): it
    waits for `upaa reset` and goes on, and Ctrl-C ends it with the summary of the run so far."""
    with System(cfg, mode, lowlatency, port, secure, router) as system:
        if on_start is not None:
            on_start(system)
        try:
            end = system.wait_for_end(progress, timeout_s, exit_on_veto, on_veto)
        except KeyboardInterrupt:
            if exit_on_veto or system.collector.last_tick() < 0:
                raise
            end = system.collector.last_tick()
        return system.result(end)
