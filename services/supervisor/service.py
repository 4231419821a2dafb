"""`upaa run supervisor`: the authoritative tank, the approved limits (the heartbeat) and the veto."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from upaa.common.tick import M_AXES
from upaa.common.wire.messages import Kill, Lifecycle, PPlus, Reset, RobotState, Telemetry, Veto
from upaa.services.shell.node import Arrival, DeadlockError, Mailbox, Node, Replies, Server, run_service
from upaa.services.shell.params import ParamShell
from upaa.services.shell.realtime import Deadline, GcPacer
from upaa.services.supervisor.core import SupervisorCore, SupervisorInputs

log = logging.getLogger("upaa.supervisor")
ESTIMATOR_WAIT_S = 2.0  # lockstep: p_plus(k-1) this late (wall clock) means the estimator went silent


def age(arrival: Arrival | None, now: float) -> float:
    """Seconds since the newest message arrived (infinite before the first)."""
    return math.inf if arrival is None else now - arrival.t


def content_age(answer: Arrival | None, states: Mailbox, now: float, dt: float) -> float:
    """Seconds since the state that an answer about robot tick seq (telemetry(k), p_plus(k)) goes back
    to arrived here, or since the answer did if that is longer: a service that falls behind answers
    on time but about old ticks (docs/architecture.md, "Content age"). A state this mailbox no longer
    holds (or lost on its way here) is dated from the newest one, one dt a tick before it."""
    if answer is None:
        return math.inf
    answered = states.get(answer.msg.seq)
    if answered is not None:
        return now - min(answer.t, answered.t)
    newest = states.newest()
    behind = newest.msg.seq - answer.msg.seq if newest is not None else 0
    return max(now - answer.t, now - newest.t + behind * dt) if behind > 0 else now - answer.t


class SupervisorShell:
    """Steps the core on telemetry (lockstep) or every 2 ms (realtime); publishes limits and vetoes."""

    def __init__(self, node: Node) -> None:
        self.node, self.cfg = node, node.cfg
        self.core = SupervisorCore(self.cfg)
        self.telemetry, self.states, self.p_plus = Mailbox(), Mailbox(), Mailbox()
        self.kills, self.resets = Mailbox(keep=8), Mailbox(keep=8)
        k = node.keys
        self.limits = Replies(node.publisher(k.limits))
        self.server = Server(node, self.telemetry, self.lockstep_step, self.limits.resend)  # lockstep
        if node.mode == "lockstep":
            node.subscribe(k.telemetry, Telemetry, self.telemetry, m=M_AXES, on_arrival=self.server.offer)
            node.subscribe(k.state, RobotState, self.states)
            node.subscribe(k.p_plus, PPlus, self.p_plus, m=M_AXES)
            self.takes: tuple[Callable[[float], Arrival | None], ...] = ()
        else:  # realtime: the newest of each, taken on this loop's own clock, at each tick (Node.poll)
            self.takes = (node.poll(k.telemetry, Telemetry, self.telemetry, m=M_AXES),
                           node.poll(k.state, RobotState, self.states),
                           node.poll(k.p_plus, PPlus, self.p_plus, m=M_AXES))  # fmt: skip
        node.subscribe(k.kill, Kill, self.kills, seq_of=lambda m: 0)
        node.subscribe(k.reset, Reset, self.resets, seq_of=lambda m: 0)
        self.put_veto = node.publisher(k.veto)
        self.params = ParamShell(node, self.core.params)
        self.kills_seen = self.resets_seen = 0
        self.seq = 0
        self.fallback_since_s = 0.0
        self.was_holding = False
        self.estimator_lost = False  # lockstep: the estimator fell silent, so its p_plus is not awaited
        node.metrics.update(self.core.holds.totals(0.0)._asdict())

    def operator(self) -> tuple[bool, bool]:
        """(kill, reset) requests that arrived since the last step."""
        kill, reset = self.kills.count > self.kills_seen, self.resets.count > self.resets_seen
        self.kills_seen, self.resets_seen = self.kills.count, self.resets.count
        return kill, reset

    def publish(self, k: int, inputs: SupervisorInputs) -> None:
        was = self.core.vetoed
        limits = self.core.step(k, inputs)
        self.limits.send(k, limits)
        self.params.publish_new()
        self.node.lifecycle, self.node.ticks = limits.lifecycle, k + 1
        if self.core.reset_refused_tick == k:
            self.node.last_error = f"reset refused at tick {k}: {self.core.reset_refused} still fails"
            log.warning("%s", self.node.last_error)
        if limits.veto and not was:
            why = f" ({self.core.holds.why_latched})" if limits.veto_reason.startswith("stale_") else ""
            self.node.last_error = f"veto {limits.veto_reason} at tick {k}{why}"
            log.warning("%s", self.node.last_error)
            self.put_veto(Veto(k, limits.veto_reason, time.monotonic()))
        fallback = self.core.estimator_fallback()
        if fallback != (self.fallback_since_s > 0.0):  # when it engaged, by this process's monotonic clock
            self.fallback_since_s = time.monotonic() if fallback else 0.0
        m = self.node.metrics  # updated in place: no new dict per tick; status() copies it
        m["tank_energy_j"], m["estimator_fallback"] = limits.tank_energy_j, float(fallback)
        m["estimator_fallback_since_s"] = self.fallback_since_s
        holding = limits.lifecycle == Lifecycle.HOLD
        if holding != self.was_holding:  # at most max_holds_per_min a minute: cheap enough to log
            log.info("%s at tick %d", f"HOLD ({limits.hold_reason})" if holding else "HOLD ended", k)
        if holding or self.was_holding or limits.holds != m["holds"]:  # one goes on, ends, or latched at once
            m.update(self.core.holds.totals(self.core.now_s)._asdict())
        self.was_holding = holding

    def lockstep_step(self, tel: Telemetry) -> None:
        """Tick k: telemetry(k), state(k) and p_plus(k-1), exactly the in-process inputs."""
        k, stop = tel.seq, self.node.stop
        state = self.states.wait_seq(k, stop).msg
        p_plus = None if k == 0 else self.lockstep_p_plus(k - 1)
        kill, reset = self.operator()
        self.publish(k, SupervisorInputs(tel, state, p_plus, kill, reset))

    def lockstep_p_plus(self, seq: int) -> PPlus | None:
        """p_plus(seq), awaited until ESTIMATOR_WAIT_S; then the estimator counts as silent (the core holds,
        then decays p_plus) and is not awaited again until it publishes. A silent estimator stays
        deterministic; when it speaks again, the tick it is heard at depends on timing."""
        if self.estimator_lost:
            arrival = self.p_plus.get(seq)
            self.estimator_lost = arrival is None
            return None if arrival is None else arrival.msg
        try:
            return self.p_plus.wait_seq(seq, self.node.stop, ESTIMATOR_WAIT_S).msg
        except DeadlockError:
            log.warning("estimator silent at tick %d: p_plus held, then decayed", seq + 1)
            self.estimator_lost = True
            return None

    def run_realtime(self) -> None:
        """Every 2 ms: integrate what arrived, grade freshness by wall clock, publish the heartbeat.

        A gap in this loop itself (the process was not scheduled) counts as a stale "heartbeat": the
        robot saw old limits and stopped, so the system holds and re-arms as for any stale input."""
        clock = Deadline(self.cfg.robot.dt_s, skip_missed=True)
        limit_s = self.cfg.supervisor.heartbeat_timeout_ms * 1e-3
        handled, pacer, last = -1, GcPacer(), time.monotonic()
        while not self.node.stop.is_set():
            self.node.deadline_misses += clock.wait()
            pacer.tick()
            for take in self.takes:
                take(last)  # the newest since the previous tick, dated at it: ages err towards stale
            now = time.monotonic()
            tel, state, pp = self.telemetry.newest(), self.states.newest(), self.p_plus.newest()
            dt = self.cfg.robot.dt_s
            ages = {"heartbeat": now - last, "state": age(state, now),
                    "telemetry": content_age(tel, self.states, now, dt)}  # fmt: skip
            last = now
            stale = frozenset(name for name, a in ages.items() if a > limit_s)
            fresh_tel = tel.msg if tel is not None and tel.msg.seq > handled else None
            if fresh_tel is not None:
                handled = fresh_tel.seq
            kill, reset = self.operator()
            inputs = SupervisorInputs(
                fresh_tel, state.msg if state else None, pp.msg if pp else None, kill, reset, stale,
                estimator_stale=content_age(pp, self.states, now, dt) > limit_s, now_s=now,
                stale_age_ms=1e3 * max((ages[n] for n in stale), default=0.0),
            )  # fmt: skip
            self.publish(self.seq, inputs)
            self.seq += 1

    def run(self) -> None:
        self.node.join()
        self.core.arm()
        if self.node.mode == "realtime":
            self.run_realtime()
        else:
            self.server.run()


def run(node: Node) -> int:
    return run_service(node, SupervisorShell(node).run)
