"""`upaa kill|reset|tare|param|status|topics|echo|hz`: the tools against a running system."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from upaa.services.cli.auth import add_auth_args, credentials_from
from upaa.services.cli.options import add_router_args

TOOLS = {
    "kill": "latch a veto (the kill switch)",
    "reset": "clear a latched veto",
    "tare": "re-tare the F/T sensor (not while RUNNING; during a HOLD or a veto, or before the run)",
    "param": "list, get or set the live parameters (set ramps gains over --ramp-s)",
    "status": "liveliness and status of every service",
    "topics": "keys seen, with rates",
    "echo": "print decoded messages as JSON lines",
    "hz": "measure a key's rate",
}
OPERATOR_TOOLS = ("kill", "reset", "tare")  # the operator's identity in secure mode; the rest observe
FLEET_TOOLS = ("kill", "reset", "status")  # these take --robot all: every robot with a live service
ALL_ROBOTS = "all"


def status_table(rows) -> str:
    cols = ("service", "alive", "lifecycle", "ticks", "rejected", "deadline_misses", "holds", "cpu_%",
            "last_error")  # fmt: skip
    lines = [" ".join(f"{c:<12}" for c in cols)]
    for obj in status_objects(rows):
        cpu = obj["cpu_percent"]
        cells = [
            obj["service"],
            str(obj["alive"]),
            *(str("-" if obj[c] is None else obj[c]) for c in cols[2:7]),
            "-" if cpu is None else f"{cpu:.1f}",
            obj["last_error"],
        ]
        lines.append(" ".join(f"{c:<12}" for c in cells))
    return "\n".join(lines)


def status_objects(rows) -> list[dict[str, Any]]:
    """One object per service for `upaa status --json` (docs/architecture.md, the command-line contract)."""
    out = []
    for r in rows:
        st = r.status or {}
        m = st.get("metrics", {})
        pid = m.get("pid")
        out.append({
            "service": r.service, "alive": r.alive, "pid": int(pid) if pid is not None else None,
            "lifecycle": st.get("lifecycle"), "holds": int(m.get("holds", 0)) if st else None,
            "deadline_misses": st.get("deadline_misses"), "cpu_percent": m.get("cpu_percent"),
            "rss_mb": m.get("rss_mb"), "ticks": st.get("ticks"), "rejected": st.get("rejected"),
            "last_error": st.get("last_error", r.error or ""), "metrics": m,
        })  # fmt: skip
    return out


def cmd_tool(args: argparse.Namespace) -> int:
    """kill, reset, status, topics, echo and hz against a running system."""
    import zenoh

    from upaa.services.shell.zenoh_config import join_error

    try:
        return run_tool(args)
    except zenoh.ZError as exc:
        print(f"upaa {args.command}: {join_error(args.router, exc)}", file=sys.stderr)
        return 1


def run_tool(args: argparse.Namespace) -> int:
    from upaa.services.shell import client

    ep, rid = args.router, args.robot
    operator = args.command in OPERATOR_TOOLS or getattr(args, "action", "") == "set"
    auth = credentials_from(args, "operator" if operator else "observer")
    if args.command in FLEET_TOOLS:
        robot_ids = client.robots(ep, auth=auth) if args.robot == ALL_ROBOTS else [args.robot]
        if not robot_ids:
            print(f"upaa {args.command}: no robot has a live service behind {ep}", file=sys.stderr)
            return 1
        return fleet_tool(args, robot_ids, auth)
    if args.command == "tare":
        return answered(client.tare(ep, rid, auth=auth), "tare")
    elif args.command == "param":
        return run_param(args, auth)
    elif args.command == "topics":
        for row in client.topics(ep, rid, args.duration, auth=auth):
            print(f"{row.key:<48} {row.count:>8} {row.rate_hz:>9.1f} Hz")
    elif args.command == "echo":
        for line in client.echo_lines(ep, rid, args.key, count=args.count, auth=auth):
            print(line, flush=True)
    elif args.command == "hz":
        r = client.hz(ep, rid, args.key, args.duration, auth=auth)
        ms = [f"{v * 1e3:.3f}" for v in (r.mean_period_s, r.min_period_s, r.max_period_s)]
        periods = f"mean {ms[0]}, min {ms[1]}, max {ms[2]}"
        print(f"{r.key}: {r.rate_hz:.1f} Hz over {r.count} messages (period {periods} ms)")
    return 0


def fleet_tool(args: argparse.Namespace, robot_ids: list[str], auth) -> int:
    """kill, reset and status for one robot or, with --robot all, for every robot on the network."""
    from upaa.services.shell import client

    ep, code, objects, tables = args.router, 0, [], []
    for rid in robot_ids:
        if args.command == "kill":
            print(json.dumps({"robot": rid, **client.kill(ep, rid, reason=args.reason, auth=auth)._asdict()}))
        elif args.command == "reset":
            print(json.dumps({"robot": rid, **client.reset(ep, rid, auth=auth)._asdict()}))
        else:
            rows = client.status(ep, rid, auth=auth)
            objects += [{"robot": rid, **obj} for obj in status_objects(rows)]
            tables.append(f"robot {rid}\n{status_table(rows)}" if len(robot_ids) > 1 else status_table(rows))
            if args.service and args.service != "router":  # router: it accepted this session
                code = code or (0 if any(r.service == args.service and r.alive for r in rows) else 1)
    if args.command == "status":
        print(json.dumps(objects) if args.json else "\n\n".join(tables))
    return code


def run_param(args: argparse.Namespace, auth) -> int:
    from upaa.common.params import owners
    from upaa.services.shell import client

    if args.action != "list" and (args.key is None or (args.action == "set") != (args.value is not None)):
        print("upaa param: get takes KEY, set takes KEY VALUE", file=sys.stderr)
        return 2
    if args.action == "set":
        replies = client.param_set(args.router, args.robot, args.key, args.value, args.ramp_s, auth=auth)
        return answered(replies, "param set")
    if args.action == "get":
        owners(args.key)  # ConfigError: the reason this key cannot change live
    rows = [p for p in client.param_list(args.router, args.robot, auth=auth)
            if args.action == "list" or p["key"] == args.key]  # fmt: skip
    if args.json or args.action == "get":
        print(json.dumps(rows))
    else:
        print(f"{'key':<34} {'value':<28} {'range':<16} {'kind':<6} service")
        for p in rows:
            value = json.dumps(p["value"])
            print(f"{p['key']:<34} {value:<28} {json.dumps(p['range']):<16} {p['kind']:<6} {p['service']}")
    if not rows:
        print("upaa param: no service answered", file=sys.stderr)
    return 0 if rows else 1


def answered(replies: list[dict[str, Any]], what: str) -> int:
    """Print each service's reply as a JSON line: 0 if all accepted, 1 if one refused or none answered."""
    for reply in replies:
        print(json.dumps(reply))
    if not replies:
        print(
            f"upaa {what}: no service answered (none running, or this identity may not ask)", file=sys.stderr
        )
    refused = [r for r in replies if not r.get("accepted")]
    for r in refused:
        print(f"upaa {what}: {r.get('service')} refused: {r.get('reason')}", file=sys.stderr)
    return 0 if replies and not refused else 1


