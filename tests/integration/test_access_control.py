"""Secure mode against a real router: who may connect, who may command, and no way around the router."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.integration import procs
from tests.integration.realtime import STALE_RERUNS
from upaa.common.config import load_config
from upaa.common.wire import codec
from upaa.common.wire.messages import Kill, Message, Reset, SpeedJ, Veto
from upaa.services.controller.core import RUNNING_REFUSAL
from upaa.services.runs.distributed import System
from upaa.services.shell import client as tools
from upaa.services.shell import zenoh_config as zc
from upaa.services.shell.security import SECRETS_ENV, Credentials
from upaa.services.shell.security import password_file as password_file_of

pytestmark = pytest.mark.integration
# The development passwords once committed in deploy/secrets (git show e5632d2:deploy/secrets/users.txt).
OLD_PASSWORDS = {
    "robot": "dev-only-robot-CHANGE-ME",
    "controller": "dev-only-controller-CHANGE-ME",
    "supervisor": "dev-only-supervisor-CHANGE-ME",
    "estimator": "dev-only-estimator-CHANGE-ME",
    "operator": "dev-only-operator-CHANGE-ME",
    "observer": "dev-only-observer-CHANGE-ME",
}
# Holding still while RUNNING: every speedj the robot obeys would show as motion. The shipped limits:
# a stall of the host may bring a HOLD, which re-arms by itself; a latched stale_* veto fails the test.
STILL_TASK = ['robot.env="pointmass"', "task.speed=0.0", "task.duration_s=600"]
STILL = 1e-3  # [m/s]


def upaa(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "upaa", *args], cwd=procs.REPO, capture_output=True,
                          text=True, timeout=60)  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def generated_secrets(tmp_path_factory):
    """This test run's own credentials, made by `upaa secrets init`; every process here reads them."""
    folder = tmp_path_factory.mktemp("secrets") / "upaa"
    done = upaa("secrets", "init", "--dir", str(folder))
    assert done.returncode == 0, done.stderr
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SECRETS_ENV, str(folder))
        yield folder


def password_file(identity: str) -> str:
    return str(password_file_of(identity).resolve())


def client(endpoint: str, identity: str | None) -> zenoh.Session:
    auth = Credentials.from_file(identity).usrpwd() if identity else None
    return zenoh.open(zc.build("client", connect=[endpoint], usrpwd=auth))


class Witness:
    """An observer's subscriber: what the router actually delivered on a key expression."""

    def __init__(self, endpoint: str, key: str) -> None:
        self.session = client(endpoint, "observer")
        self.payloads: list[bytes] = []
        self._sub = self.session.declare_subscriber(key, lambda s: self.payloads.append(s.payload.to_bytes()))

    def saw(self, marker: bytes) -> int:
        return sum(marker in p for p in list(self.payloads))

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def secure_router():
    port = zc.free_port()
    child = procs.start([sys.executable, "-u", "-m", "upaa", "run", "router", "--port", str(port),
                         "--secure"])  # fmt: skip
    try:
        child.wait_for_line(r"^router listening on tcp/127\.0\.0\.1:\d+$", timeout_s=20)
        yield zc.endpoint(port)
    finally:
        child.stop()


SPEEDJ_KEY = "upaa/r0/robot/speedj"
BAD_LOGINS = [None, {"user": "controller", "password": "wrong"}, {"user": "mallory", "password": "x"}]


@pytest.mark.parametrize("usrpwd", BAD_LOGINS)
def test_clients_without_valid_credentials_are_refused(secure_router, usrpwd):
    with pytest.raises(zenoh.ZError):
        zenoh.open(zc.build("client", connect=[secure_router], usrpwd=usrpwd)).close()


@pytest.mark.parametrize("identity", sorted(OLD_PASSWORDS))
def test_the_old_committed_passwords_are_refused_and_the_generated_ones_accepted(secure_router, identity):
    old = {"user": identity, "password": OLD_PASSWORDS[identity]}
    with pytest.raises(zenoh.ZError):
        zenoh.open(zc.build("client", connect=[secure_router], usrpwd=old)).close()
    generated = Credentials.from_file(identity)  # positive control: the same router takes this one
    assert generated.password != OLD_PASSWORDS[identity]
    zenoh.open(zc.build("client", connect=[secure_router], usrpwd=generated.usrpwd())).close()


