"""`upaa run supervisor`: the authoritative tank, the approved limits (the heartbeat) and the veto."""

from __future__ import annotations

import time

from upaa.common.tick import M_AXES
from upaa.common.wire.messages import Kill, PPlus, Reset, RobotState, Telemetry, Veto
from upaa.services.shell.node import Mailbox, Node, Replies, run_service, serve
from upaa.services.shell.realtime import Deadline, GcPacer
from upaa.services.supervisor.core import SupervisorCore, SupervisorInputs


class SupervisorShell:
    """Steps the core on telemetry (lockstep) or every 2 ms (realtime); publishes limits and vetoes."""

    def __init__(self, node: Node) -> None:
        self.node, self.cfg = node, node.cfg
        self.core = SupervisorCore(self.cfg)
        self.telemetry, self.states, self.p_plus = Mailbox(), Mailbox(), Mailbox()
        self.kills, self.resets = Mailbox(keep=8), Mailbox(keep=8)
        k = node.keys
        node.subscribe(k.telemetry, Telemetry, self.telemetry, m=M_AXES)
        node.subscribe(k.state, RobotState, self.states)
        node.subscribe(k.p_plus, PPlus, self.p_plus, m=M_AXES)
        node.subscribe(k.kill, Kill, self.kills, seq_of=lambda m: 0)
        node.subscribe(k.reset, Reset, self.resets, seq_of=lambda m: 0)
        self.limits = Replies(node.publisher(k.limits))
        self.put_veto = node.publisher(k.veto)
        self.kills_seen = self.resets_seen = 0
        self.seq = 0
        self.fallback_since_s = 0.0

    def operator(self) -> tuple[bool, bool]:
        """(kill, reset) requests that arrived since the last step."""
        kill, reset = self.kills.count > self.kills_seen, self.resets.count > self.resets_seen
        self.kills_seen, self.resets_seen = self.kills.count, self.resets.count
        return kill, reset

    def publish(self, k: int, inputs: SupervisorInputs) -> None:
        was = self.core.vetoed
        limits = self.core.step(k, inputs)
        self.limits.send(k, limits)
        self.node.lifecycle, self.node.ticks = limits.lifecycle, k + 1
        if limits.veto and not was:
            self.node.last_error = f"veto {limits.veto_reason} at tick {k}"
            self.put_veto(Veto(k, limits.veto_reason, time.monotonic()))
        fallback = self.core.estimator_fallback()
        if fallback != (self.fallback_since_s > 0.0):  # when it engaged, by this process's monotonic clock
            self.fallback_since_s = time.monotonic() if fallback else 0.0
        m = self.node.metrics  # updated in place: no new dict per tick; status() copies it
        m["tank_energy_j"], m["estimator_fallback"] = limits.tank_energy_j, float(fallback)
        m["estimator_fallback_since_s"] = self.fallback_since_s

    def lockstep_step(self, tel: Telemetry) -> None:
        """Tick k: telemetry(k), state(k) and p_plus(k-1), exactly the in-process inputs."""
        k, stop = tel.seq, self.node.stop
        state = self.states.wait_seq(k, stop).msg
        p_plus = None if k == 0 else self.p_plus.wait_seq(k - 1, stop).msg
        kill, reset = self.operator()
        self.publish(k, SupervisorInputs(tel, state, p_plus, kill, reset))

    def run_realtime(self) -> None:
        """Every 2 ms: integrate what arrived, check freshness by wall clock, publish the heartbeat."""
        clock, limit_s = Deadline(self.cfg.robot.dt_s), self.cfg.supervisor.heartbeat_timeout_ms * 1e-3
        handled, pacer = -1, GcPacer()
        while not self.node.stop.is_set():
            self.node.deadline_misses += clock.wait()
            pacer.tick()
            now = time.monotonic()
            tel, state, pp = self.telemetry.newest(), self.states.newest(), self.p_plus.newest()
            stale = frozenset(name for name, a in (("state", state), ("telemetry", tel))
                              if a is None or now - a.t > limit_s)  # fmt: skip
            fresh_tel = tel.msg if tel is not None and tel.msg.seq > handled else None
            if fresh_tel is not None:
                handled = fresh_tel.seq
            kill, reset = self.operator()
            inputs = SupervisorInputs(
                fresh_tel, state.msg if state else None, pp.msg if pp else None, kill, reset, stale,
                estimator_stale=pp is None or now - pp.t > limit_s,
            )  # fmt: skip
            self.publish(self.seq, inputs)
            self.seq += 1

    def run(self) -> None:
        self.node.join()
        self.core.arm()
        if self.node.mode == "realtime":
            self.run_realtime()
        else:
            serve(self.node, self.telemetry, self.lockstep_step, self.limits.resend, every=True)


def run(node: Node) -> int:
    return run_service(node, SupervisorShell(node).run)
