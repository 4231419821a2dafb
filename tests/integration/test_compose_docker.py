"""docker compose for real: the base image from Debian packages, the image, and the services in containers
on the host's network (docker-compose.yml + deploy/compose.host.yml), from no credentials to `down`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh

from tests.compose_file import REPO
from tests.docker_engine import engine, grants_rt_cgroup
from tests.integration.realtime import first_stopped_after, hold_spans, newest, speed, wait_until
from tests.integration.test_access_control import OLD_PASSWORDS
from upaa.common.config import load_config
from upaa.services.runs.distributed import RunCollector
from upaa.services.runs.inprocess import max_ticks
from upaa.services.shell import client as tools
from upaa.services.shell import zenoh_config as zc
from upaa.services.shell.security import IDENTITIES, Credentials

pytestmark = pytest.mark.integration
BASE = "upaa-base:bookworm"
SECRETS = "/var/lib/upaa/secrets"
SERVICES = ("robot", "controller", "supervisor", "estimator")
# The tests' only additions, as in tests/integration/test_compose_emulation.py: the point mass and a
# short push. Every limit is the shipped one.
SHORT = {"UPAA__ROBOT__ENV": "pointmass", "UPAA__TASK__DISTANCE": "0.2"}
# The push test's: the 0.2 m push out, then back and forth, so that the robot still moves for the kill.
PUSH = {**SHORT, "UPAA__TASK__BACK_AND_FORTH": "true", "UPAA__TASK__DURATION_S": "120"}
RT_FILE = "deploy/compose.rt-cgroup.yml"
# a 0.2 m push out moves the box about 0.08 m (test_compose_emulation.py); by the time the services are
# healthy, the back-and-forth push has usually pushed it out more than once (0.17-0.22 m measured)
MIN_TRAVEL_M = 0.05
KILL_BUDGET_S = 0.100  # tests/integration/test_system.py's


def run(argv: list[str], timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def docker(tmp_path_factory):
    """The compose command with a daemon; the base image (cached by its content key) and upaa:dev built."""
    with engine(tmp_path_factory.mktemp("dockerd") / "dockerd.log") as compose:
        done = run([str(REPO / "deploy" / "base-image.sh"), BASE], timeout=900)
        if done.returncode != 0 and "debootstrap: not found" in done.stderr:
            pytest.skip("no debootstrap to build the base image (apt-get install debootstrap)")
        assert done.returncode == 0 and done.stdout.split() == [BASE], done.stderr[-3000:]
        env = {**os.environ, "UPAA_BASE_IMAGE": BASE}
        done = run(
            [*compose, "-f", "docker-compose.yml", "build", "secrets"], cwd=REPO, env=env, timeout=1200
        )
        assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
        yield compose


def test_the_image_imports_its_wheels_and_runs_upaa_sim(docker):
    code = "import pinocchio, mujoco, zenoh; print(pinocchio.__version__, mujoco.__version__)"
    done = run(["docker", "run", "--rm", "upaa:dev", "python", "-c", code])
    assert done.returncode == 0, done.stderr[-2000:]  # needs libgomp1, libquadmath0 (Dockerfile)
    done = run(["docker", "run", "--rm", "upaa:dev", "upaa", "sim", "--quiet", "--set", "task.distance=0.2"])
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)  # MuJoCo's UR10e and pinocchio's IK inside the image
    assert summary["veto_reason"] == "" and summary["box_travel_m"] > 0.05, summary


class Compose:
    """One compose project on the host's network, its router on a free loopback port."""

    def __init__(self, command: tuple[str, ...], tmp: Path, env: dict[str, str] = SHORT,
                 extra: tuple[str, ...] = ()) -> None:  # fmt: skip
        self.project = f"upaaci{os.getpid()}"
        self.endpoint = zc.endpoint(zc.free_port())
        short = tmp / "short.yml"
        short.write_text("services:\n" + "".join(
            f"  {s}:\n    environment:\n" + "".join(f"      {k}: \"{v}\"\n" for k, v in env.items())
            for s in SERVICES))  # fmt: skip
        files = ["-f", "docker-compose.yml", "-f", "deploy/compose.host.yml", "-f", str(short)]
        files += [a for f in extra for a in ("-f", f)]
        self.argv = [*command, "-p", self.project, *files]
        base = {k: v for k, v in os.environ.items() if not k.startswith("UPAA")}
        self.env = {**base, "UPAA_ROUTER": self.endpoint, "UPAA_BASE_IMAGE": BASE}
        self.tmp = tmp

    def __call__(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return run([*self.argv, *args], cwd=REPO, env=self.env, timeout=timeout)

    def ok(self, *args: str, timeout: float = 300) -> str:
        done = self(*args, timeout=timeout)
        assert done.returncode == 0, f"compose {' '.join(args)}:\n{(done.stdout + done.stderr)[-3000:]}"
        return done.stdout

    def container(self, service: str) -> str:
        return self.ok("ps", "-q", service).strip()

    def wait_healthy(self, services, timeout_s: float = 180) -> None:
        deadline = time.monotonic() + timeout_s
        left = set(services)
        while left:
            for s in sorted(left):
                state = run(["docker", "inspect", "-f", "{{.State.Status}} {{.State.Health.Status}}",
                             self.container(s)]).stdout.split()  # fmt: skip
                assert state and state[0] == "running", f"{s} is {state}:\n{self.ok('logs', s)[-3000:]}"
                if state[1:] == ["healthy"]:
                    left.discard(s)
            assert time.monotonic() < deadline, f"never healthy: {sorted(left)}"
            time.sleep(1.0)

    def credential(self, identity: str) -> Path:
        """The generated password of an identity, copied out of the volume the way docs/deployment.md says."""
        text = self.ok("run", "--rm", "-T", "--no-deps", "secrets", "cat", f"{SECRETS}/{identity}.password")
        path = self.tmp / f"{identity}.password"
        path.write_text(text)
        path.chmod(0o600)
        return path

    def leftovers(self) -> dict[str, list[str]]:
        label = f"label=com.docker.compose.project={self.project}"
        return {kind: run(["docker", *cmd, "-q", "--filter", label]).stdout.split()
                for kind, cmd in (("containers", ["ps", "-a"]), ("networks", ["network", "ls"]),
                                  ("volumes", ["volume", "ls"]))}  # fmt: skip


def upaa(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("UPAA")}
    return run([sys.executable, "-m", "upaa", *args], cwd=REPO, env=env, timeout=120)


def test_compose_up_on_the_host_network_from_no_credentials_to_down(docker, tmp_path):
    c = Compose(docker, tmp_path)
    assert not c.leftovers()["volumes"], "first use: no credentials volume yet"
    try:
        c.ok("up", "-d", "router")  # with its dependency: the one-shot that generates the credentials
        c.wait_healthy(["router"])
        secrets = c.container("secrets")
        assert run(["docker", "inspect", "-f", "{{.State.ExitCode}}", secrets]).stdout.strip() == "0"
        assert "(folder 0700, files 0600)" in c.ok("logs", "secrets")
        observer, operator = c.credential("observer"), c.credential("operator")
        check_logins(c.endpoint, observer)
        c.ok("up", "-d", *SERVICES)
        c.wait_healthy(SERVICES)  # each logged in with its generated password and joined the others
        # the operator's password, copied out as docs/deployment.md says, logs in from the host
        done = upaa("status", "--router", c.endpoint, "--user", "operator", "--password-file", str(operator))
        assert done.returncode == 0 and "supervisor" in done.stdout, done.stderr[-2000:]
        for tool in (["status"], ["topics"], ["echo", "robot/state", "--count", "1"]):
            done = upaa(*tool, "--router", c.endpoint, "--user", "observer", "--password-file", str(observer))
            assert done.returncode == 0, (tool, done.stderr[-2000:])
            assert {"status": "supervisor", "topics": "robot/state", "echo": "actual_TCP_speed"}[
                tool[0]
            ] in done.stdout
    finally:
        c("down", "-v", timeout=300)
    assert c.leftovers() == {"containers": [], "networks": [], "volumes": []}


def check_logins(endpoint: str, observer: Path) -> None:
    """No login, and every old committed password, refused; the generated observer's accepted."""
    logins = [None, *({"user": u, "password": OLD_PASSWORDS[u]} for u in IDENTITIES)]
    for usrpwd in logins:
        with pytest.raises(zenoh.ZError):
            zenoh.open(zc.build("client", connect=[endpoint], usrpwd=usrpwd)).close()
    password = observer.read_text().strip()
    assert len(password) == 43 and password not in OLD_PASSWORDS.values()  # token_urlsafe(32)
    zenoh.open(
        zc.build("client", connect=[endpoint], usrpwd={"user": "observer", "password": password})
    ).close()


def test_compose_pushes_and_upaa_kill_stops_the_robot_in_containers(docker, tmp_path):
    """The realtime push in containers, SCHED_FIFO from the cgroups' real-time CPU time (deploy/
    compose.rt-cgroup.yml): the push out completes with no latched veto (a HOLD may come), then
    `upaa kill` from the host stops the moving robot within the kill budget."""
    if not grants_rt_cgroup("upaa:dev"):
        pytest.skip(f"the daemon gives containers no real-time CPU time ({RT_FILE}: --cpu-rt-runtime)")
    c = Compose(docker, tmp_path, env=PUSH, extra=(RT_FILE,))
    cfg = load_config(REPO / "deploy" / "config" / "upaa.toml", environ=PUSH)
    session = None
    try:
        c.ok("up", "-d", "router")
        c.wait_healthy(["router"])
        observer = Credentials.from_file("observer", c.credential("observer"))
        operator = Credentials.from_file("operator", c.credential("operator"))
        session = zenoh.open(zc.build("client", connect=[c.endpoint], usrpwd=observer.usrpwd()))
        rec = RunCollector(cfg)
        handles = rec.attach(session)
        c.ok("up", "-d", *SERVICES)
        c.wait_healthy(SERVICES)
        for s in ("router", *SERVICES):  # the estimator is left unprioritised (off the hot path)
            assert ("SCHED_FIFO 30" in c.ok("logs", s)) == (s != "estimator"), c.ok("logs", s)[-2000:]
        leg_s = cfg.task.distance / cfg.task.speed
        end, deadline = None, time.monotonic() + 120
        while end is None:  # the tick where the push out is done (or a veto)
            end = rec.end_tick(leg_s, max_ticks(cfg))
            assert time.monotonic() < deadline, "the push did not finish"
            time.sleep(0.2)
        travel, holds = rec.progress_fields()["box_travel_m"], hold_spans(rec)
        print(f"\ncompose push: box travel {travel:.3f} m, holds {holds}")
        assert rec.veto() is None, rec.veto()  # a hold may come, a latched veto never
        assert travel > MIN_TRAVEL_M, (travel, holds)
        observed = SimpleNamespace(collector=rec, check_alive=lambda: None)  # what realtime.py reads
        wait_until(observed, lambda: speed(newest(observed)[0]) > 0.03, 30.0, "motion after the push out")
        t0 = tools.kill(c.endpoint, cfg.robot.id, reason="test", auth=operator).message["t_monotonic"]
        t1 = wait_until(
            observed, lambda: first_stopped_after(observed, t0, latched=True), 10.0, "the stop after the kill"
        )
        print(f"compose kill: stopped {1e3 * (t1 - t0):.1f} ms after it")
        assert t1 - t0 <= KILL_BUDGET_S, f"stopped {1e3 * (t1 - t0):.1f} ms after the kill"
        wait_until(observed, lambda: rec.veto() is not None, 10.0, "the latched kill")
        assert rec.veto().veto_reason == "kill", rec.veto()
        del handles
    finally:
        if session is not None:
            session.close()
        c("down", "-v", timeout=300)
    assert c.leftovers() == {"containers": [], "networks": [], "volumes": []}
