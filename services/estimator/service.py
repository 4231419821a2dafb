"""`upaa run estimator`: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

from common.types import PPlus, Telemetry
from services.estimator.core import EstimatorCore
from services.node import Mailbox, Node, run_service, serve
from services.realtime import tune_process

PEERS = ("robot", "controller", "supervisor")
DEADLOCK_S = 10.0


def run(node: Node) -> int:
    core = EstimatorCore(node.cfg)
    telemetry = Mailbox()
    node.subscribe(node.keys.telemetry, Telemetry, telemetry, m=3)
    put_p_plus = node.publisher(node.keys.p_plus)
    sent: dict[int, PPlus] = {}

    def handle(tel: Telemetry) -> None:
        out = core.step(tel)
        out = PPlus(out.seq, out.p_plus_w.copy())
        sent[tel.seq] = out
        sent.pop(tel.seq - 8, None)
        node.ticks += 1
        put_p_plus(out)

    def body() -> None:
        node.announce()
        node.wait_for_peers(PEERS, timeout_s=60.0)
        tune_process(node.cfg, "estimator", node.mode == "realtime")  # links up: real-time from here
        resend = lambda seq: put_p_plus(sent[seq]) if seq in sent else None  # noqa: E731
        serve(node, telemetry, handle, resend, every=True, deadlock_s=DEADLOCK_S)

    return run_service(node, body)
