"""A Zenoh router in this Python process, on tcp/127.0.0.1:PORT, until SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from common import zenoh_config


def main(port: int, *, lowlatency: bool = False, lease_ms: int | None = None) -> int:
    """Run the router; print one ready line; return 0 after a signal."""
    ep = zenoh_config.endpoint(port)
    cfg = zenoh_config.build("router", [ep], lowlatency=lowlatency, lease_ms=lease_ms)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with zenoh_config.session(cfg):
            print(f"router listening on {ep}", flush=True)
            while not stop.wait(0.5):
                pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.router", description=__doc__)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--lowlatency", action="store_true")
    parser.add_argument("--lease-ms", type=int, default=None)
    args = parser.parse_args(argv)
    return main(args.port, lowlatency=args.lowlatency, lease_ms=args.lease_ms)


if __name__ == "__main__":
    sys.exit(_cli())
