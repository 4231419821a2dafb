"""docker-compose.yml and deploy/Dockerfile, checked without a Docker engine."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from tests.compose_file import COMPOSE, REPO, SECRETS_DIR, env_of, load, local_path
from upaa.common.config import ENV_PREFIX, load_config
from upaa.services.cli import build_parser
from upaa.services.shell import security as zenoh_security
from upaa.services.shell import zenoh_config

pytest.importorskip("yaml")
SERVICES = ("robot", "controller", "supervisor", "estimator")
SOURCES = [p for d in ("common", "services") for p in (REPO / d).rglob("*.py")]


@pytest.fixture(scope="module")
def compose():
    return load()


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """This installation's credentials, as `upaa secrets init` makes them before `docker compose up`."""
    return zenoh_security.init_secrets(tmp_path_factory.mktemp("secrets") / "deploy-secrets")


def parse(argv: list[str]):
    assert argv[0] == "upaa", argv
    return build_parser().parse_args(argv[1:])


def test_five_services_and_one_image(compose):
    assert set(compose["services"]) == {"router", *SERVICES}
    for name, svc in compose["services"].items():
        assert svc["image"] == "upaa:dev", name
        assert svc["build"] == {"context": ".", "dockerfile": "deploy/Dockerfile"}, name


@pytest.mark.parametrize("name", ["router", *SERVICES])
def test_command_and_healthcheck_are_valid_upaa_commands(compose, name, monkeypatch):
    svc = compose["services"][name]
    monkeypatch.setenv(zenoh_config.DOCKER_HOSTS_ENV, env_of(svc)[zenoh_config.DOCKER_HOSTS_ENV])
    args = parse(svc["command"])
    assert args.command == "run" and args.service == name
    assert args.secure or args.user, "compose is always secure"
    if name == "router":
        assert zenoh_config.check_endpoint(args.listen, listen=True) == "tcp/router:7447"
    else:
        assert args.user == name and args.mode == "realtime"
        assert zenoh_config.check_endpoint(args.connect) == "tcp/router:7447"
    check = svc["healthcheck"]["test"]
    assert check[0] == "CMD"
    health = parse(check[1:])
    assert (health.command, health.service, health.router) == ("status", name, "tcp/router:7447")
    assert health.robot == load_config(environ=env_of(svc)).robot.id
    assert health.user and health.password_file


def test_restart_policies_keep_robot_and_supervisor_down(compose):
    policy = {name: svc["restart"] for name, svc in compose["services"].items()}
    assert policy == {"router": "unless-stopped", "robot": "no", "supervisor": "no",
                      "controller": "on-failure", "estimator": "on-failure"}  # fmt: skip


@pytest.mark.parametrize("name", ["router", *SERVICES])
def test_realtime_settings_config_mount_and_dependencies(compose, name):
    svc = compose["services"][name]
    assert "SYS_NICE" in svc["cap_add"]
    assert {"rtprio", "memlock"} <= set(svc["ulimits"])
    assert "./deploy/config:/etc/upaa:ro" in svc["volumes"]
    if name != "router":
        assert svc["depends_on"] == {"router": {"condition": "service_healthy"}}


def test_the_secrets_are_the_generated_files_and_never_committed(compose):
    generated = {f.name for f in zenoh_security.secret_files(REPO / "deploy" / "secrets")}
    files = [secret["file"] for secret in compose["secrets"].values()]
    assert files and all(f.startswith(SECRETS_DIR) and f[len(SECRETS_DIR) :] in generated for f in files)
    tracked = subprocess.run(["git", "ls-files", "deploy/secrets"], cwd=REPO, capture_output=True, text=True)
    assert tracked.returncode == 0 and tracked.stdout.split() == ["deploy/secrets/README.md"], tracked.stdout
    ignored = subprocess.run(["git", "check-ignore", *files], cwd=REPO, capture_output=True, text=True)
    assert ignored.stdout.split() == files, "git must ignore every generated credential"


def test_containers_run_as_the_owner_of_the_secrets():
    for name, svc in load()["services"].items():
        assert svc["user"] == "10001:10001", name  # the image's own unprivileged user by default
    for name, svc in load({"UPAA_UID": "1234", "UPAA_GID": "5678"})["services"].items():
        assert svc["user"] == "1234:5678", name  # `make compose`: the user who ran `upaa secrets init`


def test_every_referenced_file_exists(compose, generated):
    assert (REPO / compose["services"]["router"]["build"]["dockerfile"]).is_file()
    for name, svc in compose["services"].items():
        for volume in svc["volumes"]:
            assert (REPO / volume.split(":")[0]).exists(), volume
        argv = svc["command"] + svc["healthcheck"]["test"]
        paths = [a for a in argv if a.startswith("/")]
        assert paths, name
        for path in paths:
            local = local_path(compose, path, generated)
            assert local is not None and local.is_file(), f"{name}: {path} -> {local}"
        for secret in svc.get("secrets", []):
            assert secret in compose["secrets"], (name, secret)
        used = {a.rsplit("/", 1)[1] for a in argv if a.startswith("/run/secrets/")}
        assert used <= set(svc.get("secrets", [])), f"{name} reads a secret it is not given"


def test_every_environment_variable_is_consumed(compose):
    code = "\n".join(p.read_text() for p in SOURCES)
    for name, svc in compose["services"].items():
        for var, value in env_of(svc).items():
            if var.startswith(ENV_PREFIX):
                load_config(environ={var: value})  # a valid config key (unknown keys raise)
                assert name != "router", "the router reads no upaa configuration"
            else:
                assert re.search(rf'"{var}"', code), f"{name}: nothing in common/ or services/ reads {var}"


def test_credentials_never_inline(compose, generated):
    passwords = set(zenoh_security.read_users(generated / "users.txt").values())
    text = COMPOSE.read_text()
    assert len(passwords) == len(zenoh_security.IDENTITIES) and not any(p in text for p in passwords)
    assert "dev-only" not in text and "CHANGE-ME" not in text  # the old committed ones
    for svc in compose["services"].values():
        assert not any(re.search("pass|secret|token", k, re.I) for k in env_of(svc))
        argv = svc["command"] + svc["healthcheck"]["test"]
        assert "--password" not in argv


def test_dockerfile_slim_nonroot_and_no_secrets():
    text = (REPO / "deploy" / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    user = re.findall(r"^USER (\S+)", text, re.M)
    assert user and user[-1].split(":")[0] not in ("root", "0")
    assert re.search(r"^RUN pip install \.", text, re.M)
    copied = {path for src in re.findall(r"^COPY (.+) \S+$", text, re.M) for path in src.split()}
    assert all((REPO / path).exists() for path in copied), copied
    assert {"pyproject.toml", "setup.py", "upaa", "common", "services"} <= copied  # all `pip install .` needs
    assert "secrets" not in re.sub(r"#.*", "", text)
    assert "deploy/secrets" in (REPO / ".dockerignore").read_text().split()


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose (1.29, apt) not installed")
def test_docker_compose_config_accepts_the_file():
    done = subprocess.run(["docker-compose", "-f", str(COMPOSE), "config", "-q"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