def test_status_healthcheck_needs_credentials(secure_router):
    assert upaa("status", "--router", secure_router, "--service", "router").returncode == 1
    done = upaa("status", "--router", secure_router, "--service", "router", "--user", "observer")
    assert done.returncode == 0, done.stderr
    done = upaa("status", "--router", secure_router, "--service", "router", "--user", "observer",
                "--password-file", password_file("robot"))  # fmt: skip
    assert done.returncode == 1 and "refused the login" in done.stderr


def test_a_service_the_router_refuses_exits_with_one_line(secure_router):
    done = upaa("run", "controller", "--connect", secure_router, "--mode", "realtime", "--secure",
                "--password-file", password_file("robot"))  # fmt: skip
    assert done.returncode == 1, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"upaa run controller: cannot join the router at {secure_router} (")


def test_a_service_without_secure_against_a_secure_router_says_so_and_exits(secure_router):
    t0 = time.monotonic()
    done = upaa("run", "estimator", "--connect", secure_router, "--mode", "realtime")
    assert done.returncode == 1, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert f"no router at {secure_router} took this peer's link" in last and "add --secure" in last
    assert time.monotonic() - t0 < 40.0  # the router check (10 s), not the peers' 60 s timeout


def robot_ur(endpoint: str, *args: str) -> procs.Child:
    """upaa run robot-ur over the fake ur_rtde, against the router at endpoint."""
    return procs.start_module("tests.integration.fake_ur_robot", "run", "robot-ur", "--connect", endpoint,
                              "--set", 'robot.ur_host="127.0.0.1"', *args)  # fmt: skip


def test_robot_ur_joins_a_secure_router_as_the_robot_and_only_with_its_credentials(secure_router):
    child = robot_ur(secure_router, "--secure")
    try:
        s = client(secure_router, "observer")
        try:
            procs.wait_for_token(s, "upaa/r0/@alive/robot", timeout_s=30)
        finally:
            s.close()
        assert child.popen.poll() is None, child.output()
    finally:
        child.stop()
    refused = robot_ur(secure_router, "--secure", "--password-file", password_file("controller"))
    try:
        code = refused.popen.wait(60)
    finally:
        refused.stop()
    assert code == 1, refused.output()
    last = refused.output().strip().splitlines()[-1]
    assert last.startswith("upaa run robot-ur: cannot join the router"), refused.output()


def test_a_peer_without_credentials_is_isolated(secure_router):
    witness = Witness(secure_router, "upaa/**")
    controller = client(secure_router, "controller")
    try:
        intruder = zenoh.open(zc.build("peer", connect=[secure_router]))  # a peer opens even when refused
        try:
            time.sleep(0.5)
            for _ in range(20):  # the intruder's puts, each between two of the controller's own
                controller.put(SPEEDJ_KEY, b"LEGIT", congestion_control=zenoh.CongestionControl.BLOCK)
                intruder.put(SPEEDJ_KEY, b"INTRUDER", congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.01)
            controller.put(SPEEDJ_KEY, b"LEGIT", congestion_control=zenoh.CongestionControl.BLOCK)
            assert not list(intruder.liveliness().get("upaa/r0/@alive/*", timeout=0.5))
        finally:
            intruder.close()
        time.sleep(0.3)
        # Positive control: the witness was subscribed through the whole window, and the router
        # delivered every put on the same key from an identity the ACL allows.
        assert witness.saw(b"LEGIT") == 21
        assert witness.saw(b"INTRUDER") == 0
    finally:
        controller.close()
        witness.close()


def settled_secure_system(settle_s: float = 3.0) -> System:
    """A started secure system that is RUNNING and then held settle_s, at the shipped limits.

    A stall of the host may bring a HOLD, which re-arms by itself; any latched veto fails (a stale_* one
    is the named event the integration tests are rerun for: STALE_LATCH in realtime.py).
    """
    system = System(load_config(overrides=STILL_TASK), "realtime", secure=True).__enter__()
    try:
        veto = _start_and_settle(system, settle_s)
        assert veto is None, f"the secure system latched a {veto!r} veto at start-up"
    except BaseException:
        system.close()
        raise
    return system


