"""Several robots on one Zenoh network: per-robot service identities and the access control scoped to them."""

from __future__ import annotations

import copy
from collections.abc import Iterable
from typing import Any

from upaa.common.wire.keys import SERVICES, check_name

SEPARATOR = "."  # r1.controller: robot r1's controller
ANY_ROBOT = "upaa/*/"  # how the shipped rules name every robot id
SCOPED_RULES = (*SERVICES, "reply-status")  # rules that name what a service may announce or put


def identity(robot_id: str, service: str) -> str:
    """The Zenoh user name of one robot's service: "<robot_id>.<service>"."""
    check_name("robot_id", robot_id)
    if service not in SERVICES:
        raise ValueError(f"service must be one of {SERVICES}, got {service!r}")
    return f"{robot_id}{SEPARATOR}{service}"


def identities(robots: Iterable[str]) -> list[str]:
    """Every robot's four service identities, robot by robot."""
    return [identity(robot, service) for robot in robots for service in SERVICES]


def robots_in(users: Iterable[str]) -> list[str]:
    """The robot ids that have per-robot identities among these user names, sorted."""
    found = set()
    for user in users:
        robot, sep, service = user.rpartition(SEPARATOR)
        if sep and service in SERVICES:
            found.add(robot)
    return sorted(found)


def scope_acl(acl: dict[str, Any], robots: Iterable[str]) -> dict[str, Any]:
    """The shipped access control with each service's rights split per robot.

    The shipped rules let the user "controller" command upaa/*/robot/speedj: every robot. Here each
    service rule becomes one rule per robot, on upaa/<robot>/..., for the user <robot>.<service>
    only, so r0's controller cannot command r1. The operator and the observer keep their rights
    over every robot (one person at the lab may stop them all).
    """
    robots = list(robots)
    out = copy.deepcopy(acl)
    rules = {r["id"]: r for r in out["rules"]}
    out["rules"] = [r for r in out["rules"] if r["id"] not in SCOPED_RULES]
    out["subjects"] = [s for s in out["subjects"] if s["id"] not in SERVICES]
    policies = [p for p in out["policies"] if not set(p["rules"]) & set(SCOPED_RULES)]
    qualified = []
    for robot in robots:
        for rule_id in SCOPED_RULES:
            keys = [k.replace(ANY_ROBOT, f"upaa/{robot}/", 1) for k in rules[rule_id]["key_exprs"]]
            out["rules"].append({**rules[rule_id], "id": f"{rule_id}@{robot}", "key_exprs": keys})
        for service in SERVICES:
            subject = f"{service}@{robot}"
            out["subjects"].append({"id": subject, "usernames": [identity(robot, service)]})
            rules_of = [subject, f"reply-status@{robot}"]
            policies.append({"id": subject, "rules": rules_of, "subjects": [subject]})
            qualified.append(subject)
    for policy in policies:
        policy["subjects"] = [s for s in policy["subjects"] if s not in SERVICES]
        if {"observe", "deliver"} <= set(policy["rules"]):
            policy["subjects"] += qualified
    out["policies"] = policies
    return out
