"""Child processes for integration tests: own process group, ready-line wait, stop by group."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from upaa.services.runs.children import own_group_dies_with_parent

REPO = Path(__file__).resolve().parents[2]
_LIVE: set[Child] = set()


class Child:
    """A subprocess in its own session/process group whose stdout+stderr lines are collected."""

    def __init__(self, args: Sequence[str], env: dict[str, str] | None = None) -> None:
        self.args = list(args)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.popen = subprocess.Popen(
            self.args,
            cwd=REPO,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            preexec_fn=own_group_dies_with_parent,  # even a SIGKILLed pytest leaves no child behind
        )
        self.pgid = self.popen.pid  # setsid made it the group leader
        _LIVE.add(self)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for_line(self, pattern: str, timeout_s: float = 10.0) -> re.Match[str]:
        """The first output line matching the regex; TimeoutError or RuntimeError if none."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if m := rx.search(line):
                        return m
                seen = len(self.lines)
                if self.popen.poll() is not None and not self._reader.is_alive():
                    raise RuntimeError(
                        f"{self.args} exited {self.popen.returncode} before {pattern!r}:\n"
                        + "\n".join(self.lines)
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"no line {pattern!r} from {self.args} in {timeout_s} s:\n" + "\n".join(self.lines)
                    )
                self._cond.wait(min(left, 0.1))

    def group_alive(self) -> bool:
        try:
            os.killpg(self.pgid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Signal the whole group (the child and anything it started)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.pgid, sig)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM the group, SIGKILL it after timeout_s; reap the leader; return its code."""
        try:
            if self.popen.poll() is None:
                self.kill(signal.SIGTERM)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.popen.wait(timeout_s)
            self.kill(signal.SIGKILL)  # stragglers in the group, or a leader that ignored TERM
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout_s)
            self._reader.join(1.0)
            return self.popen.returncode
        finally:
            _LIVE.discard(self)


def start(args: Sequence[str], env: dict[str, str] | None = None) -> Child:
    return Child(args, env)


def start_module(module: str, *args: str) -> Child:
    """python -m MODULE ARGS with this interpreter, from the repository root."""
    return Child([sys.executable, "-u", "-m", module, *args])


def stop_all() -> None:
    """Stop every child still running (a safety net for fixtures and failures)."""
    for child in list(_LIVE):
        child.stop(timeout_s=2.0)


def wait_for_token(session, key: str, timeout_s: float = 10.0) -> float:
    """Poll liveliness until a token matching key exists; return the seconds it took."""
    t0 = time.monotonic()
    while True:
        replies = list(session.liveliness().get(key, timeout=0.5))
        if any(r.ok is not None for r in replies):
            return time.monotonic() - t0
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError(f"no liveliness token {key!r} within {timeout_s} s")
        time.sleep(0.05)


def _hold_token(argv: list[str]) -> int:
    """Child helper: connect, declare a liveliness token, print "token ready", wait for a signal."""
    from upaa.services.shell import zenoh_config

    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--mode", default="peer")
    a = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh_config.session(zenoh_config.build(a.mode, connect=[a.connect])) as s:
        token = s.liveliness().declare_token(a.key)
        print("token ready", flush=True)
        try:
            stop.wait()
        finally:
            token.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(_hold_token(sys.argv[1:]))