def _start_and_settle(system: System, settle_s: float) -> str | None:
    """Wait for RUNNING, hold settle_s; the reason of a latched veto, or None."""
    deadline = time.monotonic() + 120
    robot = lambda: status_or_none(system, "robot") or {}  # noqa: E731
    while robot().get("lifecycle") != "RUNNING" or not system.collector.limits:
        system.check_alive()
        assert time.monotonic() < deadline, "the secure system never reached RUNNING"
        time.sleep(0.2)
    time.sleep(settle_s)
    veto = system.collector.veto()
    return None if veto is None else veto.veto_reason


@pytest.fixture(scope="module")
def held():
    """A secure system, RUNNING, its controller holding the robot still (task.speed = 0)."""
    system = settled_secure_system()
    try:
        yield system
    finally:
        system.close()


def status(system: System, service: str) -> dict:
    """The service's status from a fresh observer session (the recorder's may lag on a loaded machine)."""
    for _ in range(10):
        st = status_or_none(system, service)
        if st is not None:
            return st
    raise AssertionError(f"{service} does not answer its status query")


def status_or_none(system: System, service: str) -> dict | None:
    rows = tools.status(system.endpoint, system.cfg.robot.id, 2.0, auth=system.credentials("observer"))
    return next((r.status for r in rows if r.service == service and r.status), None)


def listening_ports(pid: int) -> set[int]:
    """TCP ports the process (any thread) listens on, from /proc: its socket inodes in LISTEN state."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # 0A = LISTEN
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def test_services_listen_nowhere_so_only_the_router_can_be_reached(held):
    router_port = int(held.endpoint.rsplit(":", 1)[1])
    assert listening_ports(held.child("router").proc.pid) == {router_port}  # the probe works
    for name in ("robot", "controller", "supervisor", "estimator"):
        assert listening_ports(held.child(name).proc.pid) == set(), f"{name} has a listening socket"


def speedj_flood(session: zenoh.Session, key: str, n_joints: int, marker: int, attachment: bytes) -> None:
    """200 speedj at about 1 kHz, 0.5 rad/s on every joint; the seq carries a marker."""
    qd = np.full(n_joints, 0.5)
    for i in range(200):
        session.put(key, codec.encode(SpeedJ(marker + i, qd, 20.0)), attachment=attachment)
        time.sleep(0.001)


def robot_speeds_since(system: System, t0: float) -> list[float]:
    states, arrivals = (
        system.collector.state.copy(),
        system.collector.state_t.copy(),
    )  # callbacks keep inserting
    return [float(np.linalg.norm(states[k].actual_TCP_speed[:3])) for k, t in arrivals.items()
            if t > t0 and k in states]  # fmt: skip


def test_an_observer_cannot_command_the_robot(held):
    keys, controller_zid = held.keys, status(held, "controller")["zid"]
    n = len(held.collector.state[max(held.collector.state)].actual_q)
    witness = Witness(held.endpoint, keys.speedj)
    observer, controller = client(held.endpoint, "observer"), client(held.endpoint, "controller")
    try:
        running(held)
        before = status(held, "robot")["rejected"]
        t0 = time.monotonic()
        for attachment in (controller_zid.encode(), b"observer"):  # forged sender id, then its own
            speedj_flood(observer, keys.speedj, n, 10**9, attachment)
        time.sleep(0.3)
        speeds = robot_speeds_since(held, t0)
        assert len(speeds) > 10 and max(speeds) < STILL, f"the robot moved: {max(speeds):.4f} m/s"
        assert status(held, "robot")["rejected"] == before, "an observer's speedj reached the robot"
        assert not any(_seq(p) >= 10**9 for p in witness.payloads), "the router forwarded it"
        # Positive control: the same put from the controller identity (with its own session's id,
        # not the locked one) passes the router, reaches the robot and is rejected there as foreign.
        speedj_flood(controller, keys.speedj, n, 2 * 10**9, b"another-controller")
        time.sleep(0.3)
        assert any(_seq(p) >= 2 * 10**9 for p in witness.payloads)
        assert status(held, "robot")["rejected"] > before
    finally:
        for s in (witness, observer, controller):
            s.close()


def _seq(payload: bytes) -> int:
    try:
        return codec.decode(SpeedJ, payload).seq
    except codec.DecodeError:
        return -1


def send(session: zenoh.Session, key: str, msg: Message) -> None:
    """Put msg as `upaa kill` and `upaa reset` do (BLOCK, REAL_TIME, express): under load a default
    put may be dropped on the way, which would pass for a denial."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                    priority=zenoh.Priority.REAL_TIME, express=True)  # fmt: skip
    try:
        pub.put(codec.encode(msg))
    finally:
        pub.undeclare()


