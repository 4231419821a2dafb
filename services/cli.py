"""The `upaa` command line: a thin layer that parses arguments and calls the cores and shells."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from common.config import CONTROLLER_PRESETS, ConfigError, load_config
from services.cli_auth import add_auth_args, credentials_from

Handler = Callable[[argparse.Namespace], int]
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
TOOLS = {
    "kill": "latch a veto (the kill switch)",
    "reset": "clear a latched veto",
    "status": "liveliness and status of every service",
    "topics": "keys seen, with rates",
    "echo": "print decoded messages as JSON lines",
    "hz": "measure a key's rate",
}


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
    from services.robot.viewer import Looker
    from services.sim import run_inprocess

    cfg = config_from(args, scenario_sets(args))
    progress = ProgressLine(f"sim {cfg.controller.kind}/{cfg.scenario.name}") if not args.quiet else None
    looker = Looker(cfg, args.view, args.frames) if args.view or args.frames else None  # before MuJoCo loads
    try:
        result = run_inprocess(cfg, progress, on_tick=looker)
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


SERVICES = ("robot", "controller", "supervisor", "estimator")


def cmd_run(args: argparse.Namespace) -> int:
    """One process of the system: a service, or the embedded router."""
    import logging

    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {args.service} %(levelname)s %(message)s")
    if args.service == "router":
        from services.router import main as router_main

        return router_main(args.port, lowlatency=args.lowlatency, listen=args.listen, secure=args.secure,
                           users_file=args.users_file, acl_file=args.acl)  # fmt: skip
    from importlib import import_module

    import zenoh

    from common import zenoh_config
    from services.node import Node

    try:
        if args.service == "robot-ur":  # the robot service on a real UR10e: robot.env = "ur", always
            from services.robot.service import main_ur

            cfg = load_config(args.config, [*args.sets, 'robot.env="ur"'])
            auth = credentials_from(args, "robot")
            return main_ur(cfg, args.connect, args.mode, lowlatency=args.lowlatency, auth=auth)
        cfg = config_from(args)
        auth = credentials_from(args, args.service)
        node = Node(args.service, cfg, args.connect, args.mode, lowlatency=args.lowlatency, auth=auth)
    except zenoh.ZError as exc:
        print(f"upaa run {args.service}: {zenoh_config.join_error(args.connect, exc)}", file=sys.stderr)
        return 1
    return import_module(f"services.{args.service}.service").run(node)


def cmd_up(args: argparse.Namespace) -> int:
    from common.summary import write_summary
    from services.progress import ProgressLine
    from services.up import UpError, run_distributed

    cfg = config_from(args, scenario_sets(args))
    progress = ProgressLine(f"up {cfg.controller.kind}/{cfg.scenario.name} ({args.mode})")
    try:
        announce = lambda system: print(f"upaa up: router on {system.endpoint}", file=sys.stderr)  # noqa: E731
        result = run_distributed(cfg, args.mode, progress, lowlatency=args.lowlatency, port=args.port,
                                 on_start=announce, secure=args.secure)  # fmt: skip
    except UpError as exc:
        progress.done()
        print(f"upaa up: {exc}", file=sys.stderr)
        return 1
    progress.done()
    if args.summary:
        write_summary(args.summary, result.summary)
    print(json.dumps(result.summary, indent=2))
    return 0


def status_table(rows) -> str:
    cols = ("service", "alive", "lifecycle", "ticks", "rejected", "deadline_misses", "last_error")
    lines = [" ".join(f"{c:<12}" for c in cols)]
    for r in rows:
        st = r.status or {}
        cells = [
            r.service,
            str(r.alive),
            *(str(st.get(c, "-")) for c in cols[2:6]),
            st.get("last_error", r.error or ""),
        ]
        lines.append(" ".join(f"{c:<12}" for c in cells))
    return "\n".join(lines)


def cmd_tool(args: argparse.Namespace) -> int:
    """kill, reset, status, topics, echo and hz against a running system."""
    import zenoh

    from services import tools

    try:
        return run_tool(tools, args)
    except zenoh.ZError as exc:
        from common.zenoh_config import join_error

        print(f"upaa {args.command}: {join_error(args.router, exc)}", file=sys.stderr)
        return 1


def run_tool(tools, args: argparse.Namespace) -> int:
    ep, rid = args.router, args.robot
    auth = credentials_from(args, "operator" if args.command in ("kill", "reset") else "observer")
    if args.command == "kill":
        print(json.dumps(tools.kill(ep, rid, reason=args.reason, auth=auth)._asdict()))
    elif args.command == "reset":
        print(json.dumps(tools.reset(ep, rid, auth=auth)._asdict()))
    elif args.command == "status":
        rows = tools.status(ep, rid, auth=auth)
        print(status_table(rows))
        if args.service == "router":  # the router accepted this session (and these credentials)
            return 0
        if args.service:
            return 0 if any(r.service == args.service and r.alive for r in rows) else 1
    elif args.command == "topics":
        for row in tools.topics(ep, rid, args.duration, auth=auth):
            print(f"{row.key:<48} {row.count:>8} {row.rate_hz:>9.1f} Hz")
    elif args.command == "echo":
        for line in tools.echo_lines(ep, rid, args.key, count=args.count, auth=auth):
            print(line, flush=True)
    elif args.command == "hz":
        r = tools.hz(ep, rid, args.key, args.duration, auth=auth)
        ms = [f"{v * 1e3:.3f}" for v in (r.mean_period_s, r.min_period_s, r.max_period_s)]
        periods = f"mean {ms[0]}, min {ms[1]}, max {ms[2]}"
        print(f"{r.key}: {r.rate_hz:.1f} Hz over {r.count} messages (period {periods} ms)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from services.bench.runner import run_benchmarks

    return run_benchmarks(args.which, Path(args.out), args)


def cmd_experiment(args: argparse.Namespace) -> int:
    from services.experiments import run_experiment

    return run_experiment(args)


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
    p.add_argument("--view", action="store_true", help="watch in MuJoCo's passive viewer (needs a display)")
    p.add_argument("--frames", metavar="DIR", help="render PNG frames offscreen every 50 ms of sim time")
    add_config_args(p)
    p.set_defaults(handler=cmd_sim)

    p = sub.add_parser("run", help="run one process of the system")
    p.add_argument("service", choices=[*SERVICES, "robot-ur", "router"])
    p.add_argument("--connect", default=DEFAULT_ROUTER, help="router endpoint (tcp/127.0.0.1:PORT)")
    p.add_argument("--port", type=int, default=7447, help="router: the port to listen on (127.0.0.1)")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh's low-latency transport")
    p.add_argument("--listen", help="router: listen endpoint instead of --port (docker: tcp/router:7447)")
    p.add_argument("--users-file", help="router: user:password lines (deploy/secrets/users.txt)")
    p.add_argument("--acl", help="router: access control (deploy/config/zenoh-acl.json5)")
    add_auth_args(p, "the service name")
    add_config_args(p)
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("up", help="run the scenario distributed: a local router plus the four services")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--controller", choices=sorted(CONTROLLER_PRESETS))
    p.add_argument("--scenario", choices=["pushing", "hrc"])
    p.add_argument("--env", choices=["mujoco", "pointmass"], help="robot.env (default from config)")
    p.add_argument("--summary", metavar="FILE.json", help="write the summary JSON here")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh's low-latency transport")
    p.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1 (0: a free one)")
    p.add_argument("--secure", action="store_true",
                   help="usrpwd + access control on the router; every service a client of it")  # fmt: skip
    add_config_args(p)
    p.set_defaults(handler=cmd_up)

    for name, text in TOOLS.items():
        p = sub.add_parser(name, help=text)
        p.add_argument("--router", default=DEFAULT_ROUTER, help="router endpoint")
        p.add_argument("--robot", default="r0", help="robot id (namespace upaa/<robot>/...)")
        if name == "kill":
            p.add_argument("--reason", default="operator")
        if name == "status":
            p.add_argument("--service", help="exit 1 unless this service (or router) is alive (healthchecks)")
        if name in ("echo", "hz"):
            p.add_argument("key", help="e.g. robot/state or upaa/r0/robot/state")
        if name == "echo":
            p.add_argument("--count", type=int, help="stop after this many messages")
        if name in ("topics", "hz"):
            p.add_argument("--duration", type=float, default=2.0 if name == "topics" else 5.0)
        add_auth_args(p, "operator" if name in ("kill", "reset") else "observer")
        p.set_defaults(handler=cmd_tool)

    from services.recording.cli import add_parsers as add_recording_parsers

    add_recording_parsers(sub)  # record, replay, plot

    p = sub.add_parser("bench", help="benchmarks: JSON and a markdown table per sub-benchmark")
    from services.bench.runner import add_arguments as add_bench_arguments  # light: imports lazily

    add_bench_arguments(p)  # which (transport loop lockstep core sim host; default all), --out, ...
    add_config_args(p)
    p.set_defaults(handler=cmd_bench)

    p = sub.add_parser("experiment", help="reproduce the paper's experiments: runs, tables, figures")
    p.add_argument("name", choices=["pushing", "hrc", "sweep"])
    p.add_argument("--out", help="output folder (default out/experiments/NAME)")
    p.add_argument("--env", choices=["mujoco", "pointmass"], help="robot.env (default from config)")
    p.add_argument("--distributed", action="store_true", help="run over Zenoh (services.up)")
    p.add_argument("--resume", action="store_true", help="skip runs already finished in --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--masses", default="1,3,5", help="sweep: box masses [kg]")
    p.add_argument("--frictions", default="0.2,0.4,0.6", help="sweep: box frictions mu")
    p.add_argument("--laws", default="headroom,literal", help="sweep: controller.p_plus_law values")
    p.add_argument("--bisect-steps", type=int, default=7, help="hrc: bisection steps on human_peak_n")
    add_config_args(p)
    p.set_defaults(handler=cmd_experiment)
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
