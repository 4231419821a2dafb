"""docker compose for real: the base image from Debian packages, the image, and the services in containers
on the host's network (docker-compose.yml + deploy/compose.host.yml), from no credentials to `down`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.compose_file import REPO
from tests.docker_engine import engine
from tests.integration.test_access_control import OLD_PASSWORDS
from upaa.common.config import load_config
from upaa.common.law.reference import nominal_duration_s
from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import Limits
from upaa.services.runs.distributed import RunCollector
from upaa.services.runs.inprocess import max_ticks
from upaa.services.shell import zenoh_config as zc
from upaa.services.shell.security import IDENTITIES

pytestmark = pytest.mark.integration
BASE = "upaa-base:bookworm"
SECRETS = "/var/lib/upaa/secrets"
SERVICES = ("robot", "controller", "supervisor", "estimator")
# The test's only additions, as in tests/integration/test_compose_emulation.py: the point mass and a
# short push. Every limit is the shipped one.
SHORT = {"UPAA__ROBOT__ENV": "pointmass", "UPAA__TASK__DISTANCE": "0.2"}
STALE_RETRIES = 2  # a push a stall's stale_* veto ended is run again (services restarted), at most this often
STOPPED = 1e-3  # [m/s]: "stopped" is a TCP speed below 1 mm/s
MOVING = 0.03  # [m/s]: the push under way (0.1 m/s task speed), so that a stop can be seen
KILL_BUDGET_S = (
    0.100  # the kill switch's budget: 50 ticks at 500 Hz (tests/integration/test_faults_distributed.py)
)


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
    assert done.returncode == 0, done.stderr[-2000:]  # libgomp, libquadmath: issue 16's first defect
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


class Watch:
    """The run as the observer sees it from the host: a RunCollector, and when the first veto arrived."""

    def __init__(self, endpoint: str, observer: Path) -> None:
        self.cfg = load_config(REPO / "deploy" / "config" / "upaa.toml", environ=SHORT)
        creds = {"user": "observer", "password": observer.read_text().strip()}
        self.session = zenoh.open(zc.build("client", connect=[endpoint], usrpwd=creds))
        self.rec = RunCollector(self.cfg)
        self.veto_t: float | None = None
        self._lock = threading.Lock()

        def on_limits(sample: zenoh.Sample) -> None:
            with self._lock:
                if self.veto_t is None and codec.decode(Limits, sample.payload.to_bytes()).veto:
                    self.veto_t = time.monotonic()

        limits = self.session.declare_subscriber(Keys(self.cfg.robot.id).limits, on_limits)
        self.handles = [*self.rec.attach(self.session), limits]

    def close(self) -> None:
        self.session.close()

    def push(self, timeout_s: float = 180) -> Limits | None:
        """Wait for the push's end (x_d done, or a veto); the veto, or None."""
        deadline = time.monotonic() + timeout_s
        while self.rec.end_tick(nominal_duration_s(self.cfg.task), max_ticks(self.cfg)) is None:
            assert time.monotonic() < deadline, "the push did not finish"
            time.sleep(0.2)
        return self.rec.veto()

    def speeds(self) -> tuple[dict[int, float], dict[int, float]]:
        """Per robot tick: TCP speed [m/s], and an upper bound on its time on this host's monotonic clock.

        The stand-in stamps each state with its own time since its start; every state arrives after it
        was made, so its start is at most min(arrival - timestamp) (tests/integration/realtime.py)."""
        states, arrivals = self.rec.state.copy(), dict(self.rec.state_t)
        start = min(arrivals[k] - states[k].timestamp for k in arrivals if k in states)
        speed = {k: float(np.linalg.norm(s.actual_TCP_speed[:3])) for k, s in states.items()}
        return speed, {k: start + s.timestamp for k, s in states.items()}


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
        stale = run_push(c, observer)
        print(f"compose push: {stale} run(s) ended by a stale_* veto were run again")

        for tool in (["status"], ["topics"], ["echo", "robot/state", "--count", "1"]):
            done = upaa(*tool, "--router", c.endpoint, "--user", "observer", "--password-file", str(observer))
            assert done.returncode == 0, (tool, done.stderr[-2000:])
            assert {"status": "supervisor", "topics": "robot/state", "echo": "actual_TCP_speed"}[
                tool[0]
            ] in done.stdout

        kill_stops_the_robot(c, observer, operator)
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


def run_push(c: Compose, observer: Path) -> int:
    """The short push, to its end with no latched veto; how many runs a stale_* veto ended first."""
    for stale in range(STALE_RETRIES + 1):
        if stale:
            c.ok("stop", *SERVICES)  # none of the last run's messages reaches the new watch
        watch = Watch(c.endpoint, observer)
        try:
            c.ok("up", "-d", *SERVICES) if stale == 0 else c.ok("start", *SERVICES)
            c.wait_healthy(SERVICES)
            veto = watch.push()
            if veto is None:
                assert watch.rec.progress_fields()["box_travel_m"] > 0.05  # the box moved (about 0.09 m)
                return stale
            assert veto.veto_reason.startswith("stale_"), f"veto {veto.veto_reason}:\n{c.ok('logs')[-4000:]}"
        finally:
            watch.close()
    raise AssertionError(
        f"every run ended in a stale_* veto ({STALE_RETRIES + 1} runs):\n{c.ok('logs')[-4000:]}"
    )


def moving(watch: Watch) -> bool:
    """The newest state's TCP speed above MOVING (one snapshot: the subscriber keeps adding states)."""
    speed = watch.speeds()[0] if watch.rec.state_t else {}
    return bool(speed) and speed[max(speed)] > MOVING


def kill_stops_the_robot(c: Compose, observer: Path, operator: Path) -> None:
    """A new run (the four services restarted); `upaa kill` as the operator while the TCP moves."""
    c.ok("stop", *SERVICES)
    watch = Watch(c.endpoint, observer)
    try:
        c.ok("start", *SERVICES)
        deadline = time.monotonic() + 120
        while not moving(watch):
            assert watch.rec.veto() is None and time.monotonic() < deadline, "the push never got under way"
            time.sleep(0.01)
        done = upaa("kill", "--router", c.endpoint, "--user", "operator", "--password-file", str(operator),
                    "--reason", "compose test")  # fmt: skip
        assert done.returncode == 0, done.stderr
        wait = time.monotonic() + 10
        while watch.veto_t is None and time.monotonic() < wait:
            time.sleep(0.01)
        veto = watch.rec.veto()
        assert veto is not None and veto.veto_reason == "kill", veto
        time.sleep(0.5)  # the states after the stop
        speed, t = watch.speeds()
        stopped = [k for k in sorted(speed) if t[k] > watch.veto_t and speed[k] < STOPPED]
        assert stopped, "the robot never stopped"
        stopped = stopped[0]
        # the veto reached this host at veto_t; the robot's first state below 1 mm/s after it, at most:
        assert t[stopped] - watch.veto_t <= KILL_BUDGET_S, (
            f"stopped {1e3 * (t[stopped] - watch.veto_t):.1f} ms"
        )
        assert max(speed[k] for k in speed if t[k] < watch.veto_t) > MOVING  # it was moving at the kill
    finally:
        watch.close()
