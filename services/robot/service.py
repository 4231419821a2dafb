"""`upaa run robot`: the RTDE-like stand-in on Zenoh; it owns the 500 Hz clock."""

from __future__ import annotations

import gc
import time

from common.messages import Stop, Truth, Veto
from common.types import Lifecycle, Limits, RobotState, SpeedJ
from services.node import Arrival, DeadlockError, Mailbox, Node, run_service
from services.realtime import Deadline, LatencyLog, tune_process
from services.robot.backends import make_backend
from services.robot.rtde import RtdeCore

PEERS = ("controller", "supervisor", "estimator")
DEADLOCK_S = 10.0  # lockstep: give up when a message is this late (an error, never a veto)


class RobotShell:
    """Publishes state(k); applies the newest speedj from the locked controller, gated by limits."""

    def __init__(self, node: Node) -> None:
        self.node, self.cfg = node, node.cfg
        backend = make_backend(self.cfg)
        self.core = RtdeCore(backend.plant, self.cfg)
        self.speedj, self.limits, self.stops = Mailbox(), Mailbox(), Mailbox(keep=8)
        k = node.keys
        node.subscribe(k.speedj, SpeedJ, self.speedj, n=backend.plant.n_joints)
        node.subscribe(k.limits, Limits, self.limits, m=3)
        node.subscribe(k.stop, Stop, self.stops)
        node.subscribe(k.veto, Veto, self.stops)
        self.put_state = node.publisher(k.state)
        self.put_truth = node.publisher(k.truth)
        self.controller_zid = ""  # locked at arming
        self.foreign = 0  # speedj from any other sender
        self.stops_seen = 0
        self.latency = LatencyLog()
        self.published_t: dict[int, float] = {}
        self.ft_device = self._ft_device()

    def _ft_device(self):
        """With ft.source = "can", the F/T sensor answers SYNC on an emulated SLCAN adapter."""
        ft = self.cfg.ft
        if ft.source != "can":
            return None
        from services.robot.ft_can_sensor import FtCanDevice

        prefix = "socket://127.0.0.1:"
        if not ft.can_channel.startswith(prefix):
            raise ValueError(f"ft.can_channel must be {prefix}PORT for the stand-in, got {ft.can_channel!r}")
        device = FtCanDevice(port=int(ft.can_channel[len(prefix) :]), node_id=ft.can_node_id)
        self.node.closers.append(device.close)
        return device

    def publish(self, state: RobotState) -> None:
        if self.ft_device is not None:
            self.ft_device.set_wrench(state.actual_TCP_force)  # before state(k): SYNC(k) gets w(k)
            pull_s = self.cfg.scenario.ft_pull_s
            self.ft_device.sensor.answering = not (pull_s > 0.0 and state.timestamp >= pull_s)
        self.published_t[state.seq] = time.monotonic()
        self.put_state(state)
        self.put_truth(Truth(state.seq, self.core.reading.box_pos))
        self.published_t.pop(state.seq - 64, None)

    def accept(self, arrival: Arrival | None) -> SpeedJ | None:
        """The command, if it comes from the controller locked at arming."""
        if arrival is None:
            return None
        if not self.controller_zid and self.node.lifecycle >= Lifecycle.ARMED:
            self.controller_zid = arrival.zid
        if arrival.zid != self.controller_zid:
            self.foreign += 1
            self.node.extra_rejected = self.foreign
            return None
        return arrival.msg

    def gate(self, lim: Arrival | None, now: float) -> tuple[bool, bool]:
        """(enabled, veto): moving needs fresh limits, RUNNING and no veto; a stop or veto is obeyed."""
        veto = self.stops.count > self.stops_seen
        self.stops_seen = self.stops.count
        if lim is None:
            return False, veto
        limits: Limits = lim.msg
        veto = veto or limits.veto
        fresh = (
            self.node.mode == "lockstep" or (now - lim.t) * 1e3 <= self.cfg.supervisor.heartbeat_timeout_ms
        )
        if limits.lifecycle in (Lifecycle.ARMED, Lifecycle.RUNNING):
            self.node.lifecycle = limits.lifecycle
        if not veto and self.core.protective:
            self.core.unlock_protective_stop()  # refused for 5 s after the stop, as on a UR
        return fresh and limits.lifecycle == Lifecycle.RUNNING and not veto, veto

    def record_latency(self, seq: int) -> None:
        arrival, t_pub = self.speedj.get(seq), self.published_t.get(seq)
        if arrival is not None and t_pub is not None:
            self.latency.add(arrival.t - t_pub)

    def run_lockstep(self) -> None:
        """Advance to k+1 only holding speedj(k) and limits(k); speedj(k-1) acts over [t(k), t(k+1))."""
        state = self.core.reset()
        pending: SpeedJ | None = None
        while not self.node.stop.is_set():
            k = state.seq
            self.publish(state)
            arrival = self._wait_speedj(k, state)
            lim = self.limits.wait_seq(k, DEADLOCK_S, self.node.stop)
            self.record_latency(k)
            enabled, veto = self.gate(lim, time.monotonic())
            state = self.core.tick(pending, enabled, veto)
            pending = self.accept(arrival)
            self.node.ticks = state.seq
            self.node.metrics = self.latency.metrics()

    def _wait_speedj(self, k: int, state: RobotState) -> Arrival:
        """speedj(k); state(0) is re-sent until answered, since peers may still be subscribing."""
        if k > 0:
            return self.speedj.wait_seq(k, DEADLOCK_S, self.node.stop)
        deadline = time.monotonic() + DEADLOCK_S
        while True:
            try:
                return self.speedj.wait_seq(0, 0.1, self.node.stop)
            except DeadlockError:
                if time.monotonic() > deadline or self.node.stop.is_set():
                    raise
                self.publish(state)

    def run_realtime(self) -> None:
        """Absolute 2 ms deadlines; the newest command is applied; a missing one trips the watchdog."""
        state = self.core.reset()
        pending: SpeedJ | None = None
        taken = self.speedj.count
        clock = Deadline(self.cfg.robot.dt_s)
        gc.collect()
        gc.freeze()
        self.publish(state)
        while not self.node.stop.is_set():
            self.node.deadline_misses += clock.wait()
            now = time.monotonic()
            k = state.seq
            if self.speedj.get(k) is None:
                self.latency.miss()  # speedj(k) not received before tick k+1
            self.record_latency(k)
            enabled, veto = self.gate(self.limits.newest(), now)
            state = self.core.tick(pending, enabled, veto)
            self.publish(state)
            fresh, taken = self.speedj.count > taken, self.speedj.count
            pending = self.accept(self.speedj.newest()) if fresh else None
            self.node.ticks = state.seq
            if state.seq % 250 == 0:
                self.node.metrics = {**self.latency.metrics(), **clock.metrics(), "ticks": float(state.seq)}


def run(node: Node) -> int:
    shell = RobotShell(node)
    tune_process(node.cfg)

    def body() -> None:
        node.announce()
        node.wait_for_peers(PEERS, timeout_s=60.0)
        shell.run_lockstep() if node.mode == "lockstep" else shell.run_realtime()

    return run_service(node, body)
