"""`upaa sim`, `upaa up` and `upaa run`: a scenario in one process, distributed, or one process of it."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import Any

from upaa.common.config import CONTROLLER_PRESETS, load_config
from upaa.common.wire.keys import SERVICES
from upaa.services.cli.auth import add_auth_args, credentials_from
from upaa.services.cli.options import (
    ENVS,
    ROUTER_ENV,
    ROUTER_HELP,
    SCENARIOS,
    add_config_args,
    add_fault_args,
    add_param_at_args,
    config_from,
    default_router,
    listed_faults,
    scenario_sets,
)
from upaa.services.shell.health import HEALTH_ENV


def cmd_sim(args: argparse.Namespace) -> int:
    from upaa.services.robot.sim.viewer import Looker
    from upaa.services.runs.inprocess import run_inprocess
    from upaa.services.runs.plotting import fig3
    from upaa.services.runs.progress import ProgressLine
    from upaa.services.runs.series import save_npz
    from upaa.services.runs.summary import write_summary

    if listed_faults(args):
        return 0
    cfg = config_from(args, scenario_sets(args))
    progress = ProgressLine(f"sim {cfg.controller.kind}/{cfg.scenario.name}") if not args.quiet else None
    looker = Looker(cfg, args.view, args.frames) if args.view or args.frames else None  # before MuJoCo loads
    try:
        result = run_inprocess(cfg, progress, on_tick=looker, record_digests=args.digests)
    finally:
        if looker:
            looker.close()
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


def cmd_up(args: argparse.Namespace) -> int:
    from upaa.services.runs.distributed import UpError, run_distributed
    from upaa.services.runs.progress import ProgressLine
    from upaa.services.runs.summary import write_summary

    if listed_faults(args):
        return 0
    cfg = config_from(args, scenario_sets(args))
    if cfg.scenario.params_at and args.mode != "lockstep":
        print("upaa up: --param-at needs --mode lockstep (realtime ticks differ between services; "
              "use `upaa param set`)", file=sys.stderr)  # fmt: skip
        return 2
    progress = ProgressLine(f"up {cfg.controller.kind}/{cfg.scenario.name} ({args.mode})")

    def on_veto(entry: dict[str, Any]) -> None:
        progress.done()
        print(f"upaa up: {veto_line(entry)}", file=sys.stderr, flush=True)

    try:
        announce = lambda system: print(f"upaa up: router on {system.endpoint}", file=sys.stderr)  # noqa: E731
        result = run_distributed(cfg, args.mode, progress, lowlatency=args.lowlatency, port=args.port,
                                 on_start=announce, secure=args.secure, router=args.router,
                                 exit_on_veto=args.exit_on_veto, on_veto=on_veto)  # fmt: skip
    except UpError as exc:
        progress.done()
        print(f"upaa up: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # before the first telemetry: nothing to summarize
        progress.done()
        print("upaa up: interrupted", file=sys.stderr)
        return 130
    progress.done()
    if args.summary:
        write_summary(args.summary, result.summary)
    print(json.dumps(result.summary, indent=2))
    return 0


def veto_line(entry: dict[str, Any]) -> str:
    """What `upaa up` says when a veto latches (what to do next) and when a reset clears it."""
    if entry["reset_tick"] is None:
        return (f"veto {entry['reason']} latched at supervisor tick {entry['tick']}: "
                "`upaa reset` to resume, Ctrl-C to end")  # fmt: skip
    return f"reset at supervisor tick {entry['reset_tick']} cleared veto {entry['reason']}: the push goes on"


def cmd_run(args: argparse.Namespace) -> int:
    """One process of the system: a service, or the embedded router."""
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {args.service} %(levelname)s %(message)s")
    if args.service == "router":
        from upaa.services.shell.router import main as router_main

        return router_main(args.port, lowlatency=args.lowlatency, listen=args.listen, secure=args.secure,
                           users_file=args.users_file, acl_file=args.acl, links=tuple(args.link),
                           health_file=args.health_file)  # fmt: skip
    from importlib import import_module

    import zenoh

    from upaa.services.shell import zenoh_config
    from upaa.services.shell.node import Node

    if args.as_ur:
        if args.service != "robot":
            print("upaa run: --as-ur is for the robot stand-in only", file=sys.stderr)
            return 2
        from upaa.services.robot.ur_standin import main as as_ur_main

        return as_ur_main(config_from(args))
    try:
        if args.service == "robot-ur":  # the robot service on a real UR10e: robot.env = "ur", always
            from upaa.services.robot.service import main_ur

            cfg = load_config(args.config, [*args.sets, 'robot.env="ur"'])
            auth = credentials_from(args, "robot", cfg.robot.id)
            return main_ur(cfg, args.connect, args.mode, lowlatency=args.lowlatency, auth=auth)
        cfg = config_from(args)
        auth = credentials_from(args, args.service, cfg.robot.id)
        node = Node(args.service, cfg, args.connect, args.mode, lowlatency=args.lowlatency, auth=auth)
        node.health_file = args.health_file
    except zenoh.ZError as exc:
        print(f"upaa run {args.service}: {zenoh_config.join_error(args.connect, exc)}", file=sys.stderr)
        return 1
    return import_module(f"upaa.services.{args.service}.service").run(node)


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("sim", help="run one scenario in process")
    p.add_argument("--controller", choices=sorted(CONTROLLER_PRESETS), default="upaa")
    p.add_argument("--scenario", choices=SCENARIOS, default="pushing")
    p.add_argument("--env", choices=ENVS, help="robot.env (default from config)")
    p.add_argument("--summary", metavar="FILE.json", help="write the summary JSON here")
    p.add_argument("--series", metavar="FILE.npz", help="write every logged signal here")
    p.add_argument("--plot", metavar="FILE.png", help="draw the paper's Fig. 3 panels for this run")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--digests",
        action="store_true",
        help="hash every tick's telemetry into the summary (telemetry_sha256; 10-20 %% slower)",
    )
    p.add_argument("--view", action="store_true", help="watch in MuJoCo's passive viewer (needs a display)")
    p.add_argument("--frames", metavar="DIR", help="render PNG frames offscreen every 50 ms of sim time")
    add_config_args(p)
    add_fault_args(p)
    add_param_at_args(p)
    p.set_defaults(handler=cmd_sim)

    p = sub.add_parser("run", help="run one process of the system")
    p.add_argument("service", choices=[*SERVICES, "robot-ur", "router"])
    p.add_argument("--connect", default=default_router(), help=ROUTER_HELP)
    p.add_argument("--port", type=int, default=7447, help="router: the port to listen on (127.0.0.1)")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh's low-latency transport")
    p.add_argument("--as-ur", action="store_true",
                   help="robot: the stand-in as a bare simulated UR on 127.0.0.1 (RTDE 30004, dashboard "
                        "29999, script port 30003), no Zenoh; for `upaa run robot-ur`")  # fmt: skip
    p.add_argument("--listen", default=os.environ.get(ROUTER_ENV),
                   help=f"router: listen endpoint instead of --port (default ${ROUTER_ENV}; docker: "
                        "tcp/router:7447)")  # fmt: skip
    p.add_argument("--users-file", help="router: user:password lines (default <secrets>/users.txt)")
    p.add_argument("--acl", help="router: access control (default: the one upaa ships)")
    p.add_argument("--link", action="append", default=[], metavar="ENDPOINT",
                   help="router: connect to this other router too (one per machine; repeatable)")  # fmt: skip
    p.add_argument(
        "--health-file",
        default=os.environ.get(HEALTH_ENV),
        metavar="PATH",
        help=f"touch PATH every second while joined (${HEALTH_ENV}; container healthchecks)",
    )
    add_auth_args(p, "the service name")
    add_config_args(p)
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("up", help="run the scenario distributed: a local router plus the four services")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--controller", choices=sorted(CONTROLLER_PRESETS))
    p.add_argument("--scenario", choices=SCENARIOS)
    p.add_argument("--env", choices=ENVS, help="robot.env (default from config)")
    p.add_argument("--summary", metavar="FILE.json", help="write the summary JSON here")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh's low-latency transport")
    p.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1 (0: a free one)")
    p.add_argument(
        "--router",
        metavar="ENDPOINT",
        help="join this running router instead of starting one (several robots on one network)",
    )
    p.add_argument("--secure", action="store_true",
                   help="usrpwd + access control on the router; every service a client of it")  # fmt: skip
    p.add_argument("--exit-on-veto", action="store_true",
                   help="end at the first veto (scripts); by default it waits for `upaa reset`")  # fmt: skip
    add_config_args(p)
    add_fault_args(p)
    add_param_at_args(p)
    p.set_defaults(handler=cmd_up)
