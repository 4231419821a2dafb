"""A Zenoh router in this Python process, on tcp/127.0.0.1:PORT, until SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from upaa.services.shell import security as zenoh_security
from upaa.services.shell import zenoh_config
from upaa.services.shell.health import HealthFile
from upaa.services.shell.realtime import tune_process


def main(
    port: int,
    *,
    lowlatency: bool = False,
    lease_ms: int | None = None,
    listen: str | None = None,
    secure: bool = False,
    users_file: str | None = None,
    acl_file: str | None = None,
    links: tuple[str, ...] = (),
    health_file: str | None = None,
) -> int:
    """Run the router; print one ready line; return 0 after a signal.

    listen overrides tcp/127.0.0.1:port (docker compose: tcp/router:7447). secure turns on usrpwd
    with the users file and the access control file (defaults in services/shell/security.py); with
    the default users file, the credentials are generated on first use. links: other routers
    this one connects to (one router per machine, linked: docs/deployment.md); not with secure.
    health_file: touched every second while it listens (container healthchecks, shell/health.py).
    """
    if secure and links:
        raise SystemExit("router: --link is not supported with --secure (docs/deployment.md)")
    ep = zenoh_config.check_endpoint(listen) if listen else zenoh_config.endpoint(port)
    if secure and users_file is None:
        zenoh_security.ensure_secrets()  # first use: this installation's own random passwords
    security = zenoh_security.router_security(users_file, acl_file) if secure else {}
    cfg = zenoh_config.build("router", [ep], links, lowlatency=lowlatency, lease_ms=lease_ms, **security)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with zenoh_config.session(cfg):
            tune_process("router")  # on the hot path for its clients (docs/performance.md)
            if secure:
                print(f"router: usrpwd from {security['usrpwd']['dictionary_file']}, access control on")
            linked = f", linked to {', '.join(links)}" if links else ""
            print(f"router listening on {ep}{linked}", flush=True)
            health = HealthFile(health_file, lambda: True).start() if health_file else None
            try:
                stop.wait()
            finally:
                if health is not None:
                    health.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m upaa.services.shell.router", description=__doc__)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--lowlatency", action="store_true")
    parser.add_argument("--lease-ms", type=int, default=None)
    args = parser.parse_args(argv)
    return main(args.port, lowlatency=args.lowlatency, lease_ms=args.lease_ms)


if __name__ == "__main__":
    sys.exit(_cli())
