"""Secure mode's static parts: docker host names in endpoints, credentials, and what the ACL allows."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
import zenoh

from upaa.common.wire.keys import SERVICES
from upaa.services import cli
from upaa.services.shell import fleet
from upaa.services.shell import security as zs
from upaa.services.shell import zenoh_config as zc

PUTS = {  # key -> the only identities that may put it
    "robot/speedj": {"controller"},
    "supervisor/limits": {"supervisor"},
    "supervisor/veto": {"supervisor"},
    "supervisor/kill": {"operator"},
    "supervisor/reset": {"operator"},
    "robot/state": {"robot"},
    "controller/telemetry": {"controller"},
    "estimator/p_plus": {"estimator"},
}


def allowed(acl: dict, message: str, key: str, flow: str = "ingress") -> set[str]:
    """The user names for which some allow rule covers (message, flow, key)."""
    rules = {r["id"]: r for r in acl["rules"]}
    users = {s["id"]: set(s["usernames"]) for s in acl["subjects"]}
    out: set[str] = set()
    for policy in acl["policies"]:
        for rule in (rules[r] for r in policy["rules"]):
            hit = rule["permission"] == "allow" and message in rule["messages"]
            hit = hit and flow in rule.get("flows", ["ingress", "egress"])
            if hit and any(zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key)) for k in rule["key_exprs"]):
                out |= set().union(*(users[s] for s in policy["subjects"]))
    return out


@pytest.fixture(scope="module")
def acl():
    return zs.load_acl()


def test_default_deny_and_no_deny_rules(acl):
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])


@pytest.mark.parametrize(("key", "who"), sorted(PUTS.items()))
def test_only_the_owner_may_put(acl, key, who):
    assert allowed(acl, "put", f"upaa/r0/{key}") == who
    assert allowed(acl, "put", f"upaa/r7/{key}") == who  # every robot id


def test_observer_puts_nothing_and_sees_everything(acl):
    for message in ("put", "delete", "liveliness_token", "declare_queryable", "reply"):
        assert "observer" not in allowed(acl, message, "upaa/r0/**")
        assert "observer" not in allowed(acl, message, "upaa/r0/@alive/robot")
    for message in ("declare_subscriber", "liveliness_query"):
        assert set(zs.IDENTITIES) <= allowed(acl, message, "upaa/r0/robot/state")
    for key in ("upaa/r0/robot/status", "upaa/r0/*/status", "upaa/r0/supervisor/params", "upaa/r0/*/params"):
        assert set(zs.IDENTITIES) <= allowed(acl, "query", key)  # status, `upaa param list|get`


OWNERS = ("controller", "supervisor", "estimator")
COMMANDS = ["upaa/r0/controller/tare", *(f"upaa/r0/{s}/params/set" for s in OWNERS)]


@pytest.mark.parametrize("key", COMMANDS)
def test_only_the_operator_may_tare_and_set_a_live_parameter(acl, key):
    assert allowed(acl, "query", key) == {"operator"}  # a wildcard one: the shell answers exact keys only
    assert set(zs.IDENTITIES) <= allowed(acl, "liveliness_query", "upaa/r0/@alive/*")
    for message in ("put", "reply", "liveliness_token", "declare_subscriber"):
        assert set(zs.IDENTITIES) <= allowed(acl, message, "upaa/r0/robot/state", "egress")


@pytest.mark.parametrize("service", ["robot", "controller", "supervisor", "estimator"])
def test_each_service_announces_only_itself(acl, service):
    assert allowed(acl, "liveliness_token", f"upaa/r0/@alive/{service}") == {service}
    assert allowed(acl, "declare_queryable", f"upaa/r0/{service}/status") == {service}
    assert service in allowed(acl, "reply", "upaa/r0/*/status")


def test_credentials_from_files(tmp_path):
    file = tmp_path / "pw"
    file.write_text("s3cret\n")
    cred = zs.Credentials.from_file("controller", file)
    assert cred.usrpwd() == {"user": "controller", "password": "s3cret"}
    assert "s3cret" not in repr(cred)
    file.write_text("")
    with pytest.raises(zs.SecurityError):
        zs.Credentials.from_file("controller", file)
    with pytest.raises(zs.SecurityError):
        zs.Credentials.from_file("controller", tmp_path / "missing")


def test_router_security_and_a_bad_acl(tmp_path, monkeypatch):
    monkeypatch.setenv(zs.SECRETS_ENV, str(zs.init_secrets(tmp_path / "secrets")))
    sec = zs.router_security(None, None)
    cfg = zc.build("router", [zc.endpoint(zc.free_port())], **sec)
    assert cfg.get_json("transport/auth/usrpwd/dictionary_file").strip('"') == str(zs.users_file().resolve())
    bad = tmp_path / "acl.json5"
    bad.write_text("{enabled: true, default_permission: 'allow'}")
    with pytest.raises(zs.SecurityError):
        zs.load_acl(bad)
    with pytest.raises(zc.ZenohConfigError):
        zc.build("peer", access_control=zs.load_acl())


def test_container_names_only_when_listed(monkeypatch):
    monkeypatch.delenv(zc.DOCKER_HOSTS_ENV, raising=False)
    with pytest.raises(zc.ZenohConfigError, match="only tcp/127.0.0.1:PORT"):
        zc.check_endpoint("tcp/router:7447")
    monkeypatch.setenv(zc.DOCKER_HOSTS_ENV, "router")
    assert zc.check_endpoint("tcp/router:7447") == "tcp/router:7447"
    assert zc.check_endpoint("tcp/router:7447", listen=True) == "tcp/router:7447"
    for bad in ("tcp/robot:7447", "tcp/0.0.0.0:7447", "tcp/192.168.1.2:7447", "tcp/localhost:7447",
                "tcp/router.example.com:7447", "udp/router:7447"):  # fmt: skip
        with pytest.raises(zc.ZenohConfigError):
            zc.check_endpoint(bad)
    for bad in ("localhost", "0.0.0.0", "10.0.0.1", "a.b", "127.0.0.1"):
        monkeypatch.setenv(zc.DOCKER_HOSTS_ENV, bad)
        with pytest.raises(zc.ZenohConfigError):
            zc.docker_hosts()


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_generated_credentials_are_random_private_and_agree_with_the_acl(tmp_path):
    folder = zs.init_secrets(tmp_path / "a" / "secrets")
    users = zs.read_users(folder / "users.txt")
    subjects = {u for s in zs.load_acl()["subjects"] for u in s["usernames"]}
    assert set(users) == subjects == set(zs.IDENTITIES)
    for user, password in users.items():
        assert zs.Credentials.from_file(user, folder / f"{user}.password").password == password
        assert len(password) == 43  # token_urlsafe(32): 256 bits in base64url
    other = zs.read_users(zs.init_secrets(tmp_path / "b") / "users.txt")
    assert len(set(users.values()) | set(other.values())) == 2 * len(zs.IDENTITIES)  # no two alike
    assert mode(folder) == 0o700
    assert sorted(f.name for f in folder.iterdir()) == sorted(f.name for f in zs.secret_files(folder))
    assert all(mode(f) == 0o600 for f in folder.iterdir())


def test_init_refuses_to_overwrite_unless_forced_and_ensure_keeps_them(tmp_path):
    folder = zs.init_secrets(tmp_path)
    before = zs.read_users(folder / "users.txt")
    with pytest.raises(zs.SecurityError, match="already holds credentials"):
        zs.init_secrets(folder)
    assert zs.ensure_secrets(folder) == folder and zs.read_users(folder / "users.txt") == before
    zs.init_secrets(folder, force=True)
    after = zs.read_users(folder / "users.txt")
    assert set(after) == set(before) and not set(after.values()) & set(before.values())
    assert all(mode(f) == 0o600 for f in folder.iterdir())


def test_ensure_generates_on_first_use_and_refuses_a_partial_set(tmp_path, monkeypatch):
    monkeypatch.setenv(zs.SECRETS_ENV, str(tmp_path / "first-use"))
    folder = zs.ensure_secrets()
    assert folder == tmp_path / "first-use" and set(zs.read_users()) == set(zs.IDENTITIES)
    (folder / "robot.password").unlink()
    with pytest.raises(zs.SecurityError, match="some credentials are missing"):
        zs.ensure_secrets()
    assert not (folder / "robot.password").exists()  # never completed with a password the router lacks


def test_upaa_secrets_init_says_where_never_what(tmp_path, capsys):
    folder = tmp_path / "s"
    assert cli.main(["secrets", "init", "--dir", str(folder)]) == 0
    out = capsys.readouterr()
    passwords = zs.read_users(folder / "users.txt").values()
    assert str(folder) in out.out and not any(p in out.out + out.err for p in passwords)
    assert cli.main(["secrets", "init", "--dir", str(folder)]) == 1
    assert "--force" in capsys.readouterr().err
    kept = dict(zs.read_users(folder / "users.txt"))
    assert cli.main(["secrets", "init", "--dir", str(folder), "--if-missing"]) == 0
    assert zs.read_users(folder / "users.txt") == kept
    assert cli.main(["secrets", "init", "--dir", str(folder), "--force"]) == 0
    assert zs.read_users(folder / "users.txt") != kept


def test_a_fleet_acl_scopes_each_robots_services_to_that_robot():
    fleet_users = [*fleet.identities(["r0", "r1"]), "operator", "observer"]
    acl = fleet.scope_acl(zs.load_acl(), fleet.robots_in(fleet_users))
    for key, who in PUTS.items():
        for robot in ("r0", "r1"):
            want = {f"{robot}.{w}" if w in SERVICES else w for w in who}
            assert allowed(acl, "put", f"upaa/{robot}/{key}") == want, key
        assert allowed(acl, "put", f"upaa/r7/{key}") <= {"operator"}  # no robot's service outside its own
    assert allowed(acl, "reply", "upaa/r1/robot/status") == {"r1.robot", "r1.controller", "r1.supervisor",
                                                            "r1.estimator"}  # fmt: skip
    assert set(fleet_users) <= allowed(acl, "declare_subscriber", "upaa/r0/robot/state")
    zc.build("router", ["tcp/127.0.0.1:7447"], access_control=acl)  # zenoh accepts the scoped section


def test_fleet_identities_name_their_robot():
    assert fleet.identity("r1", "controller") == "r1.controller"
    users = ["r1.controller", "r0.robot", "operator", "controller", "x.operator"]
    assert fleet.robots_in(users) == ["r0", "r1"]
    with pytest.raises(ValueError, match="service"):
        fleet.identity("r1", "operator")
    with pytest.raises(ValueError, match="robot_id"):
        fleet.identity("r/1", "robot")


def test_fleet_secrets_hold_every_robots_identities(tmp_path):
    folder = zs.init_secrets(tmp_path, robots=["r0", "r1"])
    users = zs.read_users(folder / "users.txt")
    assert set(users) == {*fleet.identities(["r0", "r1"]), "operator", "observer"}
    assert sorted(f.name for f in folder.iterdir()) == sorted(f.name for f in zs.secret_files(folder))
    assert zs.ensure_secrets(folder) == folder  # the fleet set is complete: kept as it is
    zs.init_secrets(folder, force=True)  # back to one robot: no fleet password is left behind
    assert sorted(f.name for f in folder.glob("*.password")) == sorted(f"{u}.password" for u in zs.IDENTITIES)
