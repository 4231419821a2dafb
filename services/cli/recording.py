"""`upaa record`, `upaa replay` and `upaa plot`: a running system's keys to MCAP, and back."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from typing import Any

from upaa.common.wire.keys import Keys
from upaa.services.cli.auth import add_auth_args, credentials_from
from upaa.services.cli.options import ROUTER_HELP, add_router_args, default_router
from upaa.services.recording.mcap_file import RecordingError
from upaa.services.recording.plot import plot
from upaa.services.recording.recorder import RecordProgress, record
from upaa.services.recording.replay import parse_rate, replay


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _warn_to_stderr(command: str) -> None:
    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        print(f"upaa {command}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def _zenoh_errors(command: str, endpoint: str, run: Callable[[], int]) -> int:
    import zenoh

    try:
        return run()
    except zenoh.ZError as exc:
        from upaa.services.shell.zenoh_config import join_error

        print(f"upaa {command}: {join_error(endpoint, exc)}", file=sys.stderr)
        return 1
    except (RecordingError, OSError) as exc:
        print(f"upaa {command}: {exc}", file=sys.stderr)
        return 1


def cmd_record(args: argparse.Namespace) -> int:
    stop = _stop_on_signals()

    def started() -> None:
        key = Keys(args.robot).all
        print(f"upaa record: recording {key} from {args.router} to {args.out}", file=sys.stderr, flush=True)

    def run() -> int:
        from upaa.services.shell.realtime import tune_process

        tune_process("recorder")  # SCHED_FIFO 10 where permitted: keeps up beside the services
        progress, auth = RecordProgress(), credentials_from(args, "observer")
        stats = record(args.out, args.router, args.robot, args.duration, stop, started, progress, auth)
        progress.done()
        print(json.dumps({"path": stats.path, "messages": stats.messages, "channels": stats.channels,
                          "undecodable": stats.undecodable, "config_hash": stats.config_hash}))  # fmt: skip
        return 0

    return _zenoh_errors("record", args.router, run)


def cmd_replay(args: argparse.Namespace) -> int:
    _warn_to_stderr("replay")
    stop = _stop_on_signals()

    def run() -> int:
        stats = replay(args.recording, args.router, args.rate, stop=stop)
        print(json.dumps(stats.__dict__))
        return 0

    return _zenoh_errors("replay", args.router, run)


def cmd_plot(args: argparse.Namespace) -> int:
    _warn_to_stderr("plot")
    try:
        print(plot(args.recording, args.out, args.axis))
    except (RecordingError, OSError) as exc:
        print(f"upaa plot: {exc}", file=sys.stderr)
        return 1
    return 0


def add_parsers(sub: Any) -> None:
    """`upaa record`, `upaa replay` and `upaa plot` (sub: the CLI's subparsers)."""
    p = sub.add_parser("record", help="record every upaa/<robot>/** key of a running system to MCAP")
    add_auth_args(p, "observer")
    p.add_argument("out", metavar="OUT.mcap")
    add_router_args(p)
    p.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    p.set_defaults(handler=cmd_record)

    p = sub.add_parser("replay", help="republish a recording on Zenoh (into a router with no live system)")
    p.add_argument("recording", metavar="IN.mcap")
    p.add_argument("--router", default=default_router(), help=ROUTER_HELP)
    p.add_argument("--rate", type=parse_rate, default=1.0, metavar="1.0|N|max",
                   help="1.0: the recorded timing; N: N times faster; max: as fast as possible")  # fmt: skip
    p.set_defaults(handler=cmd_replay)

    p = sub.add_parser("plot", help="the paper's Fig. 3 panels from a recording")
    p.add_argument("recording", metavar="RECORDING.mcap")
    p.add_argument("--out", metavar="DIR", help="output folder (default: next to the recording)")
    p.add_argument("--axis", type=int, choices=[0, 1, 2], help="push axis (default: where x_d moved most)")
    p.set_defaults(handler=cmd_plot)
