"""docker-compose.yml, its variants (override, deploy/compose.host.yml, deploy/compose.rt.yml,
deploy/compose.rt-cgroup.yml) and deploy/Dockerfile, checked without a Docker engine."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from tests.compose_file import COMPOSE, REPO, SECRETS_MOUNT, env_of, load, local_path
from upaa.common.config import ENV_PREFIX, load_config
from upaa.services.cli import build_parser
from upaa.services.shell import security as zenoh_security
from upaa.services.shell import zenoh_config

yaml = pytest.importorskip("yaml")
SERVICES = ("robot", "controller", "supervisor", "estimator")
LONG_RUNNING = ("router", *SERVICES)
SOURCES = [p for d in ("common", "services") for p in (REPO / d).rglob("*.py")]
VARIANTS = {name: REPO / name for name in ("docker-compose.override.yml", "deploy/compose.host.yml",
                                            "deploy/compose.rt.yml",
                                            "deploy/compose.rt-cgroup.yml")}  # fmt: skip


@pytest.fixture(scope="module")
def compose():
    return load()


def variant(name: str) -> dict:
    return yaml.safe_load(VARIANTS[name].read_text())


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """The credentials volume after the `secrets` service ran: this installation's own."""
    return zenoh_security.init_secrets(tmp_path_factory.mktemp("volume") / "secrets")


def parse(argv: list[str], env: dict[str, str], monkeypatch):
    """argv parsed as a container would: with the service's environment (UPAA_ROUTER sets defaults)."""
    assert argv[0] == "upaa", argv
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    return build_parser().parse_args(argv[1:])


def test_six_services_and_one_image(compose):
    assert set(compose["services"]) == {"secrets", *LONG_RUNNING}
    for name, svc in compose["services"].items():
        assert svc["image"] == "upaa:dev", name
        assert svc["build"] == {"context": ".", "dockerfile": "deploy/Dockerfile", "network": "host",
                                "args": {"BASE_IMAGE": "python:3.11-slim"}}, name  # fmt: skip
    assert load({"UPAA_BASE_IMAGE": "upaa-base:bookworm"})["services"]["robot"]["build"]["args"] == {
        "BASE_IMAGE": "upaa-base:bookworm"
    }


@pytest.mark.parametrize("name", LONG_RUNNING)
def test_command_and_healthcheck_are_valid_upaa_commands(compose, name, monkeypatch):
    svc = compose["services"][name]
    env = env_of(svc)
    assert env["UPAA_ROUTER"] == "tcp/router:7447"  # the router's address from the environment, by default
    assert load({"UPAA_ROUTER": "tcp/router:7448"})["services"][name]["environment"]["UPAA_ROUTER"].endswith(
        ":7448"
    )
    args = parse(svc["command"], env, monkeypatch)
    assert args.command == "run" and args.service == name
    assert args.secure or args.user, "compose is always secure"
    if name == "router":
        assert zenoh_config.check_endpoint(args.listen, listen=True) == "tcp/router:7447"
    else:
        assert args.user == name and args.mode == "realtime"
        assert zenoh_config.check_endpoint(args.connect) == "tcp/router:7447"
    # healthy while the process touches its health file: the path from the environment, for both
    assert args.health_file == env["UPAA_HEALTH_FILE"] and args.health_file.startswith("/tmp/")
    check = svc["healthcheck"]["test"]
    assert check[0] == "CMD-SHELL" and '"$UPAA_HEALTH_FILE"' in check[1] and "-newermt" in check[1]


def test_the_router_address_defaults_to_loopback_without_the_environment(monkeypatch):
    """The positive control of the test above: the defaults come from UPAA_ROUTER, not from the parser."""
    monkeypatch.delenv("UPAA_ROUTER", raising=False)
    args = build_parser().parse_args(["run", "robot"])
    assert (
        args.connect == "tcp/127.0.0.1:7447" and build_parser().parse_args(["run", "router"]).listen is None
    )


def test_the_one_shot_generates_the_credentials_into_the_volume(compose, monkeypatch):
    svc = compose["services"]["secrets"]
    args = parse(svc["command"], env_of(svc), monkeypatch)
    assert (args.command, args.action, args.dir, args.if_missing) == ("secrets", "init", SECRETS_MOUNT, True)
    assert svc["volumes"] == [f"secrets:{SECRETS_MOUNT}"]  # the only one that writes there
    assert (
        svc["network_mode"] == "none"
        and svc["restart"] == "no"
        and "depends_on" not in svc
        or not svc["depends_on"]
    )
    assert compose["volumes"] == {"secrets": {}}
    done = "service_completed_successfully"
    assert compose["services"]["router"]["depends_on"] == {"secrets": {"condition": done}}
    for name in SERVICES:
        assert compose["services"][name]["depends_on"] == {
            "secrets": {"condition": done}, "router": {"condition": "service_healthy"}}  # fmt: skip


