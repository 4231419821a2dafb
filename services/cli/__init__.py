"""The `upaa` command line, all in this package: it parses arguments and calls the runners and shells."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from upaa.common.config import ConfigError
from upaa.services.cli import auth, live, recording, runs, studies, view

Handler = Callable[[argparse.Namespace], int]
DESCRIPTION = "upaa: unified power and admittance adaptation for a UR10e, as real-time services over Zenoh."


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="upaa", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    runs.add_parsers(sub)  # sim, run, up
    live.add_parsers(sub)  # kill, reset, status, topics, echo, hz
    recording.add_parsers(sub)  # record, replay, plot
    studies.add_parsers(sub)  # bench, experiment
    view.add_parsers(sub)  # view
    auth.add_parsers(sub)  # secrets
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except ConfigError as exc:
        print(f"upaa: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("upaa: interrupted", file=sys.stderr)
        return 130
