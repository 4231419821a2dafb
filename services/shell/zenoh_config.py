"""The one Zenoh config builder: loopback TCP only, multicast scouting off, gossip for peer-to-peer."""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import zenoh

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"tcp/(127\.0\.0\.1|[a-z][a-z0-9-]{0,62}):(\d{1,5})")
# Docker compose only: container host names (DNS labels, never addresses) an endpoint may name besides
# 127.0.0.1, comma-separated. Unset, the default, allows loopback only. See docs/deployment.md.
DOCKER_HOSTS_ENV = "UPAA_ZENOH_DOCKER_HOSTS"


class ZenohConfigError(ValueError):
    """An endpoint or option that this project does not allow."""


def docker_hosts(environ: dict[str, str] | None = None) -> frozenset[str]:
    """The container host names allowed by UPAA_ZENOH_DOCKER_HOSTS (empty when unset: loopback only)."""
    raw = (os.environ if environ is None else environ).get(DOCKER_HOSTS_ENV, "")
    names = frozenset(n.strip() for n in raw.split(",") if n.strip())
    bad = sorted(n for n in names if n == "localhost" or not _ENDPOINT.fullmatch(f"tcp/{n}:1"))
    if bad or "127.0.0.1" in names:
        raise ZenohConfigError(f"{DOCKER_HOSTS_ENV} takes container host names (DNS labels), got {raw!r}")
    return names


def check_endpoint(endpoint: str, *, listen: bool = False) -> str:
    """Accept only tcp/127.0.0.1:PORT (PORT 0, an ephemeral port, only for listening).

    Under docker compose, tcp/NAME:PORT is accepted too for a NAME listed in UPAA_ZENOH_DOCKER_HOSTS.
    """
    match = _ENDPOINT.fullmatch(endpoint) if isinstance(endpoint, str) else None
    host_ok = bool(match) and (match.group(1) == "127.0.0.1" or match.group(1) in docker_hosts())
    port = int(match.group(2)) if match and host_ok else -1
    if not (1 if not listen else 0) <= port <= 65535:
        raise ZenohConfigError(
            f"endpoint {endpoint!r} rejected: only tcp/127.0.0.1:PORT is allowed"
            + ("" if listen else " (PORT 1-65535)")
            + (f" (a container name only if listed in {DOCKER_HOSTS_ENV})" if match and not host_ok else "")
        )
    return endpoint


def endpoint(port: int) -> str:
    return check_endpoint(f"tcp/127.0.0.1:{port}")


def config_dict(
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    *,
    lowlatency: bool = False,
    lease_ms: int | None = None,
    usrpwd: dict[str, str] | None = None,
    access_control: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON tree behind build(). A peer given no listen endpoint listens on 127.0.0.1:0.

    usrpwd is transport.auth.usrpwd ({user, password} to log in, {dictionary_file} on a router);
    access_control is the router's ACL section (see services/shell/security.py).
    """
    if mode not in MODES:
        raise ZenohConfigError(f"mode must be one of {MODES}, got {mode!r}")
    if listen is None:
        listen = ["tcp/127.0.0.1:0"] if mode == "peer" else []
    if mode == "client" and listen:
        raise ZenohConfigError("a client does not listen")
    if mode == "router" and not listen:
        raise ZenohConfigError("a router needs a listen endpoint")
    listen = [check_endpoint(e, listen=True) for e in listen]
    connect = [check_endpoint(e) for e in connect]
    tree: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {
            "multicast": {"enabled": False},
            # Peers learn each other's (loopback) listen locators from the router, then
            # connect directly; the router only brokers discovery (the rmw_zenoh pattern).
            # Measured with 1.10.2: with gossip off, two peers on one router exchange nothing.
            # Of two peers only the one with the greater Zenoh id connects: when both dialled each
            # other at once, a pair sometimes ended with no link at all and never saw each other
            # (docs/performance.md, "Start-up").
            "gossip": {
                "enabled": True,
                "multihop": False,
                "autoconnect": {"router": [], "peer": ["router", "peer"]},
                "autoconnect_strategy": {"peer": {"to_router": "always", "to_peer": "greater-zid"}},
            },
        },
    }
    transport: dict[str, Any] = {}
    if lowlatency:
        transport["unicast"] = {"lowlatency": True, "qos": {"enabled": False}}
    if lease_ms is not None:
        if not 100 <= int(lease_ms) <= 3_600_000:
            raise ZenohConfigError(f"lease_ms must be in [100, 3600000], got {lease_ms}")
        transport["link"] = {"tx": {"lease": int(lease_ms)}}
    if usrpwd:
        transport["auth"] = {"usrpwd": dict(usrpwd)}
    if transport:
        tree["transport"] = transport
    if access_control is not None:
        if mode != "router":
            raise ZenohConfigError("access control belongs on the router (peers' direct links bypass it)")
        tree["access_control"] = access_control
    return tree


def build(
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    *,
    lowlatency: bool = False,
    lease_ms: int | None = None,
    usrpwd: dict[str, str] | None = None,
    access_control: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A zenoh.Config for this project; see config_dict()."""
    tree = config_dict(mode, listen, connect, lowlatency=lowlatency, lease_ms=lease_ms, usrpwd=usrpwd,
                       access_control=access_control)  # fmt: skip
    return zenoh.Config.from_json5(json.dumps(tree))


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def join_error(endpoint: str, exc: Exception) -> str:
    """The one-line reason a client or service could not open its session to the router."""
    reason = str(exc).split("!")[0]  # zenoh appends the Rust source location after "!"
    return f"cannot join the router at {endpoint} (no router there, or it refused the login: {reason})"


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    return zenoh.open(cfg)


@contextmanager
def session(cfg: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a session and always close it (callback subscribers otherwise hang the exit)."""
    s = zenoh.open(cfg)
    try:
        yield s
    finally:
        s.close()
