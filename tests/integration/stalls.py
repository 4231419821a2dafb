"""Retrying a realtime attempt that a stall's stale_* veto spoiled (the fail-safe on a busy machine).

On a loaded 2-core VM the host can stall both a service and its peer long enough to use up the
20 ms staleness limits (docs/performance.md, `upaa bench host`). Such a run says nothing about the
behaviour under test, so it is run afresh, three attempts at most; anything else is returned at once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

R = TypeVar("R")
ATTEMPTS = 3


def retry_stalls(attempt: Callable[[], R], stalled: Callable[[R], bool]) -> tuple[R, list[R]]:
    """(the last result, every stalled result); the caller asserts on the last one."""
    spoiled: list[R] = []
    for _ in range(ATTEMPTS):
        result = attempt()
        if not stalled(result):
            break
        spoiled.append(result)
    return result, spoiled