def test_restart_policies_keep_robot_and_supervisor_down(compose):
    policy = {name: svc["restart"] for name, svc in compose["services"].items()}
    assert policy == {"router": "unless-stopped", "robot": "no", "supervisor": "no", "secrets": "no",
                      "controller": "on-failure", "estimator": "on-failure"}  # fmt: skip


@pytest.mark.parametrize("name", LONG_RUNNING)
def test_config_and_credentials_mounted_read_only(compose, name):
    assert compose["services"][name]["volumes"] == [
        "./deploy/config:/etc/upaa:ro",
        f"secrets:{SECRETS_MOUNT}:ro",
    ]


def test_what_the_host_variant_cannot_take_is_in_the_files_it_leaves_out(compose):
    """Compose 1.29 cannot remove a key an earlier file set: no ports, ulimits or cap_add in the base file."""
    for name, svc in compose["services"].items():
        assert not {"ports", "ulimits", "cap_add", "network_mode"} & set(svc) or name == "secrets", name
    bridge = variant("docker-compose.override.yml")["services"]
    assert bridge == {
        "router": {"ports": ["127.0.0.1:${UPAA_ROUTER_PORT:-7447}:7447"]}
    }  # the host's loopback
    rt = variant("deploy/compose.rt.yml")["services"]
    assert set(rt) == set(LONG_RUNNING)
    for svc in rt.values():
        assert svc == {"cap_add": ["SYS_NICE"], "ulimits": {"rtprio": 99, "memlock": -1}}


def test_the_real_time_budgets_fit_the_daemons_share_and_pause_less_than_a_stale_limit():
    """deploy/compose.rt-cgroup.yml: the four hot-path containers' shares of each CPU add up to at most
    the daemon's (a kernel refuses more), and a throttled container waits at most one period, well
    below the 20 ms staleness limits."""
    from tests.docker_engine import RT_RUNTIME_US

    rt = variant("deploy/compose.rt-cgroup.yml")["services"]
    assert set(rt) == set(LONG_RUNNING) - {"estimator"}  # off the hot path, with its own fallback
    share = sum(svc["cpu_rt_runtime"] / svc["cpu_rt_period"] for svc in rt.values())
    assert 0.9 <= share <= RT_RUNTIME_US / 1e6, share
    cfg = load_config(REPO / "deploy" / "config" / "upaa.toml")
    limit_ms = min(cfg.robot.watchdog_ms, cfg.supervisor.heartbeat_timeout_ms)
    for svc in rt.values():
        assert svc["user"] == "root" and svc["cap_add"] == ["SYS_NICE"]  # FIFO without the rtprio limit
        assert 1e-3 * svc["cpu_rt_period"] <= limit_ms / 2, svc


def test_the_host_variant_is_loopback_only(monkeypatch):
    host = variant("deploy/compose.host.yml")["services"]
    assert set(host) == set(LONG_RUNNING)  # the one-shot has no network at all (network_mode none)
    for svc in host.values():
        assert svc["network_mode"] == "host" and set(svc) == {"network_mode", "environment"}
        env = {k: str(v) for k, v in svc["environment"].items()}
        assert env == {"UPAA_ROUTER": "${UPAA_ROUTER:-tcp/127.0.0.1:7447}", "UPAA_ZENOH_DOCKER_HOSTS": ""}
        monkeypatch.setenv(zenoh_config.DOCKER_HOSTS_ENV, env["UPAA_ZENOH_DOCKER_HOSTS"])
        assert zenoh_config.check_endpoint("tcp/127.0.0.1:7447") and not zenoh_config.docker_hosts()
        with pytest.raises(zenoh_config.ZenohConfigError):  # no container name is accepted there
            zenoh_config.check_endpoint("tcp/router:7447")
    code = re.sub(r"#.*", "", VARIANTS["deploy/compose.host.yml"].read_text())
    assert not re.search(r"172\.|0\.0\.0\.0", code)


def test_every_password_file_is_a_generated_one_and_none_is_committed(compose):
    names = {f.name for f in zenoh_security.secret_files(REPO / "deploy" / "secrets")}
    for svc in compose["services"].values():
        argv = svc["command"] + svc.get("healthcheck", {}).get("test", [])
        used = [a for a in argv if a.startswith(SECRETS_MOUNT + "/")]
        assert all(a[len(SECRETS_MOUNT) + 1 :] in names for a in used), used
    tracked = subprocess.run(["git", "ls-files", "deploy/secrets"], cwd=REPO, capture_output=True, text=True)
    assert tracked.returncode == 0 and tracked.stdout.split() == ["deploy/secrets/README.md"], tracked.stdout
    files = [f"deploy/secrets/{n}" for n in sorted(names)]
    ignored = subprocess.run(["git", "check-ignore", *files], cwd=REPO, capture_output=True, text=True)
    assert ignored.stdout.split() == files, "git must ignore every generated credential"


