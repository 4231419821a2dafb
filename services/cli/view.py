"""`upaa view`: a running system, or a recording, in Rerun's web viewer on 127.0.0.1."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from upaa.services.cli.auth import add_auth_args, credentials_from
from upaa.services.cli.options import add_config_args, add_router_args, config_from

EXIT_NO_EXTRA = 2


def cmd_view(args: argparse.Namespace) -> int:
    try:
        from upaa.services.view.sink import require_rerun

        require_rerun()
    except ImportError as exc:
        print(f"upaa view: {exc}", file=sys.stderr)
        return EXIT_NO_EXTRA
    from upaa.services.view.feed import wait
    from upaa.services.view.viewer import View

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if not 0 <= args.rate_hz <= 500 or (args.rate_hz == 0 and not args.recording):
        print("upaa view: --rate-hz must be in (0, 500] (0 only for a recording)", file=sys.stderr)
        return 2
    if args.no_serve and not args.save:
        print("upaa view: --no-serve needs --save OUT.rrd (else nothing is shown)", file=sys.stderr)
        return 2
    cfg = config_from(args)
    with View(cfg, not args.no_serve, args.save, args.grpc_port, args.web_port, args.rate_hz) as view:
        if view.url:
            print(f"upaa view: open {view.url}", file=sys.stderr, flush=True)
        if args.recording:
            stats = view.recording(args.recording)
            if view.url:
                print(f"upaa view: {args.recording} shown; Ctrl-C to end", file=sys.stderr, flush=True)
                wait(stop, args.duration)
        else:
            stats = _live(view, args, stop)
            if stats is None:
                return 1
    print(json.dumps(stats.__dict__))
    return 0


def _live(view: Any, args: argparse.Namespace, stop: threading.Event) -> Any:
    import zenoh

    from upaa.services.shell import zenoh_config
    from upaa.services.view.feed import wait

    auth = credentials_from(args, "observer")
    cfg = zenoh_config.build("client", connect=[args.router], usrpwd=auth.usrpwd() if auth else None)
    try:
        with zenoh_config.session(cfg) as session:
            feed = view.attach(session, args.robot)
            print(f"upaa view: showing upaa/{args.robot}/** from {args.router}", file=sys.stderr, flush=True)
            wait(stop, args.duration)
            return feed.close()
    except zenoh.ZError as exc:
        print(f"upaa view: {zenoh_config.join_error(args.router, exc)}", file=sys.stderr)
        return None


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("view", help="a live view of a running system (or a recording) in Rerun (upaa[view])")
    p.add_argument("recording", nargs="?", metavar="RUN.mcap", help="show this recording instead")
    add_router_args(p)
    add_auth_args(p, "observer")
    add_config_args(p)
    rate = "samples shown per second and key (default 50; a recording: 0 shows every message)"
    p.add_argument("--rate-hz", type=float, default=50.0, help=rate)
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port on 127.0.0.1 (0: a free one)")
    p.add_argument("--grpc-port", type=int, default=9876, help="Rerun data port on 127.0.0.1 (0: a free one)")
    p.add_argument("--save", metavar="OUT.rrd", help="also write what is shown to a Rerun file")
    p.add_argument("--no-serve", action="store_true", help="serve no viewer (with --save)")
    p.add_argument("--duration", type=float, help="seconds to show (default: until Ctrl-C)")
    p.set_defaults(handler=cmd_view)
