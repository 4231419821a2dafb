"""The processes a run starts: each in its own process group, killed with its parent, stopped by group."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PR_SET_PDEATHSIG = 1  # prctl(2): a signal when the parent thread exits


class ChildError(RuntimeError):
    """A child process did not start as expected; the message ends with its log's tail."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGINT to the process group, then SIGKILL after timeout_s."""
        if not self.alive():
            return
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 2.0)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                self.proc.wait(wait)
                return
            except subprocess.TimeoutExpired:
                continue

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def own_group_dies_with_parent() -> None:
    """In the child: its own process group, and SIGKILL when the parent goes (even by SIGKILL).

    SIGKILL, not SIGTERM: with its orchestrator gone, a graceful close can hang on a vanished
    router, and a service that outlives `upaa up` is worse than one that stops abruptly.
    """
    os.setsid()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def spawn(name: str, args: list[str], workdir: Path, module: str = "upaa",
          env: dict[str, str] | None = None) -> Child:  # fmt: skip
    """`python -m module args...` with its output in workdir/<name>.log."""
    log_path = workdir / f"{name}.log"
    log = open(log_path, "w")  # noqa: SIM115 - owned by the child for its lifetime
    proc = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=env,
        preexec_fn=own_group_dies_with_parent,
    )
    return Child(name, proc, log_path)


def wait_for_line(child: Child, text: str, timeout_s: float) -> None:
    """Until the child's log holds text; ChildError if it exits or timeout_s passes first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in child.log_path.read_text(errors="replace"):
            return
        if not child.alive():
            break
        time.sleep(0.05)
    raise ChildError(f"{child.name} did not start:\n{child.tail()}")