def test_every_referenced_file_exists(compose, generated):
    assert (REPO / compose["services"]["router"]["build"]["dockerfile"]).is_file()
    for name in LONG_RUNNING:
        svc = compose["services"][name]
        assert (REPO / svc["volumes"][0].split(":")[0]).is_dir()
        paths = [a for a in svc["command"] if a.startswith("/")]
        assert paths, name
        for path in paths:
            local = local_path(path, generated)
            assert local is not None and local.is_file(), f"{name}: {path} -> {local}"
        if name != "router":  # each service logs in with its own identity
            assert [p for p in paths if p.startswith(SECRETS_MOUNT)] == [f"{SECRETS_MOUNT}/{name}.password"]


def test_every_environment_variable_is_consumed(compose):
    code = "\n".join(p.read_text() for p in SOURCES)
    host = variant("deploy/compose.host.yml")["services"]["robot"]["environment"]
    for name, svc in compose["services"].items():
        for var, value in {**env_of(svc), **{k: str(v) for k, v in host.items()}}.items():
            if var.startswith(ENV_PREFIX):
                load_config(environ={var: value})  # a valid config key (unknown keys raise)
                assert name != "router", "the router reads no upaa configuration"
            else:
                assert re.search(rf'"{var}"', code), f"{name}: nothing in common/ or services/ reads {var}"


def test_credentials_never_inline(compose, generated):
    passwords = set(zenoh_security.read_users(generated / "users.txt").values())
    texts = [COMPOSE.read_text(), *(p.read_text() for p in VARIANTS.values())]
    assert len(passwords) == len(zenoh_security.IDENTITIES)
    assert not any(p in text for p in passwords for text in texts)
    assert not any("dev-only" in text or "CHANGE-ME" in text for text in texts)  # the old committed ones
    for svc in compose["services"].values():
        assert not any(re.search("pass|secret|token", k, re.I) for k in env_of(svc))
        assert "--password" not in svc["command"] + svc.get("healthcheck", {}).get("test", [])


def test_dockerfile_takes_its_base_and_brings_the_shared_libraries():
    text = (REPO / "deploy" / "Dockerfile").read_text()
    code = re.sub(r"#.*", "", text)
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", text, re.M)
    # the dependencies (deps, and runtime: the same without pip), the package, and the final stage
    assert re.findall(r"^FROM (\S+)", text, re.M) == ["${BASE_IMAGE}", "deps", "deps", "${BASE_IMAGE}"]
    # the final stage adds the venv and then the package: a code change leaves the venv's layer as it is
    copies = ["runtime /opt/venv /opt/venv", "package /stage/ /"]
    assert re.findall(r"^COPY --from=(.+)$", text, re.M) == copies
    assert "libgomp1" in code and "libquadmath0" in code  # pinocchio's wheels link both
    user = re.findall(r"^USER (\S+)", text, re.M)
    assert user and user[-1].split(":")[0] not in ("root", "0")
    assert re.search(r"install -d -o upaa -g upaa -m 0700 " + re.escape(SECRETS_MOUNT), code)
    copied = {path for src in re.findall(r"^COPY (?!--from)(.+) \S+$", text, re.M) for path in src.split()}
    assert all((REPO / path).exists() for path in copied), copied
    assert {"pyproject.toml", "setup.py", "upaa", "common", "services"} <= copied  # all `pip install .` needs
    assert "secrets" not in re.sub(re.escape(SECRETS_MOUNT), "", code)
    assert "deploy/secrets" in (REPO / ".dockerignore").read_text().split()


def test_the_base_image_script_names_its_packages_and_key():
    text = (REPO / "deploy" / "base-image.sh").read_text()
    packages = re.search(r"^PACKAGES=(\S+)$", text, re.M).group(1).split(",")
    assert {"python3", "python3-venv", "ca-certificates", "libgomp1", "libquadmath0"} == set(packages)
    assert "upaa.base.key" in text and "--variant=minbase" in text


HOST = ["docker-compose.yml", "deploy/compose.host.yml"]


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose (1.29, apt) not installed")
@pytest.mark.parametrize(
    "files",
    [[], HOST, [*HOST, "deploy/compose.rt.yml"], [*HOST, "deploy/compose.rt-cgroup.yml"]],
    ids=["bridge", "host", "rt", "rt-cgroup"],
)
def test_docker_compose_config_accepts_the_files(files):
    done = subprocess.run(["docker-compose", *(a for f in files for a in ("-f", f)), "config"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    merged = yaml.safe_load(done.stdout)["services"]
    host = "deploy/compose.host.yml" in files
    assert all((merged[s].get("network_mode") == "host") == host for s in LONG_RUNNING)
    assert ("ports" in merged["router"]) == (not files)  # the override only without -f
    assert all(("ulimits" in merged[s]) == ("deploy/compose.rt.yml" in files) for s in LONG_RUNNING)
