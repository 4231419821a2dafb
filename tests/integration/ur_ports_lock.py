"""For tests on the simulated UR: one holder at a time of the fixed ports 30004, 29999 and 30003."""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator

from upaa.services.runs.distributed import port_is_free

UR_PORTS = (30004, 29999, 30003)
LOCK = os.path.join(tempfile.gettempdir(), "upaa-ur-ports.lock")
# the simulated UR's log line for a program stop (services/robot/ur_standin.py)
STOPPED_LINE = (
    r"program stopped at t=([\d.]+) s \((.*)\); watchdog counted from t=([\d.]+) s; "
    r"last command register write at t=([\d.]+) s"
)


@contextlib.contextmanager
def ur_ports(timeout_s: float = 600.0) -> Iterator[None]:
    """Serialise the tests that serve the fixed UR ports (across pytest processes), and wait until free."""
    with open(LOCK, "w") as f:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{LOCK} held for {timeout_s} s") from None
                time.sleep(0.2)
        try:
            while not all(port_is_free(p) for p in UR_PORTS):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"127.0.0.1 ports {UR_PORTS} stay taken")
                time.sleep(0.2)
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