def add_parsers(sub: Any) -> None:
    for name, text in TOOLS.items():
        p = sub.add_parser(name, help=text)
        add_router_args(p)
        if name == "kill":
            p.add_argument("--reason", default="operator")
        if name == "status":
            p.add_argument("--service", help="exit 1 unless this service (or router) is alive (healthchecks)")
            p.add_argument("--json", action="store_true", help="one JSON object per service, in a list")
        if name == "param":
            p.add_argument("action", choices=["list", "get", "set"])
            p.add_argument("key", nargs="?", help="get, set: a dotted key, e.g. controller.beta_p")
            p.add_argument("value", nargs="?", help="set: the value, as --set takes it (a number or [list])")
            p.add_argument(
                "--ramp-s", type=float, help="set: ramp a gain over this long (default live.ramp_s)"
            )
            p.add_argument("--json", action="store_true", help="list: JSON instead of a table")
        if name in ("echo", "hz"):
            p.add_argument("key", help="e.g. robot/state or upaa/r0/robot/state")
        if name == "echo":
            p.add_argument("--count", type=int, help="stop after this many messages")
        if name in ("topics", "hz"):
            p.add_argument("--duration", type=float, default=2.0 if name == "topics" else 5.0)
        add_auth_args(p, "operator" if name in OPERATOR_TOOLS else "observer (operator for param set)")
        p.set_defaults(handler=cmd_tool)
