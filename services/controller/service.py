"""`upaa run controller`: state(k) and the approved limits in, speedj(k) and telemetry(k) out."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

from common.types import Limits, RobotState
from services.controller.core import ControllerCore
from services.controller.ft_source import make_ft_source
from services.node import Arrival, Mailbox, Node, run_service, serve
from services.realtime import GcPacer, Samples, tune_process
from services.robot.backends import make_controller_kinematics
from services.sim import initial_limits
from services.supervisor.core import SupervisorCore

PEERS = ("robot", "supervisor", "estimator")
DEADLOCK_S = 10.0


def run(node: Node) -> int:
    cfg = node.cfg
    kin, ik, n = make_controller_kinematics(cfg)
    core = ControllerCore(cfg, kin, ik)
    states, limits = Mailbox(), Mailbox()
    # realtime: state(k) is answered in Zenoh's callback thread, with no hand-off (the hot path)
    inline = node.mode == "realtime"
    on_arrival = (lambda a: on_state(a)) if inline else None  # on_state is defined below
    node.subscribe(node.keys.state, RobotState, states, n=n, on_arrival=on_arrival)
    node.subscribe(node.keys.limits, Limits, limits, m=3)
    put_speedj = node.publisher(node.keys.speedj)
    put_telemetry = node.publisher(node.keys.telemetry)
    first = initial_limits(SupervisorCore(cfg))  # limits(-1), as the in-process runner has it
    answered: dict[int, tuple] = {}  # seq -> output: a re-sent state(k) gets the same answer
    wait, compute = Samples(), Samples()  # arrival -> step starts; step starts -> speedj sent [s]
    pacer: list[GcPacer] = []
    node.metrics_fn = lambda: {**wait.percentiles_us("wait"), **compute.percentiles_us("compute"),
                               **(pacer[0].metrics() if pacer else {})}  # fmt: skip
    ready, busy, failed = threading.Event(), threading.Lock(), []

    def publish(out, t0: float | None = None) -> None:
        put_speedj(out.speedj)  # speedj first: it is on the robot's critical path
        if t0 is not None:
            compute.add(time.monotonic() - t0)
        put_telemetry(out.telemetry)

    sources = []  # the F/T source, opened once the robot (which serves the CAN adapter) is READY

    def measured(state: RobotState) -> tuple[RobotState, bool]:
        """The state with the configured F/T source's wrench, and whether that source is stale."""
        ft = sources[0]
        ft.request(state)
        now = state.timestamp if node.mode == "lockstep" else time.monotonic()
        wrench = ft.read(now)
        if wrench is not None:
            measured.last = wrench
        stale = ft.stale(now) or measured.last is None
        return (state if stale else replace(state, actual_TCP_force=measured.last)), stale

    measured.last = None

    def handle(state: RobotState, t0: float | None = None) -> None:
        state, ft_stale = measured(state)
        if node.mode == "lockstep":  # tick k uses limits(k-1), exactly as in process
            lim = first if state.seq == 0 else limits.wait_seq(state.seq - 1, DEADLOCK_S, node.stop).msg
        else:  # realtime: the newest approved limits
            newest = limits.newest()
            lim = newest.msg if newest else first
        out = core.step(state, lim, ft_stale)
        answered[state.seq] = out
        answered.pop(state.seq - 8, None)
        node.ticks += 1
        publish(out, t0)
        pacer[0].tick()  # after speedj(k) and telemetry(k) are out: off the critical path

    def on_state(arrival: Arrival) -> None:
        """Realtime: answer state(k) at once, in Zenoh's callback thread."""
        if not ready.is_set() or node.stop.is_set():
            return
        with busy:
            t0 = time.monotonic()
            wait.add(t0 - arrival.t)
            try:
                handle(arrival.msg, t0)
            except Exception as exc:  # re-raised by body(): the process exits, the watchdog stops the robot
                failed.append(exc)
                node.stop.set()

    def body() -> None:
        node.announce()
        node.wait_for_peers(PEERS, timeout_s=60.0)
        tune_process(cfg, "controller", node.mode == "realtime")  # links up: real-time from here
        # rtde: actual_TCP_force; can: SYNC, then wait for the TPDO pair. Lockstep waits long enough
        # that load never changes the result (staleness still counts ticks); realtime half a period.
        wait_ms = 200.0 if node.mode == "lockstep" else 0.5e3 * cfg.robot.dt_s
        sources.append(
            make_ft_source(cfg.ft, wait_ms=wait_ms) if cfg.ft.source == "can" else make_ft_source(cfg.ft)
        )
        node.closers.append(sources[0].close)
        pacer.append(GcPacer())
        if inline:
            ready.set()
            while not node.stop.wait(0.2):
                pass
            with busy:  # let a tick in flight finish before the session closes
                if failed:
                    raise failed[0]
                return
        resend = lambda seq: publish(answered[seq]) if seq in answered else None  # noqa: E731
        serve(node, states, handle, resend, every=node.mode == "lockstep", deadlock_s=DEADLOCK_S)

    return run_service(node, body)