def supervisor_state(system: System) -> tuple[str, str]:
    """(lifecycle, last_error) as the supervisor itself reports them: STOPPED while a veto is latched.

    Its status, not the recorder's copy of the limits: on a loaded CI machine the recorder's
    subscription once fell 8 s behind the supervisor. A query a loaded machine leaves unanswered is
    asked again (status()), so a missed reply never reads as a lifecycle.
    """
    st = status(system, "supervisor")
    return st.get("lifecycle", ""), st.get("last_error", "")


STALL_RESETS: list[str] = []  # the supervisor's errors that running() reset, in this module


def running(system: System, timeout_s: float = 20.0) -> None:
    """Wait until the supervisor is RUNNING (after a reset the robot unlocks its protective stop only
    after 5 s, then ARMED counts down); STOPPED by anything but the tests' own kill fails here.

    The held system runs for the whole module, so a latched stale_* veto (a stall of the host: see
    STALE_LATCH in realtime.py) is reset by the operator instead of rerunning the test on a system
    that stays STOPPED: at most STALE_RERUNS times in the module, each printed."""
    lifecycle, err = supervisor_state(system)
    if lifecycle == "STOPPED" and err.startswith("veto stale_") and len(STALL_RESETS) < STALE_RERUNS:
        STALL_RESETS.append(err)
        print(f"\nreset {len(STALL_RESETS)} of {STALE_RERUNS} after a latched {err!r} (the host stalled it)")
        operator = system.credentials("operator")
        tools.reset(system.endpoint, system.cfg.robot.id, "after-a-host-stall", auth=operator)
        _wait(lambda: supervisor_state(system)[0] != "STOPPED", 8.0, "the operator's reset")
        lifecycle, err = supervisor_state(system)
    assert lifecycle != "STOPPED" or err.startswith("veto kill "), f"the supervisor is STOPPED ({err!r})"
    _wait(lambda: supervisor_state(system)[0] == "RUNNING", timeout_s, "the supervisor to be RUNNING")


def test_only_the_operator_may_ask_for_a_tare(held):
    """A denied query gets no reply at all; the operator's reaches the controller, which refuses it
    while RUNNING (the system holds still, but it is RUNNING)."""
    running(held)
    ep, rid = held.endpoint, held.cfg.robot.id
    assert tools.tare(ep, rid, 3.0, auth=held.credentials("observer")) == []
    assert tools.tare(ep, rid, 3.0, auth=held.credentials("controller")) == []
    (reply,) = tools.tare(ep, rid, 10.0, auth=held.credentials("operator"))
    assert reply["service"] == "controller" and not reply["accepted"]
    assert reply["reason"] == RUNNING_REFUSAL, reply


def test_the_observer_may_list_the_live_parameters_and_only_the_operator_may_set_them(held):
    ep, rid = held.endpoint, held.cfg.robot.id
    listed = tools.param_list(ep, rid, auth=held.credentials("observer"))
    assert {p["service"] for p in listed} == {"controller", "estimator", "supervisor"}, listed
    before = next(p["value"] for p in listed if p["key"] == "supervisor.tcp_speed_max")
    for who in ("observer", "controller"):
        assert tools.param_set(ep, rid, "supervisor.tcp_speed_max", "0.45", auth=held.credentials(who)) == []
    (done,) = tools.param_set(ep, rid, "supervisor.tcp_speed_max", "0.45", auth=held.credentials("operator"))
    assert done["accepted"] and done["service"] == "supervisor" and done["tick"] >= 0, done
    after = tools.param_list(ep, rid, auth=held.credentials("observer"))
    assert (before, next(p["value"] for p in after if p["key"] == "supervisor.tcp_speed_max")) == (0.5, 0.45)


def test_only_the_operator_may_kill_and_reset_and_only_the_supervisor_may_veto(held):
    running(held)
    _kill_and_reset_rules(held)


