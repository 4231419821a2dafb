"""A service's live parameters on Zenoh: `upaa param list|set` answered, each change published."""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from upaa.common.config import ConfigError
from upaa.common.params import LiveParams, change_json
from upaa.common.wire.messages import ParamChange
from upaa.services.shell.node import Node

log = logging.getLogger("upaa.params")
TAKE_WAIT_S = 5.0  # how long `upaa param set` waits for the service's next tick


class ParamShell:
    """Serves <service>/params (list, everyone) and <service>/params/set (the operator's) from the node's
    query thread; publish_new(), after each tick, puts every change taken on <service>/param_change."""

    def __init__(self, node: Node, live: LiveParams) -> None:
        self.node, self.live, self.sent = node, live, 0
        self.put = node.publisher(node.keys.param_change(node.service))
        node.metrics["param_tick"] = -1.0
        node.answer(node.keys.params(node.service), self.on_list)
        node.answer(node.keys.param_set(node.service), self.on_set, exact=True)

    def on_list(self, payload: bytes) -> dict[str, Any]:
        return {"service": self.node.service, "accepted": True, "params": self.live.table()}

    def on_set(self, payload: bytes) -> dict[str, Any]:
        """{key, value (as --set takes it), ramp_s (null: live.ramp_s)} -> the tick it took effect at."""
        service = self.node.service
        try:
            req = json.loads(payload)
            key, text, ramp_s = str(req["key"]), str(req["value"]), req.get("ramp_s")
        except (ValueError, KeyError, TypeError):
            return {"service": service, "accepted": False, "reason": "a request is {key, value, ramp_s}"}
        n = len(self.live.taken)
        try:
            value, ramp_s = self.live.submit(key, text, ramp_s)
        except ConfigError as exc:
            return {"service": service, "key": key, "accepted": False, "reason": str(exc)}
        deadline = time.monotonic() + TAKE_WAIT_S
        while len(self.live.taken) <= n and time.monotonic() < deadline:
            time.sleep(0.002)
        if len(self.live.taken) <= n:
            return {
                "service": service,
                "key": key,
                "accepted": False,
                "reason": f"no tick in {TAKE_WAIT_S:g} s",
            }
        change = self.live.taken[n]
        return {"service": service, "key": key, "accepted": True, "value": json.loads(change_json(change)),
                "ramp_s": change.ramp_s, "tick": change.tick}  # fmt: skip

    def publish_new(self) -> None:
        """Every change taken since the last call, on the wire (one int comparison when there is none)."""
        while self.sent < len(self.live.taken):
            c = self.live.taken[self.sent]
            self.put(ParamChange(c.tick, self.node.service, c.key, change_json(c), c.ramp_s))
            self.node.metrics["param_tick"] = float(c.tick)
            log.info(
                "%s: %s = %s at tick %d (over %g s)",
                self.node.service,
                c.key,
                change_json(c),
                c.tick,
                c.ramp_s,
            )
            self.sent += 1
