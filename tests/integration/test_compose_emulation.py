"""docker-compose.yml emulated without an engine: its commands and environment, the host `router` as
127.0.0.1 on a free port, container paths as local files (the credentials volume a fresh folder); the
one-shot `secrets` service, a short push, then every healthcheck.

A stall of the host may hold the push (a stale input stopped the arm; the run re-armed by itself), and a
hold re-anchors x_d at the measured pose, so the box travels less (0.041 m after holds in one CI run,
about 0.09 m without). The test accepts holds, never a latched veto: the box's travel plus the x_d the
restarts took back (tests/integration/realtime.py `lost_progress_m`) must exceed MIN_TRAVEL_M. Nothing
is retried."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import pytest
import zenoh

from tests.compose_file import REPO, child_env, load, localize
from tests.integration import procs
from tests.integration.realtime import HoldSpan, hold_spans, lost_progress_m
from upaa.common.config import load_config
from upaa.common.law.reference import nominal_duration_s
from upaa.common.wire.messages import Limits
from upaa.services.runs.distributed import RunCollector
from upaa.services.runs.inprocess import max_ticks
from upaa.services.shell import zenoh_config as zc
from upaa.services.shell.security import Credentials

pytest.importorskip("yaml")
pytestmark = pytest.mark.integration
# The test's only additions: the point mass and a short push. The limits are the shipped ones; a stall
# of the host may bring a HOLD, never a latched stale_* veto.
SHORT = {"UPAA__ROBOT__ENV": "pointmass", "UPAA__TASK__DISTANCE": "0.2"}
STOP_ORDER = ("robot", "controller", "estimator", "supervisor", "router")
MIN_TRAVEL_M = 0.05  # the box moved (0.2 m push: about 0.09 m)


class Push(NamedTuple):
    """What one compose push did: the veto (None: none latched), the box's travel, the HOLDs, and how
    far their restarts moved x_d back."""

    veto: Limits | None
    box_travel_m: float
    holds: list[HoldSpan]
    lost_m: float


def python_argv(argv: list[str]) -> list[str]:
    assert argv[0] == "upaa"
    return [sys.executable, "-u", "-m", "upaa", *argv[1:]]


def healthy(check: list[str], env: dict[str, str]) -> bool:
    """The compose healthcheck's shell line, as the container runs it."""
    assert check[0] == "CMD-SHELL"
    done = subprocess.run(["sh", "-c", check[1]], env=env, capture_output=True, timeout=60)
    return done.returncode == 0


def wait_healthy(
    name: str, check: list[str], env: dict[str, str], child: procs.Child, timeout_s: float
) -> None:
    deadline = time.monotonic() + timeout_s
    while not healthy(check, env):
        if child.popen.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"{name} never became healthy:\n{child.output()[-3000:]}")
        time.sleep(0.5)


def test_compose_services_complete_a_short_push(tmp_path):
    secrets = tmp_path / "volume"  # first use: an empty credentials volume
    push = compose_push(load(), secrets)
    print(f"\ncompose push: {push}")
    assert push.veto is None, push.veto  # a hold may come, a latched veto never
    assert push.box_travel_m + push.lost_m > MIN_TRAVEL_M, push
    assert push.holds or abs(push.lost_m) < 1e-3, push  # the positive control: no hold, no restart
    assert {f.stat().st_mode & 0o777 for f in secrets.iterdir()} == {0o600}  # made by the one-shot


def compose_push(compose: dict, secrets: Path) -> Push:
    """Start the compose services in their order, run the push, check every healthcheck.

    secrets: the (empty) folder standing in for the credentials volume.
    """
    endpoint = zc.endpoint(zc.free_port())
    hosts = {"tcp/router:7447": endpoint}
    services = compose["services"]
    children: dict[str, procs.Child] = {}
    session = None
    try:
        one_shot = services["secrets"]
        done = subprocess.run(python_argv(localize(one_shot["command"], hosts, secrets)), cwd=REPO,
                              env=child_env(one_shot, {}, hosts), capture_output=True, text=True,
                              timeout=60)  # fmt: skip
        assert done.returncode == 0, done.stderr  # service_completed_successfully: the others may start
        router = services["router"]
        assert router["depends_on"] == {"secrets": {"condition": "service_completed_successfully"}}
        health = {n: {"UPAA_HEALTH_FILE": str(secrets.parent / f"{n}.health")} for n in services}  # one each
        env = child_env(router, {**SHORT, **health["router"]}, hosts)
        children["router"] = procs.start(python_argv(localize(router["command"], hosts, secrets)), env=env)
        check = localize(router["healthcheck"]["test"], hosts, secrets)
        wait_healthy("router", check, env, children["router"], 60)
        cfg = load_config(
            REPO / "deploy" / "config" / "upaa.toml",
            environ={**SHORT, **child_env(services["robot"], {}, hosts)},
        )
        observer = Credentials.from_file("observer", secrets / "observer.password")
        session = zenoh.open(zc.build("client", connect=[endpoint], usrpwd=observer.usrpwd()))
        rec = RunCollector(cfg)
        handles = rec.attach(session)
        for name in ("supervisor", "estimator", "controller", "robot"):
            assert services[name]["depends_on"] == {
                "secrets": {"condition": "service_completed_successfully"},
                "router": {"condition": "service_healthy"},
            }
            argv = python_argv(localize(services[name]["command"], hosts, secrets))
            children[name] = procs.start(
                argv, env=child_env(services[name], {**SHORT, **health[name]}, hosts)
            )
        end, deadline = None, time.monotonic() + 240
        while end is None:
            end = rec.end_tick(nominal_duration_s(cfg.task), max_ticks(cfg))
            dead = [n for n, c in children.items() if c.popen.poll() is not None]
            assert not dead, f"{dead[0]} exited:\n{children[dead[0]].output()[-3000:]}"
            assert time.monotonic() < deadline, "the push did not finish"
            time.sleep(0.2)
        push = Push(
            rec.veto(), rec.progress_fields()["box_travel_m"], hold_spans(rec), lost_progress_m(rec, end)
        )
        if push.veto is not None:
            return push
        for name in ("robot", "controller", "supervisor", "estimator"):
            check = localize(services[name]["healthcheck"]["test"], hosts, secrets)
            env = child_env(services[name], {**SHORT, **health[name]}, hosts)
            assert healthy(check, env), f"{name}'s healthcheck failed"
        del handles
        return push
    finally:
        if session is not None:
            session.close()
        for name in STOP_ORDER:
            if name in children:
                children[name].stop()
