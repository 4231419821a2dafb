"""`upaa run supervisor`: the authoritative tank, the approved limits (the heartbeat) and the veto."""

from __future__ import annotations

import time

from common.messages import Kill, Reset, Veto
from common.types import Limits, PPlus, RobotState, Telemetry
from services.node import Mailbox, Node, run_service, serve
from services.realtime import Deadline, GcPacer, tune_process
from services.supervisor.core import SupervisorCore, SupervisorInputs

PEERS = ("robot", "controller", "estimator")
DEADLOCK_S = 10.0


class SupervisorShell:
    def __init__(self, node: Node) -> None:
        self.node, self.cfg = node, node.cfg
        self.core = SupervisorCore(self.cfg)
        self.telemetry, self.states, self.p_plus = Mailbox(), Mailbox(), Mailbox()
        self.kills, self.resets = Mailbox(keep=8), Mailbox(keep=8)
        k, n = node.keys, None
        node.subscribe(k.telemetry, Telemetry, self.telemetry, m=3)
        node.subscribe(k.state, RobotState, self.states, n=n)
        node.subscribe(k.p_plus, PPlus, self.p_plus, m=3)
        node.subscribe(k.kill, Kill, self.kills, seq_of=lambda m: 0)
        node.subscribe(k.reset, Reset, self.resets, seq_of=lambda m: 0)
        self.put_limits = node.publisher(k.limits)
        self.put_veto = node.publisher(k.veto)
        self.sent: dict[int, Limits] = {}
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
        self.sent[k] = limits
        self.sent.pop(k - 8, None)
        self.put_limits(limits)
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
        state = self.states.wait_seq(k, DEADLOCK_S, stop).msg
        p_plus = None if k == 0 else self.p_plus.wait_seq(k - 1, DEADLOCK_S, stop).msg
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


def run(node: Node) -> int:
    shell = SupervisorShell(node)

    def body() -> None:
        node.announce()
        node.wait_for_peers(PEERS, timeout_s=60.0)
        tune_process(node.cfg, "supervisor", node.mode == "realtime")  # links up: real-time from here
        shell.core.arm()
        if node.mode == "realtime":
            shell.run_realtime()
            return
        resend = lambda seq: shell.put_limits(shell.sent[seq]) if seq in shell.sent else None  # noqa: E731
        serve(node, shell.telemetry, shell.lockstep_step, resend, every=True, deadlock_s=DEADLOCK_S)

    return run_service(node, body)
