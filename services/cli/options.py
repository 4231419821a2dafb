"""Options several commands share: the configuration (--config, --set) and the router to join."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from upaa.common.config import Config, load_config

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
ENVS = ("mujoco", "pointmass")  # robot.env values a run can simulate
SCENARIOS = ("pushing", "hrc")


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file merged over the defaults (deploy/config/upaa.toml is the "
                                    "annotated copy of them)")  # fmt: skip
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a dotted key, e.g. --set scenario.box_mass=3 (repeatable)")  # fmt: skip


def config_from(args: argparse.Namespace, extra: Sequence[str] = ()) -> Config:
    """The defaults, --config, the environment, --controller, then extra and --set, in that order."""
    return load_config(args.config, [*extra, *args.sets], controller=getattr(args, "controller", None))


def scenario_sets(args: argparse.Namespace) -> list[str]:
    """--scenario and --env as --set items."""
    sets = []
    if getattr(args, "scenario", None):
        sets.append(f'scenario.name="{args.scenario}"')
    if getattr(args, "env", None):
        sets.append(f'robot.env="{args.env}"')
    return sets


def add_router_args(p: argparse.ArgumentParser) -> None:
    """--router and --robot: which running system a tool talks to."""
    p.add_argument("--router", default=DEFAULT_ROUTER, help="router endpoint")
    p.add_argument("--robot", default="r0", help="robot id (namespace upaa/<robot>/...)")
