"""`upaa run estimator`: telemetry(k) in, p_plus(k) out, by eq. (22)."""

from __future__ import annotations

import threading

from upaa.common.tick import M_AXES
from upaa.common.wire.messages import PPlus, Telemetry
from upaa.services.estimator.core import EstimatorCore
from upaa.services.shell.node import Arrival, Mailbox, Node, Replies, Server, run_service
from upaa.services.shell.params import ParamShell


class EstimatorShell:
    """Answers each telemetry(k) with p_plus(k); a repeated telemetry(k) gets the same answer again.

    realtime: in Zenoh's callback thread, as each telemetry arrives (no hand-off to a main thread:
    one thread wake-up per tick instead of two). lockstep: a Server, in seq order, in the callback too.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.core = EstimatorCore(node.cfg)
        self.telemetry = Mailbox()
        self.inline = node.mode == "realtime"
        self.lock, self.ready, self.last = threading.Lock(), False, -1
        self.replies = Replies(node.publisher(node.keys.p_plus))
        self.server = Server(node, self.telemetry, self.handle, self.replies.resend)  # lockstep
        node.subscribe(node.keys.telemetry, Telemetry, self.telemetry, m=M_AXES,
                       on_arrival=self.on_telemetry if self.inline else self.server.offer)  # fmt: skip
        self.params = ParamShell(node, self.core.params)

    def handle(self, tel: Telemetry) -> None:
        out = self.core.step(tel)
        self.node.ticks += 1
        if out is not None:  # None: silent (estimator.silent)
            self.replies.send(tel.seq, PPlus(out.seq, out.p_plus_w.copy()))
        self.params.publish_new()

    def on_telemetry(self, arrival: Arrival) -> None:
        """Realtime: each new telemetry(k) at once, in seq order (an older or repeated one is skipped)."""
        with self.lock:
            if self.ready and not self.node.stop.is_set():  # else kept in the mailbox for run()
                self._handle_newer(arrival.msg)

    def _handle_newer(self, tel: Telemetry) -> None:
        if tel.seq > self.last:
            self.handle(tel)
            self.last = tel.seq

    def run(self) -> None:
        self.node.join()
        if not self.inline:
            self.server.run()
            return
        with self.lock:  # what arrived while joining, in order; then the callback answers
            newest = self.telemetry.newest()
            for seq in range(newest.msg.seq + 1 if newest else 0):
                arrival = self.telemetry.get(seq)
                if arrival is not None:
                    self._handle_newer(arrival.msg)
            self.ready = True
        while not self.node.stop.wait(0.2):
            pass
        with self.lock:  # let a tick in flight finish before the session closes
            pass


def run(node: Node) -> int:
    return run_service(node, EstimatorShell(node).run)
