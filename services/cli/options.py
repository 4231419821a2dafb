"""Options several commands share: the configuration (--config, --set) and the router to join."""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence

from upaa.common import faults, params
from upaa.common.config import Config, load_config, with_faults

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
# The router's address from the environment, for the processes of one system and the tools (docker
# compose sets it: tcp/router:7447 on its network, tcp/127.0.0.1:PORT on the host's). Unset: DEFAULT_ROUTER.
ROUTER_ENV = "UPAA_ROUTER"
ENVS = ("mujoco", "pointmass")  # robot.env values a run can simulate
SCENARIOS = ("pushing", "hrc")


def default_router() -> str:
    """The router endpoint a process joins (or the router listens on) by default: $UPAA_ROUTER, else
    DEFAULT_ROUTER."""
    return os.environ.get(ROUTER_ENV) or DEFAULT_ROUTER


ROUTER_HELP = f"router endpoint (${ROUTER_ENV}, else {DEFAULT_ROUTER})"


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file merged over the defaults (deploy/config/upaa.toml is the "
                                    "annotated copy of them)")  # fmt: skip
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a dotted key, e.g. --set scenario.box_mass=3 (repeatable)")  # fmt: skip


def config_from(args: argparse.Namespace, extra: Sequence[str] = ()) -> Config:
    """The defaults, --config, the environment, --controller, then extra and --set, in that order;
    --fault appends to scenario.faults."""
    cfg = load_config(args.config, [*extra, *args.sets], controller=getattr(args, "controller", None))
    cfg = with_faults(cfg, getattr(args, "faults", ()), getattr(args, "params_at", ()))
    for spec in cfg.scenario.params_at:  # whether each key may change live, and its value, as --set checks
        tick, key, text = params.parse_param_at(spec)
        params.validate(cfg, key, text)
    return cfg


def add_fault_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="NAME@START[+DURATION]",
                   help="inject a fault at START s of tick time, until START+DURATION (repeatable); "
                        "--fault list prints them (docs/faults.md)")  # fmt: skip


def add_param_at_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param-at", dest="params_at", action="append", default=[], metavar="TICK:KEY=VALUE",
                   help="change a live parameter at tick TICK, ramped over live.ramp_s (repeatable; "
                        "docs/operating.md)")  # fmt: skip


def listed_faults(args: argparse.Namespace) -> bool:
    """--fault list: print the catalogue; True when it was asked for (the command then exits 0)."""
    if "list" not in args.faults:
        return False
    print(faults.table())
    return True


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
    p.add_argument("--router", default=default_router(), help=ROUTER_HELP)
    p.add_argument("--robot", default="r0",
                   help="robot id (namespace upaa/<robot>/...); kill, reset, status take 'all'")  # fmt: skip
