"""Key builder: every stream under upaa/<robot_id>/ and robot-id validation."""

from __future__ import annotations

import pytest

from upaa.common.wire.keys import SERVICES, Keys


def test_every_key():
    k = Keys("r0")
    assert k.state == "upaa/r0/robot/state"
    assert k.speedj == "upaa/r0/robot/speedj"
    assert k.stop == "upaa/r0/robot/stop"
    assert k.truth == "upaa/r0/robot/truth"
    assert k.telemetry == "upaa/r0/controller/telemetry"
    assert k.p_plus == "upaa/r0/estimator/p_plus"
    assert k.limits == "upaa/r0/supervisor/limits"
    assert k.veto == "upaa/r0/supervisor/veto"
    assert k.kill == "upaa/r0/supervisor/kill"
    assert k.reset == "upaa/r0/supervisor/reset"
    assert k.status("robot") == "upaa/r0/robot/status"
    assert k.alive("controller") == "upaa/r0/@alive/controller"
    assert k.all == "upaa/r0/**"
    assert k.all_status == "upaa/r0/*/status"
    assert k.all_alive == "upaa/r0/@alive/*"
    assert k.key("robot/state") == k.state
    assert k.service_of_alive(k.alive("estimator")) == "estimator"
    assert set(SERVICES) == {"robot", "controller", "supervisor", "estimator"}


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "**", "$x", "a#", "a?", "@r", "a b", "a\n", "x" * 65])
def test_bad_robot_id(bad):
    with pytest.raises(ValueError):
        Keys(bad)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "@alive"])
def test_bad_service(bad):
    with pytest.raises(ValueError):
        Keys("r0").status(bad)
    with pytest.raises(ValueError):
        Keys("r0").alive(bad)


def test_non_string_rejected():
    with pytest.raises(ValueError):
        Keys(3)  # type: ignore[arg-type]


def test_service_of_alive_other_robot():
    with pytest.raises(ValueError):
        Keys("r0").service_of_alive("upaa/r1/@alive/robot")


def test_keys_are_valid_zenoh_key_expressions():
    zenoh = pytest.importorskip("zenoh")
    k = Keys("robot-7.a_b")
    for key in (k.state, k.telemetry, k.alive("robot"), k.all, k.all_status, k.all_alive):
        zenoh.KeyExpr(key)
    assert zenoh.KeyExpr(k.all).intersects(zenoh.KeyExpr(k.state))
    assert not zenoh.KeyExpr(k.all).intersects(zenoh.KeyExpr(k.alive("robot")))
