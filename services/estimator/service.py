"""`upaa run estimator`: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

from upaa.common.tick import M_AXES
from upaa.common.wire.messages import PPlus, Telemetry
from upaa.services.estimator.core import EstimatorCore
from upaa.services.shell.node import Mailbox, Node, Replies, run_service, serve


class EstimatorShell:
    """Answers each telemetry(k) with p_plus(k); a repeated telemetry(k) gets the same answer again."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.core = EstimatorCore(node.cfg)
        self.telemetry = Mailbox()
        node.subscribe(node.keys.telemetry, Telemetry, self.telemetry, m=M_AXES)
        self.replies = Replies(node.publisher(node.keys.p_plus))

    def handle(self, tel: Telemetry) -> None:
        out = self.core.step(tel)
        self.node.ticks += 1
        self.replies.send(tel.seq, PPlus(out.seq, out.p_plus_w.copy()))

    def run(self) -> None:
        self.node.join()
        serve(self.node, self.telemetry, self.handle, self.replies.resend, every=True)


def run(node: Node) -> int:
    return run_service(node, EstimatorShell(node).run)
