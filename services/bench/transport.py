"""`upaa bench transport`: the floor, one hop and a ping-pong between two of the services' sessions."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from upaa.services.bench.stats import percentiles_us, row


def settings(args: argparse.Namespace) -> list[bool]:
    return {"both": [False, True], "off": [False], "on": [True]}[args.lowlatency]


def tag(lowlatency: bool) -> str:
    return "lowlatency on" if lowlatency else "lowlatency off"


def transport_probe(lowlatency: bool, pings: int) -> dict[str, Any]:
    """Router + echo + ping processes with the project's sessions; one-hop and round-trip statistics."""
    from upaa.services.runs.children import spawn, wait_for_line
    from upaa.services.shell import zenoh_config

    extra = ["--lowlatency"] if lowlatency else []
    with tempfile.TemporaryDirectory(prefix="upaa-bench-") as tmp:
        workdir, port = Path(tmp), zenoh_config.free_port()
        ep = zenoh_config.endpoint(port)
        children = []
        try:
            children.append(spawn("router", ["run", "router", "--port", str(port), *extra], workdir))
            wait_for_line(children[0], "router listening", 30.0)
            children.append(
                spawn("echo", ["echo", "--connect", ep, *extra], workdir, module="upaa.services.bench.probe")
            )
            wait_for_line(children[1], "echo ready", 30.0)
            out = workdir / "ping.json"
            cmd = [
                sys.executable,
                "-m",
                "upaa.services.bench.probe",
                "ping",
                "--connect",
                ep,
                "--n",
                str(pings),
                "--out",
                str(out),
                *extra,
            ]
            subprocess.run(cmd, check=True, timeout=60 + pings * 0.004, stdin=subprocess.DEVNULL)
            raw = json.loads(out.read_text())
        finally:
            for child in reversed(children):
                child.stop()
    return {
        "lowlatency": lowlatency,
        "direct_peer_link": raw["direct_peer_link"],
        "sent": raw["sent"],
        "received": raw["received"],
        "one_hop": percentiles_us(raw["one_hop_ns"]),
        "round_trip": percentiles_us(raw["round_trip_ns"]),
        "ping_pacing": raw["pacing"],
    }


def transport_rows(t: dict[str, Any], prefix: str = "") -> list[dict]:
    name, rows = tag(t["lowlatency"]), []
    ref = "reference (the floor)"
    for key, label in (("one_hop", "one hop"), ("round_trip", "ping-pong (two hops)")):
        s = t[key]
        for q in ("p50", "p99", "p99.9", "max"):
            rows.append(
                row(f"{prefix}transport {label} {q} ({name})", s.get(f"{q}_us", float("nan")), ref, unit="us")
            )
    lost = t["sent"] - t["received"]
    rows.append(row(f"{prefix}transport pings lost ({name})", float(lost), "0", lost == 0))
    rows.append(
        row(
            f"{prefix}transport direct peer-to-peer link ({name})",
            str(t["direct_peer_link"]),
            "True (router only for discovery)",
            bool(t["direct_peer_link"]),
        )
    )
    return rows


def run(args: argparse.Namespace) -> dict[str, Any]:
    probes = [transport_probe(ll, args.pings) for ll in settings(args)]
    rows = [r for t in probes for r in transport_rows(t)]
    return {
        "rows": rows,
        "details": {"probes": probes, "pings": args.pings, "payload_b": 200, "rate_hz": 500},
    }