def _kill_and_reset_rules(held: System) -> None:
    keys = held.keys
    witness = Witness(held.endpoint, "upaa/*/supervisor/*")
    sessions = {who: client(held.endpoint, who) for who in ("controller", "observer", "operator")}
    try:
        for who in ("controller", "observer"):
            s = sessions[who]
            send(s, keys.veto, Veto(0, f"by-{who}", time.monotonic()))
            send(s, keys.kill, Kill(time.monotonic(), f"by-{who}", "test"))
            send(s, keys.reset, Reset(time.monotonic(), f"by-{who}"))
        time.sleep(0.5)
        assert supervisor_state(held)[0] != "STOPPED", "a controller's or observer's veto or kill worked"
        assert witness.saw(b"by-controller") == 0 and witness.saw(b"by-observer") == 0
        assert max(robot_speeds_since(held, time.monotonic() - 0.4)) < STILL
        # The operator's kill passes and latches the veto; the controller's reset then does nothing.
        send(sessions["operator"], keys.kill, Kill(time.monotonic(), "by-operator", "t"))
        _wait(lambda: supervisor_state(held)[0] == "STOPPED", 5.0, "the operator's kill to latch a veto")
        assert supervisor_state(held)[1].startswith("veto kill ")
        assert witness.saw(b"by-operator") == 1
        send(sessions["controller"], keys.reset, Reset(time.monotonic(), "by-controller"))
        time.sleep(1.0)
        assert supervisor_state(held)[0] == "STOPPED", "the controller's reset cleared the veto"
        assert witness.saw(b"by-controller") == 0
        send(sessions["operator"], keys.reset, Reset(time.monotonic(), "by-operator"))
        _wait(lambda: supervisor_state(held)[0] != "STOPPED", 8.0, "the operator's reset")
    finally:
        witness.close()
        for s in sessions.values():
            s.close()


def test_status_and_liveliness_work_for_every_identity(held):
    """Default deny must still let each identity see tokens and status, or READY and health break silently."""
    for identity in ("robot", "controller", "supervisor", "estimator", "operator", "observer"):
        for _ in range(5):  # a loaded machine may miss an answer; a denied one never comes
            rows = tools.status(held.endpoint, held.cfg.robot.id, 2.0, auth=Credentials.from_file(identity))
            if all(r.alive and r.status for r in rows):
                break
        assert all(r.alive and r.status for r in rows), (identity, rows)
        assert {r.service for r in rows} == {"robot", "controller", "supervisor", "estimator"}
    running(held)  # after the earlier test's reset, the supervisor stays ARMED for 5 s or more
    deadline = time.monotonic() + 5.0
    while True:
        done = upaa("status", "--router", held.endpoint, "--service", "robot", "--user", "robot")
        if (done.returncode == 0 and "RUNNING" in done.stdout) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert done.returncode == 0 and "RUNNING" in done.stdout, done.stdout + done.stderr


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_upaa_record_logs_in_as_the_observer_and_records_a_secure_system(held, tmp_path):
    out = tmp_path / "secure.mcap"
    done = upaa("record", str(out), "--router", held.endpoint, "--secure", "--duration", "1.5")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["messages"] > 500 and summary["channels"] >= 5, summary  # 1.5 s of a 500 Hz system
    assert summary["config_hash"] == held.cfg.hash()
    refused = upaa("record", str(tmp_path / "refused.mcap"), "--router", held.endpoint, "--duration", "1")
    assert refused.returncode == 1
    assert refused.stderr.strip().startswith(f"upaa record: cannot join the router at {held.endpoint} (")


def test_upaa_up_secure_generates_private_credentials_on_first_use(tmp_path):
    """A fresh installation (no secrets folder, no UPAA_SECRETS_DIR): they are made, then used."""
    env = {k: v for k, v in os.environ.items() if k != SECRETS_ENV}
    done = subprocess.run([sys.executable, "-m", "upaa", "up", "--secure", "--mode", "lockstep", "--env",
                           "pointmass", "--set", "task.distance=0.05", "--port", "0", "--exit-on-veto"],
                          cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert not json.loads(done.stdout[done.stdout.index("{") :])["vetoed"]
    folder = tmp_path / "deploy" / "secrets"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(folder.iterdir())
    assert [f.name for f in files] == sorted(f"{u}.password" for u in OLD_PASSWORDS) + ["users.txt"]
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)
    passwords = [f.read_text().strip() for f in files if f.suffix == ".password"]
    assert not set(passwords) & set(OLD_PASSWORDS.values()) and len(set(passwords)) == len(passwords)
    assert not any(p in done.stdout + done.stderr for p in passwords)  # never printed
