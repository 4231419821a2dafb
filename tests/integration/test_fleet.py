"""Several robots on one Zenoh network: per-robot identities, `--robot all`, and linked routers."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
import zenoh

from tests.integration import procs
from tests.integration.realtime import POINTMASS, cfg, wait_until
from upaa.common.wire.messages import Lifecycle
from upaa.services.runs.distributed import System
from upaa.services.runs.inprocess import first_divergence, run_inprocess
from upaa.services.shell import security
from upaa.services.shell import zenoh_config as zc

pytestmark = pytest.mark.integration
ROBOTS = ("r0", "r1")
SHORT = [*POINTMASS, "task.distance=0.2"]
STILL = [*POINTMASS, "task.speed=0.0", "task.duration_s=600"]  # running until killed


def upaa(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "upaa", *args], cwd=procs.REPO, capture_output=True,
                          text=True, timeout=60)  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def fleet_secrets(tmp_path_factory):
    """Credentials for two robots: r0.robot ... r1.estimator, plus the operator and the observer."""
    folder = tmp_path_factory.mktemp("fleet") / "secrets"
    done = upaa("secrets", "init", "--dir", str(folder), "--robots", ",".join(ROBOTS))
    assert done.returncode == 0, done.stderr
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(security.SECRETS_ENV, str(folder))
        # A lockstep system under SCHED_FIFO runs flat out on both cores. Where the kernel keeps no
        # time for ordinary tasks (kernel.sched_rt_runtime_us equal to its period), the next robot's
        # services, unprioritised while they import, starve beside it: two services' imports took 41 s
        # instead of 1.3 s, and CI failed on "peers not ready after 60 s". So the fleet's lockstep runs
        # unprioritised (docs/performance.md, "Stalls of the host"), to the same results.
        mp.setenv("UPAA_RT_FIFO", "realtime")
        yield folder


def start_router(*args: str) -> tuple[procs.Child, str]:
    port = zc.free_port()
    child = procs.start([sys.executable, "-u", "-m", "upaa", "run", "router", "--port", str(port), *args])
    child.wait_for_line(r"^router listening on tcp/127\.0\.0\.1:\d+", timeout_s=20)
    return child, zc.endpoint(port)


@pytest.fixture
def secure_router():
    child, endpoint = start_router("--secure")
    try:
        yield endpoint
    finally:
        child.stop()


def session(endpoint: str, identity: str) -> zenoh.Session:
    auth = security.Credentials.from_file(identity).usrpwd()
    return zenoh.open(zc.build("client", connect=[endpoint], usrpwd=auth))


def test_fleet_credentials_are_one_set_per_robot(fleet_secrets):
    users = security.read_users(fleet_secrets / "users.txt")
    services = ("robot", "controller", "supervisor", "estimator")
    assert set(users) == {f"{r}.{s}" for r in ROBOTS for s in services} | {"operator", "observer"}
    assert security.service_identity("controller", "r1") == "r1.controller"
    assert security.service_identity("controller", "r7") == "controller"  # no such robot: the shared name


def test_one_robots_controller_cannot_command_another(secure_router):
    """Through the router, r0's controller reaches r0's speedj key and not r1's, and vice versa."""
    got: list[bytes] = []
    witness = session(secure_router, "observer")
    senders = {name: session(secure_router, f"{name}.controller") for name in ROBOTS}
    try:
        witness.declare_subscriber("upaa/*/robot/speedj", lambda s: got.append(s.payload.to_bytes()))
        pubs = {(who, robot): senders[who].declare_publisher(f"upaa/{robot}/robot/speedj")
                for who in ROBOTS for robot in ROBOTS}  # fmt: skip
        time.sleep(1.0)  # the witness's subscriber is declared to every sender
        for _ in range(20):
            for (who, robot), pub in pubs.items():
                pub.put(f"{who}->{robot}".encode())
            time.sleep(0.02)
        time.sleep(0.5)
    finally:
        for s in (witness, *senders.values()):
            s.close()
    seen = {p.decode(): got.count(p) for p in set(got)}
    assert seen.get("r0->r0") == 20 and seen.get("r1->r1") == 20, seen  # positive control: own robot
    assert "r0->r1" not in seen and "r1->r0" not in seen, seen
    with pytest.raises(zenoh.ZError):  # the shared identity is not in a fleet's users file
        shared = {"user": "controller", "password": "x"}
        zenoh.open(zc.build("client", connect=[secure_router], usrpwd=shared))


