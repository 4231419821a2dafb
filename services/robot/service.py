"""`upaa run robot` (the stand-in) and `upaa run robot-ur` (a real UR10e) on Zenoh; it owns the 500 Hz clock.

Both have the same Zenoh interface; the robot core behind it is chosen by robot.env (backends.ROBOTS).
Only the stand-in publishes ground truth, and it can serve RTDE itself on 127.0.0.1:robot.rtde_port.
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import sys
import time

import numpy as np

from upaa.common import faults
from upaa.common.config import Config
from upaa.common.tick import M_AXES
from upaa.common.wire.messages import Lifecycle, Limits, RobotState, SpeedJ, Stop, Truth, Veto
from upaa.services.robot.backends import Robot, make_robot
from upaa.services.robot.contract import watchdog_ticks
from upaa.services.shell.node import DEADLOCK_S, Arrival, DeadlockError, Mailbox, Node, Server, run_service
from upaa.services.shell.realtime import Deadline, GcPacer, LatencyLog
from upaa.services.shell.security import Credentials

log = logging.getLogger("upaa.robot")
PUBLISHED_KEEP = 64  # publication times kept: a speedj later than this many ticks is not timed


class RobotShell:
    """Publishes state(k); applies the newest speedj from the locked controller, gated by limits."""

    def __init__(self, node: Node, robot: Robot | None = None) -> None:
        """robot: the core to step (default: make_robot(cfg), which connects a real UR)."""
        self.node, self.cfg = node, node.cfg
        self.robot = robot if robot is not None else make_robot(self.cfg)
        node.closers.append(self.robot.close)
        if not self.robot.simulated and node.mode == "lockstep":
            raise ValueError("a real robot runs in realtime mode only: it does not wait for lockstep")
        self.core = self.robot.core
        self.speedj, self.limits, self.stops = Mailbox(), Mailbox(), Mailbox(keep=8)
        k = node.keys
        node.subscribe(k.speedj, SpeedJ, self.speedj, n=self.robot.n_joints)
        self.server = Server(node, self.limits, self.lockstep_tick, lambda seq: None)  # lockstep
        node.subscribe(k.limits, Limits, self.limits, m=M_AXES,
                       on_arrival=self.server.offer if node.mode == "lockstep" else None)  # fmt: skip
        node.subscribe(k.stop, Stop, self.stops)
        node.subscribe(k.veto, Veto, self.stops)
        self.put_state = node.publisher(k.state)
        self.put_truth = node.publisher(k.truth) if self.robot.truth is not None else None
        self.controller_zid = ""  # locked at arming
        self.foreign = 0  # speedj from any other sender
        self.stops_seen = 0
        self.basis_ticks = watchdog_ticks(self.cfg.robot)  # limits judging a tick this old are stale
        self.stale_limits = 0  # realtime ticks not enabled because the limits judged an old tick
        self.late_limits = 0  # realtime ticks not enabled because the newest limits arrived too long ago
        self.latency = LatencyLog()
        self.published_t: dict[int, float] = {}
        self.ft_device = self._ft_device()
        self.ft_silent = faults.schedule(self.cfg.scenario.faults, "ft.silent")
        self.rtde_server = self._rtde_server()

    def _rtde_server(self):
        """The stand-in serves RTDE on 127.0.0.1:robot.rtde_port (0: off); a real UR serves its own."""
        port = self.cfg.robot.rtde_port
        if port <= 0 or not self.robot.simulated:
            return None
        from upaa.services.robot.rtde_server import RtdeServer

        try:
            server = RtdeServer("127.0.0.1", port)
        except OSError as exc:
            taken = " (in use)" if exc.errno == errno.EADDRINUSE else ""
            raise RuntimeError(f"robot.rtde_port: cannot listen on 127.0.0.1:{port}{taken}: {exc}") from None
        self.node.closers.append(server.close)
        log.info("RTDE wire server on 127.0.0.1:%d", server.port)
        return server

    def _ft_device(self):
        """With ft.source = "can", the stand-in's F/T sensor answers SYNC on an emulated SLCAN adapter."""
        ft = self.cfg.ft
        if ft.source != "can" or not self.robot.simulated:
            return None
        from upaa.services.robot.sim.ft_can_sensor import FtCanDevice

        prefix = "socket://127.0.0.1:"
        if not ft.can_channel.startswith(prefix):
            raise ValueError(f"ft.can_channel must be {prefix}PORT for the stand-in, got {ft.can_channel!r}")
        device = FtCanDevice(port=int(ft.can_channel[len(prefix) :]), node_id=ft.can_node_id)
        self.node.closers.append(device.close)
        return device

    def publish(self, state: RobotState) -> None:
        if self.ft_device is not None:
            if np.isfinite(state.actual_TCP_force).all():  # a NaN cannot travel in int16: keep the last
                self.ft_device.set_wrench(state.actual_TCP_force)  # before state(k): SYNC(k) gets w(k)
            # ft.silent: the sensor stops answering SYNC, by tick time (seq x dt) in every mode
            self.ft_device.sensor.answering = not faults.active(
                self.ft_silent, state.seq * self.cfg.robot.dt_s
            )
        self.published_t[state.seq] = time.monotonic()
        self.put_state(state)
        if self.put_truth is not None:
            self.put_truth(Truth(state.seq, self.robot.truth()))
        if self.rtde_server is not None:
            self.rtde_server.publish(state)
        self.published_t.pop(state.seq - PUBLISHED_KEEP, None)

    def counter_metrics(self) -> dict[str, float]:
        """The core's counters and the RTDE server's, for the status reply (a few cheap numbers)."""
        c = self.core.counters
        names = [f.name for f in dataclasses.fields(c) if f.name != "last_error"]
        out = {f"robot_{name}": float(getattr(c, name)) for name in names}
        out["robot_stale_limits"] = float(self.stale_limits)
        out["robot_late_limits"] = float(self.late_limits)
        if self.rtde_server is not None:
            server, rc = self.rtde_server, self.rtde_server.counters
            out["rtde_clients"] = float(server.client_count)
            out["rtde_connections"] = float(rc.connections)
            out["rtde_garbage_disconnects"] = float(rc.garbage_disconnects)
        return out

    def accept(self, arrival: Arrival | None) -> SpeedJ | None:
        """The command, if it comes from the controller locked at arming."""
        if arrival is None:
            return None
        if not self.controller_zid:  # before arming no sender is locked, so none is foreign yet
            if self.node.lifecycle < Lifecycle.ARMED:
                return None
            self.controller_zid = arrival.zid
        if arrival.zid != self.controller_zid:
            self.foreign += 1
            self.node.extra_rejected = self.foreign
            return None
        return arrival.msg

    def gate(self, lim: Arrival | None, now: float, k: int) -> tuple[bool, bool]:
        """(enabled, veto) at tick k: moving needs fresh limits, RUNNING and no veto; a stop or veto is
        obeyed.

        Not enabled (stale limits, HOLD, ARMED) the core stops at the fixed deceleration without a
        latch: the controlled stop of a HOLD. A veto is a latched protective stop. In realtime, fresh
        limits arrived within heartbeat_timeout_ms and judged a tick less than watchdog_ms before k: a
        backlog can deliver old limits in time (docs/architecture.md, "Content age")."""
        veto = self.stops.count > self.stops_seen
        self.stops_seen = self.stops.count
        if lim is None:
            return False, veto
        limits: Limits = lim.msg
        veto = veto or limits.veto
        if limits.lifecycle in (Lifecycle.ARMED, Lifecycle.RUNNING, Lifecycle.HOLD):
            self.node.lifecycle = limits.lifecycle
        if not veto and self.core.protective:
            self.core.unlock_protective_stop()  # refused for 5 s after the stop, as on a UR
        running = limits.lifecycle == Lifecycle.RUNNING and not veto
        if self.node.mode == "lockstep" or not running:
            return running, veto
        if (now - lim.t) * 1e3 > self.cfg.supervisor.heartbeat_timeout_ms:
            self.late_limits += 1
            return False, veto
        if k - limits.basis_seq >= self.basis_ticks:
            self.stale_limits += 1
            return False, veto
        return True, veto

    def latency_s(self, seq: int) -> float | None:
        """state(seq) published -> speedj(seq) received [s], None if either is unknown."""
        arrival, t_pub = self.speedj.get(seq), self.published_t.get(seq)
        return None if arrival is None or t_pub is None else arrival.t - t_pub

    def record_latency(self, k: int) -> None:
        """Time every speedj received since the last call, up to the newest state k: a late one too."""
        newest = self.speedj.newest()
        if newest is not None:  # a sender's seq beyond k answers no state: not timed, nor a bound
            self.latency.record_upto(min(newest.msg.seq, k), self.latency_s, PUBLISHED_KEEP)

    def run_lockstep(self) -> None:
        """Advance to k+1 only holding speedj(k) and limits(k); speedj(k-1) acts over [t(k), t(k+1)).

        After state(0) is answered, each tick runs as limits(k) arrives, in its callback (a Server)."""
        self.state = self.core.reset()
        self.pending: SpeedJ | None = None
        self.node.metrics_fn = lambda: {**self.latency.metrics(), **self.counter_metrics()}  # when asked
        self.publish(self.state)
        self._wait_first_answer(self.state)
        self.server.run()

    def lockstep_tick(self, limits: Limits) -> None:
        """limits(k) and speedj(k) in, state(k+1) out."""
        k = self.state.seq
        if limits.seq != k:  # the Server hands limits over in seq order, one per tick
            raise RuntimeError(f"lockstep: limits({limits.seq}) at tick {k}")
        arrival = self.speedj.wait_seq(k, self.node.stop)
        self.record_latency(k)
        enabled, veto = self.gate(self.limits.get(k), time.monotonic(), k)
        self.state = self.core.tick(self.pending, enabled, veto)
        self.pending = self.accept(arrival)
        self.node.ticks = self.state.seq
        self.publish(self.state)

    def _wait_first_answer(self, state: RobotState) -> None:
        """speedj(0); state(0) is re-sent until answered, since peers may still be subscribing."""
        deadline = time.monotonic() + DEADLOCK_S
        while True:
            try:
                self.speedj.wait_seq(0, self.node.stop, 0.1)
                return
            except DeadlockError:
                if time.monotonic() > deadline:
                    raise
                self.publish(state)

    def run_realtime(self) -> None:
        """Absolute 2 ms deadlines; the newest command is applied; a missing one trips the watchdog."""
        if self.robot.simulated:  # the measured time at each tick, as a UR stamps its own
            start_s = time.monotonic()
            self.core.clock = lambda: time.monotonic() - start_s
        state = self.core.reset()
        pending: SpeedJ | None = None
        taken = self.speedj.count
        clock = Deadline(self.cfg.robot.dt_s)
        pacer = GcPacer()  # freezes the start-up heap; collects only here, before state(k+1)
        self.node.metrics_fn = lambda: {**self.latency.metrics(), **clock.metrics(), **pacer.metrics(),
                                        **self.counter_metrics()}  # fmt: skip
        self.publish(state)
        while not self.node.stop.is_set():
            self.node.deadline_misses += clock.wait()
            now = time.monotonic()
            k = state.seq
            running = self.node.lifecycle == Lifecycle.RUNNING
            self.latency.running_ticks += running
            if self.speedj.get(k) is None:  # speedj(k) not received before tick k+1
                self.latency.miss(running)
            self.record_latency(k)
            pacer.tick()
            enabled, veto = self.gate(self.limits.newest(), now, k)
            state = self.core.tick(pending, enabled, veto)
            self.publish(state)
            fresh, taken = self.speedj.count > taken, self.speedj.count
            pending = self.accept(self.speedj.newest()) if fresh else None
            self.node.ticks = state.seq
            self.node.metrics["ticks"] = float(state.seq)  # the rest is computed when status is asked
        pacer.close()

    def run(self) -> None:
        self.node.join()
        self.run_lockstep() if self.node.mode == "lockstep" else self.run_realtime()


