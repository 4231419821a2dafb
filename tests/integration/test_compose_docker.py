"""docker compose for real: the base image from Debian packages, the image, and the services in containers
on the host's network (docker-compose.yml + deploy/compose.host.yml), from no credentials to `down`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from tests.compose_file import REPO
from tests.docker_engine import engine
from tests.integration.test_access_control import OLD_PASSWORDS
from upaa.services.shell import zenoh_config as zc
from upaa.services.shell.security import IDENTITIES

pytestmark = pytest.mark.integration
BASE = "upaa-base:bookworm"
SECRETS = "/var/lib/upaa/secrets"
SERVICES = ("robot", "controller", "supervisor", "estimator")
# The test's only additions, as in tests/integration/test_compose_emulation.py: the point mass and a
# short push. Every limit is the shipped one. Whether the push completes in containers is not asserted:
# it does not yet on this kind of machine (docs/deployment.md, "What the compose test shows").
SHORT = {"UPAA__ROBOT__ENV": "pointmass", "UPAA__TASK__DISTANCE": "0.2"}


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

    def __init__(self, command: tuple[str, ...], tmp: Path) -> None:
        self.project = f"upaaci{os.getpid()}"
        self.endpoint = zc.endpoint(zc.free_port())
        short = tmp / "short.yml"
        short.write_text("services:\n" + "".join(
            f"  {s}:\n    environment:\n" + "".join(f"      {k}: \"{v}\"\n" for k, v in SHORT.items())
            for s in SERVICES))  # fmt: skip
        files = ["-f", "docker-compose.yml", "-f", "deploy/compose.host.yml", "-f", str(short)]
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
