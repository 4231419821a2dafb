"""Bad messages a shell drops: decoded strictly, counted, and logged at a limited rate."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any, TypeVar

from upaa.common.wire import codec

T = TypeVar("T")


class RateLimitedLog:
    """Counts rejected messages; logs the first one, then at most one line per interval_s."""

    def __init__(
        self,
        what: str,
        logger: logging.Logger | None = None,
        interval_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.what, self.interval_s, self.clock = what, interval_s, clock
        self.logger = logger or logging.getLogger("upaa.rejects")
        self.count = 0
        self.last_reason = ""
        self._next_log = -math.inf
        self._since_log = 0

    def reject(self, reason: str) -> bool:
        """Count one rejected message; return True if this call logged."""
        self.count += 1
        self._since_log += 1
        self.last_reason = reason
        now = self.clock()
        if now < self._next_log:
            return False
        self.logger.warning(
            "%s: dropped bad message (%s); %d dropped since last log, %d total",
            self.what,
            reason,
            self._since_log,
            self.count,
        )
        self._next_log, self._since_log = now + self.interval_s, 0
        return True


def try_decode(
    kind: type[T], payload: Any, log: RateLimitedLog, *, n: int | None = None, m: int | None = None
) -> T | None:
    """decode(), but a bad payload is counted and logged by `log` and yields None."""
    try:
        return codec.decode(kind, payload, n=n, m=m)
    except codec.DecodeError as exc:
        log.reject(str(exc))
        return None
