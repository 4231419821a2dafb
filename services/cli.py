"""The `upaa` command line: a thin layer that parses arguments and calls the cores and shells."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from common.config import CONTROLLER_PRESETS, ConfigError, load_config

Handler = Callable[[argparse.Namespace], int]


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file (default: deploy/config/upaa.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a dotted key, e.g. --set scenario.box_mass=3 (repeatable)")  # fmt: skip


def config_from(args: argparse.Namespace, extra: Sequence[str] = ()):
    return load_config(args.config, [*extra, *args.sets], controller=getattr(args, "controller", None))


def scenario_sets(args: argparse.Namespace) -> list[str]:
    sets = []
    if getattr(args, "scenario", None):
        sets.append(f'scenario.name="{args.scenario}"')
    if getattr(args, "env", None):
        sets.append(f'robot.env="{args.env}"')
    return sets


def cmd_sim(args: argparse.Namespace) -> int:
    from common.plotting import fig3
    from common.series import save_npz
    from common.summary import write_summary
    from services.progress import ProgressLine
    from services.sim import run_inprocess

    cfg = config_from(args, scenario_sets(args))
    progress = ProgressLine(f"sim {cfg.controller.kind}/{cfg.scenario.name}") if not args.quiet else None
    result = run_inprocess(cfg, progress)
    if progress:
        progress.done()
    if args.summary:
        write_summary(args.summary, result.summary)
    if args.series:
        save_npz(args.series, result.series)
    if args.plot:
        fig3({cfg.controller.kind: result.series}, cfg.task.axis, args.plot)
    print(json.dumps(result.summary, indent=2))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from services.bench import run_benchmarks

    return run_benchmarks(args.which, Path(args.out), args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="upaa", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sim", help="run one scenario in process")
    p.add_argument("--controller", choices=sorted(CONTROLLER_PRESETS), default="upaa")
    p.add_argument("--scenario", choices=["pushing", "hrc"], default="pushing")
    p.add_argument("--env", choices=["mujoco", "pointmass"], help="robot.env (default from config)")
    p.add_argument("--summary", metavar="FILE.json", help="write the summary JSON here")
    p.add_argument("--series", metavar="FILE.npz", help="write every logged signal here")
    p.add_argument("--plot", metavar="FILE.png", help="draw the paper's Fig. 3 panels for this run")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_config_args(p)
    p.set_defaults(handler=cmd_sim)

    p = sub.add_parser("bench", help="benchmarks: JSON and a markdown table per sub-benchmark")
    p.add_argument("which", nargs="*", default=["core", "sim"], help="core sim")
    p.add_argument("--out", default="out/bench", help="output folder")
    p.add_argument("--ticks", type=int, default=20000, help="controller ticks timed by `core`")
    add_config_args(p)
    p.set_defaults(handler=cmd_bench)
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


if __name__ == "__main__":
    sys.exit(main())
