"""`upaa run controller`: state(k) and the approved limits in, speedj(k) and telemetry(k) out."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from upaa.common import faults
from upaa.common.tick import M_AXES, initial_limits
from upaa.common.wire.messages import Lifecycle, Limits, RobotState
from upaa.services.controller.core import ControllerCore, ControllerOutput
from upaa.services.controller.ft_source import HeldWrench, make_ft_source
from upaa.services.shell.node import Arrival, Mailbox, Node, Replies, Server, run_service
from upaa.services.shell.params import ParamShell
from upaa.services.shell.realtime import GcPacer, Samples

log = logging.getLogger("upaa.controller")
TARE_WAIT_S = 5.0  # how long `upaa tare` waits for its window (50 ticks are 0.1 s)


class ControllerShell:
    """Answers state(k) with speedj(k), then telemetry(k).

    realtime: in Zenoh's callback thread, at once, with the newest limits (the hot path has no
    hand-off to another thread). lockstep: in order, each tick with limits(k-1), as in process.
    """

    def __init__(self, node: Node) -> None:
        self.node, self.cfg = node, node.cfg
        self.core = ControllerCore.for_robot(self.cfg)
        self.states, self.limits = Mailbox(), Mailbox()
        self.inline = node.mode == "realtime"
        k = node.keys
        self.put_speedj = node.publisher(k.speedj)
        self.put_telemetry = node.publisher(k.telemetry)
        self.replies = Replies(self.publish)  # a re-sent state(k) gets the same answer
        self.server = Server(node, self.states, self.handle, self.replies.resend)  # lockstep
        node.subscribe(k.state, RobotState, self.states, n=self.core.kin.n,
                       on_arrival=self.on_state if self.inline else self.server.offer)  # fmt: skip
        node.subscribe(k.limits, Limits, self.limits, m=M_AXES)
        self.first = initial_limits(self.cfg)  # limits(-1), as the in-process runner has it
        self.fault_slow = faults.schedule(self.cfg.scenario.faults, "controller.slow")
        self.stale_s = self.cfg.supervisor.heartbeat_timeout_ms * 1e-3
        self.wait, self.compute = (
            Samples(),
            Samples(),
        )  # arrival -> step starts; step starts -> speedj sent [s]
        self.ft: HeldWrench | None = None  # opened once the robot (which serves the CAN adapter) is READY
        self.pacer: GcPacer | None = None
        self.ready, self.busy = threading.Event(), threading.Lock()
        self.failed: list[BaseException] = []
        node.metrics_fn = self.metrics
        node.answer(k.tare, self.on_tare, exact=True)
        self.params = ParamShell(node, self.core.params)

    def metrics(self) -> dict[str, float]:
        """The hot path's timings, computed when the status is asked for."""
        pacer = self.pacer.metrics() if self.pacer else {}
        bias = {f"ft_bias_{a}_n": float(v) for a, v in zip("xyz", self.core.ft.tare, strict=True)}
        timings = {**self.wait.percentiles_us("wait"), **self.compute.percentiles_us("compute"), **pacer}
        can = getattr(self.ft.source, "stats", None) if self.ft is not None else None  # ft.source = "can"
        answers = (
            {}
            if can is None
            else {f"ft_can_{n}": float(getattr(can, n)) for n in ("accepted", "timeouts", "late")}
        )
        return {**timings, **bias, **answers, "reanchors": float(self.core.reanchors)}

    def on_tare(self, payload: bytes) -> dict[str, Any]:
        """`upaa tare`: taken at the next tick; the reply waits for the window of ft.tare_ticks samples."""
        before = self.core.tare_outcome
        self.core.tare_requests += 1
        deadline = time.monotonic() + TARE_WAIT_S
        while self.core.tare_outcome is before and time.monotonic() < deadline:
            time.sleep(0.005)
        out = self.core.tare_outcome
        if out is before:
            return {"service": "controller", "accepted": False, "reason": f"no tick within {TARE_WAIT_S:g} s"}
        (log.info if out.accepted else log.warning)("tare at tick %d: %s", out.tick, out.reason or out.bias_n)
        return {"service": "controller", "source": self.cfg.ft.source, **out._asdict()}

    def publish(self, out: ControllerOutput, t0: float | None = None) -> None:
        self.put_speedj(out.speedj)  # speedj first: it is on the robot's critical path
        if t0 is not None:
            self.compute.add(time.monotonic() - t0)
        self.put_telemetry(out.telemetry)

    def measured(self, state: RobotState) -> tuple[RobotState, bool]:
        """The state with the configured F/T source's wrench, and whether that source is stale."""
        return self.ft.measured(state, state.timestamp if self.node.mode == "lockstep" else time.monotonic())

    def handle(self, state: RobotState, t0: float | None = None) -> None:
        if faults.active(self.fault_slow, state.seq * self.cfg.robot.dt_s):
            time.sleep(faults.SLOW_S)  # controller.slow: longer than a period (the result is the same)
        state, ft_stale = self.measured(state)
        if self.node.mode == "lockstep":  # tick k uses limits(k-1), exactly as in process
            lim = self.first if state.seq == 0 else self.limits.wait_seq(state.seq - 1, self.node.stop).msg
        else:  # realtime: the newest approved limits; stale ones (the robot has stopped) freeze as a HOLD
            newest = self.limits.newest()
            lim = newest.msg if newest else self.first
            if newest is not None and t0 - newest.t > self.stale_s and lim.lifecycle == Lifecycle.RUNNING:
                lim = lim._replace(lifecycle=Lifecycle.HOLD)
        out = self.core.step(state, lim, ft_stale)
        self.node.ticks += 1
        self.node.lifecycle = lim.lifecycle
        self.replies.remember(state.seq, out)
        self.publish(out, t0)
        self.params.publish_new()
        self.pacer.tick()  # after speedj(k) and telemetry(k) are out: off the critical path

    def on_state(self, arrival: Arrival) -> None:
        """Realtime: answer state(k) at once, in Zenoh's callback thread."""
        if not self.ready.is_set() or self.node.stop.is_set():
            return
        with self.busy:
            t0 = time.monotonic()
            self.wait.add(t0 - arrival.t)
            try:
                self.handle(arrival.msg, t0)
            except Exception as exc:  # re-raised by run(): the process exits, the watchdog stops the robot
                self.failed.append(exc)
                self.node.stop.set()

    def open_ft(self) -> None:
        """rtde: actual_TCP_force; can: SYNC, then wait for the TPDO pair. Lockstep waits long enough
        that load never changes the result (staleness still counts ticks); realtime half a period."""
        ft = self.cfg.ft
        wait_ms = 200.0 if self.node.mode == "lockstep" else 0.5e3 * self.cfg.robot.dt_s
        source = make_ft_source(ft, wait_ms=wait_ms) if ft.source == "can" else make_ft_source(ft)
        self.node.closers.append(source.close)
        self.ft = HeldWrench(source)

    def run(self) -> None:
        self.node.join()
        self.open_ft()
        self.pacer = GcPacer()
        if not self.inline:
            self.server.run()
            return
        self.ready.set()
        while not self.node.stop.wait(0.2):
            pass
        with self.busy:  # let a tick in flight finish before the session closes
            if self.failed:
                raise self.failed[0]


def run(node: Node) -> int:
    return run_service(node, ControllerShell(node).run)
