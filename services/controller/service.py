"""`upaa run controller`: state(k) and the approved limits in, speedj(k) and telemetry(k) out."""

from __future__ import annotations

import gc

from common.types import Limits, RobotState
from services.controller.core import ControllerCore
from services.node import Mailbox, Node, run_service, serve
from services.realtime import tune_process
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
    node.subscribe(node.keys.state, RobotState, states, n=n)
    node.subscribe(node.keys.limits, Limits, limits, m=3)
    put_speedj = node.publisher(node.keys.speedj)
    put_telemetry = node.publisher(node.keys.telemetry)
    first = initial_limits(SupervisorCore(cfg))  # limits(-1), as the in-process runner has it
    answered: dict[int, tuple] = {}  # seq -> output: a re-sent state(k) gets the same answer
    tune_process(cfg)

    def publish(out) -> None:
        put_speedj(out.speedj)  # speedj first: it is on the robot's critical path
        put_telemetry(out.telemetry)

    def handle(state: RobotState) -> None:
        if node.mode == "lockstep":  # tick k uses limits(k-1), exactly as in process
            lim = first if state.seq == 0 else limits.wait_seq(state.seq - 1, DEADLOCK_S, node.stop).msg
        else:  # realtime: the newest approved limits
            newest = limits.newest()
            lim = newest.msg if newest else first
        out = core.step(state, lim)
        answered[state.seq] = out
        answered.pop(state.seq - 8, None)
        node.ticks += 1
        publish(out)

    def body() -> None:
        node.announce()
        node.wait_for_peers(PEERS, timeout_s=60.0)
        gc.collect()
        gc.freeze()
        resend = lambda seq: publish(answered[seq]) if seq in answered else None  # noqa: E731
        serve(node, states, handle, resend, every=node.mode == "lockstep", deadlock_s=DEADLOCK_S)

    return run_service(node, body)
