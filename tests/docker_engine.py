"""A Docker engine for the compose test: the one running, or a dockerd it starts and stops by its PID."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

START_TIMEOUT_S = 60.0  # a cold dockerd with its own containerd is up in about 5 s here
RT_GROUP = Path("/sys/fs/cgroup/cpu/cpu.rt_runtime_us")  # cgroup v1 with real-time group scheduling
RT_RUNTIME_US = 950000  # the daemon's share of each second, for its containers (deploy/compose.rt-cgroup.yml)


def answers() -> bool:
    """True when `docker info` reaches a daemon."""
    done = subprocess.run(["docker", "info"], capture_output=True, timeout=60)
    return done.returncode == 0


def compose_command() -> tuple[str, ...] | None:
    """`docker compose` (the v2 plugin) where it exists, else Debian's `docker-compose` (1.29), else None."""
    if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=60).returncode == 0:
        return ("docker", "compose")
    return ("docker-compose",) if shutil.which("docker-compose") else None


def grants_rt_cgroup(image: str) -> bool:
    """True when a container of image gets SCHED_FIFO the way deploy/compose.rt-cgroup.yml asks for it:
    as root with SYS_NICE, from real-time CPU time of its own cgroup."""
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    argv = ["docker", "run", "--rm", "--user", "root", "--cap-add", "SYS_NICE", "--cpu-rt-period", "10000",
            "--cpu-rt-runtime", "1000", image, "python", "-c", code]  # fmt: skip
    return subprocess.run(argv, capture_output=True, timeout=120).returncode == 0


def _stop(daemon: subprocess.Popen) -> None:
    """SIGTERM to the dockerd this module started (it stops its own containerd), SIGKILL after 30 s."""
    if daemon.poll() is None:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(daemon.pid, signal.SIGKILL)  # its own process group (start_new_session)
            daemon.wait(10)


@contextlib.contextmanager
def engine(log: Path) -> Iterator[tuple[str, ...]]:
    """The compose command, with a daemon answering. Starts dockerd if none answers (with a real-time
    budget for its containers where the kernel has one to give) and stops that one (by PID) at the end,
    also on failure; skips in one line when there is none and none can start."""
    if shutil.which("docker") is None:
        pytest.skip("no docker client (apt-get install docker.io docker-compose)")
    compose = compose_command()
    if compose is None:
        pytest.skip("no docker compose (apt-get install docker-compose)")
    daemon = None
    if not answers():
        dockerd = shutil.which("dockerd")
        if dockerd is None or os.geteuid() != 0:
            pytest.skip("no Docker daemon runs, and none can be started here (dockerd as root)")
        argv = [dockerd, f"--cpu-rt-runtime={RT_RUNTIME_US}"] if RT_GROUP.exists() else [dockerd]
        with open(log, "w") as out:
            daemon = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
        deadline = time.monotonic() + START_TIMEOUT_S
        while daemon.poll() is None and time.monotonic() < deadline and not answers():
            time.sleep(0.5)
        if daemon.poll() is not None or not answers():
            _stop(daemon)
            last = (log.read_text().strip().splitlines() or ["no output"])[-1]
            pytest.skip(f"no Docker daemon could be started: {last[:200]}")
    try:
        yield compose
    finally:
        if daemon is not None:
            _stop(daemon)
