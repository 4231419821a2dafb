"""Zenoh config builder: multicast off, loopback endpoints only, the documented options."""

from __future__ import annotations

import json
import socket

import pytest

from upaa.services.shell import zenoh_config as zc


def _tree(cfg) -> dict:
    """The sections we set, read back from the built zenoh.Config (not from our dict)."""
    return {k: json.loads(cfg.get_json(k)) for k in ("mode", "listen", "connect", "scouting", "transport")}


def _endpoints(tree: dict, section: str) -> list[str]:
    eps = tree[section]["endpoints"]
    return [e for v in eps.values() for e in v] if isinstance(eps, dict) else list(eps)


@pytest.mark.parametrize("mode", ["peer", "client", "router"])
def test_multicast_off_and_only_loopback(mode):
    port = zc.free_port()
    listen = [] if mode == "client" else [zc.endpoint(port)]
    cfg = zc.build(mode, listen, ["tcp/127.0.0.1:7447"])
    tree = _tree(cfg)
    assert tree["mode"] == mode
    assert tree["scouting"]["multicast"]["enabled"] is False
    assert tree["scouting"]["gossip"]["enabled"] is True
    eps = _endpoints(tree, "listen") + _endpoints(tree, "connect")
    assert eps and all(e.startswith("tcp/127.0.0.1:") for e in eps)


def test_peer_default_listens_on_loopback_only():
    tree = _tree(zc.build("peer"))
    assert _endpoints(tree, "listen") == ["tcp/127.0.0.1:0"]


@pytest.mark.parametrize(
    "bad",
    [
        "tcp/0.0.0.0:7447",
        "tcp/[::]:7447",
        "tcp/[::1]:7447",
        "tcp/192.168.1.2:7447",
        "tcp/localhost:7447",
        "udp/127.0.0.1:7447",
        "tls/127.0.0.1:7447",
        "tcp/127.0.0.1:99999",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:7447#iface=eth0",
        "tcp/127.0.0.10:7447",
        " tcp/127.0.0.1:7447",
        "",
    ],
)
def test_non_loopback_rejected(bad):
    with pytest.raises(zc.ZenohConfigError, match="only tcp/127.0.0.1:PORT"):
        zc.build("peer", connect=[bad])
    with pytest.raises(zc.ZenohConfigError):
        zc.build("router", listen=[bad])


def test_port_zero_only_for_listen():
    zc.build("peer", listen=["tcp/127.0.0.1:0"])
    with pytest.raises(zc.ZenohConfigError):
        zc.build("client", connect=["tcp/127.0.0.1:0"])


def test_mode_and_listen_rules():
    with pytest.raises(zc.ZenohConfigError):
        zc.build("broker")
    with pytest.raises(zc.ZenohConfigError):
        zc.build("client", listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(zc.ZenohConfigError):
        zc.build("router", listen=[])


def test_lowlatency_and_lease():
    tree = _tree(zc.build("peer", lowlatency=True, lease_ms=500))
    assert tree["transport"]["unicast"]["lowlatency"] is True
    assert tree["transport"]["unicast"]["qos"]["enabled"] is False
    assert tree["transport"]["link"]["tx"]["lease"] == 500
    default = _tree(zc.build("peer"))
    assert default["transport"]["unicast"]["lowlatency"] is False
    with pytest.raises(zc.ZenohConfigError):
        zc.build("peer", lease_ms=10)


def test_free_port_is_bindable_on_loopback():
    port = zc.free_port()
    assert 0 < port < 65536
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