def fleet(endpoint: str, *sets: str) -> list[System]:
    """Both robots' four services on one router, in lockstep, in secure mode; the caller closes them."""
    systems = []
    try:
        for robot in ROBOTS:
            c = cfg(*sets, f'robot.id="{robot}"')
            systems.append(System(c, "lockstep", secure=True, router=endpoint).__enter__())
    except BaseException:
        for s in systems:
            s.close()
        raise
    return systems


def test_two_robots_share_a_router_and_status_lists_both(secure_router):
    systems = fleet(secure_router, *SHORT)
    try:
        done = upaa("status", "--robot", "all", "--json", "--router", secure_router, "--secure")
        assert done.returncode == 0, done.stderr
        rows = json.loads(done.stdout)
        assert {(r["robot"], r["service"]) for r in rows if r["alive"]} == {
            (robot, s) for robot in ROBOTS for s in ("robot", "controller", "supervisor", "estimator")
        }
        ends = [s.wait_for_end() for s in systems]
        results = [s.result(end) for s, end in zip(systems, ends, strict=True)]
    finally:
        for s in systems:
            s.close()
    local = run_inprocess(cfg(*SHORT), record_digests=True)
    for result in results:  # each robot's push, beside the other's, is the push alone in one process
        assert not result.summary["vetoed"], (result.summary["veto_reason"], result.summary)
        assert first_divergence(local.digests, result.digests) is None
        assert result.summary["box_travel_m"] == pytest.approx(local.summary["box_travel_m"], rel=1e-9)
        assert result.summary["ticks"] == local.summary["ticks"]


def test_kill_all_stops_every_robot(secure_router):
    systems = fleet(secure_router, *STILL)
    try:
        for s in systems:
            wait_until(s, lambda s=s: running(s), 60.0, f"{s.cfg.robot.id} RUNNING")
        assert all(s.collector.veto() is None for s in systems)  # control: nothing vetoed before
        done = upaa("kill", "--robot", "all", "--router", secure_router, "--secure", "--reason", "fleet")
        assert done.returncode == 0, done.stderr
        assert sorted(json.loads(line)["robot"] for line in done.stdout.splitlines()) == list(ROBOTS)
        for s in systems:
            veto = wait_until(s, s.collector.veto, 30.0, f"{s.cfg.robot.id}'s veto")
            assert veto.veto_reason == "kill", veto
            wait_until(s, lambda s=s: protective_stop(s), 30.0, f"{s.cfg.robot.id}'s protective stop")
    finally:
        for s in systems:
            s.close()


# The newest message only: a copy() decodes every message held, which polled over a run of 20 000
# ticks on a loaded 2-core machine took longer than the 30 s wait
def running(system: System) -> bool:
    limits = system.collector.limits
    return bool(limits) and limits[max(limits)].lifecycle == Lifecycle.RUNNING


def protective_stop(system: System) -> bool:
    states = system.collector.state
    return bool(states) and states[max(states)].safety_mode == 3  # PROTECTIVE_STOP


def test_linked_routers_carry_a_push_between_two_machines():
    """One router per machine: the robot on router B, the rest on router A, linked; the push is the same."""
    router_a, a = start_router()
    try:
        router_b, b = start_router("--link", a)
        try:
            c = cfg(*SHORT)
            with System(c, "lockstep", router=a, service_routers={"robot": b}) as system:
                assert b in system.child("robot").proc.args and a not in system.child("robot").proc.args
                result = system.result(system.wait_for_end())
        finally:
            router_b.stop()
    finally:
        router_a.stop()
    local = run_inprocess(c, record_digests=True)
    assert not result.summary["vetoed"], (result.summary["veto_reason"], result.summary)
    assert first_divergence(local.digests, result.digests) is None
    assert result.summary["box_travel_m"] == pytest.approx(local.summary["box_travel_m"], rel=1e-9)