def run(node: Node, robot: Robot | None = None) -> int:
    try:
        shell = RobotShell(node, robot)
    except BaseException:
        node.close()  # closes the robot too (a closer), and the RTDE server if it started
        raise
    return run_service(node, shell.run)


def main_ur(cfg: Config, endpoint: str, mode: str = "realtime", lowlatency: bool = False,
            auth: Credentials | None = None) -> int:  # fmt: skip
    """`upaa run robot-ur`: connect the UR first (a one-line error, quickly, if it is unreachable), then
    join the system as the robot service (auth: secure mode, as upaa.services.shell.node.Node takes it).
    1: the UR is unreachable or was lost; 2: a bad setting. A router that refuses raises zenoh.ZError."""
    from upaa.services.robot.ur import UrConnectionError

    def fail(code: int, text: str) -> int:
        print(f"upaa run robot-ur: {text}", file=sys.stderr)
        return code

    if mode != "realtime":
        return fail(2, "a real robot runs in realtime mode only (--mode realtime)")
    try:
        robot = make_robot(cfg)
    except UrConnectionError as exc:
        return fail(1, str(exc))
    try:
        node = Node("robot", cfg, endpoint, mode, lowlatency=lowlatency, auth=auth)
    except BaseException:
        robot.close()
        raise
    try:
        return run(node, robot)
    except UrConnectionError as exc:  # lost mid-run: ur_rtde's watchdog stops the arm
        return fail(1, str(exc))
