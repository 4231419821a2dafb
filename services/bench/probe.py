"""The transport floor: a ping and an echo process over the project's own Zenoh sessions.

Both ends open their session exactly as a service does (upaa.services.shell.node.Node: a peer that meets the
other through the router and then talks to it directly) and publish with the services' QoS. The
ping side paces ~200 B payloads on absolute 2 ms deadlines; each payload carries the sender's
CLOCK_MONOTONIC (shared by every process on the machine), so one-way times are exact.

    python -m upaa.services.bench.probe echo --connect tcp/127.0.0.1:PORT [--lowlatency]
    python -m upaa.services.bench.probe ping --connect tcp/127.0.0.1:PORT --n 5000 --out FILE.json
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time

import numpy as np
import zenoh

from upaa.common.config import load_config
from upaa.services.shell.node import Node
from upaa.services.shell.realtime import Deadline, tune_process

PING_KEY, PONG_KEY = "upaa/bench/ping", "upaa/bench/pong"
PAYLOAD_B = 200  # about the size of a state(k) message
_HEAD = struct.Struct("<qqqq")  # seq, t_sent, t_echo_arrival, t_echo_sent [ns]
WARMUP = 250  # pings answered before measuring (0.5 s)


def _session(args: argparse.Namespace, name: str, service: str) -> Node:
    node = Node(name, load_config(), args.connect, "realtime", lowlatency=args.lowlatency)
    tune_process(service)  # the hot path's priority, as the services have it
    return node


def _publisher(node: Node, key: str):
    """The services' realtime QoS (Node.publisher): DROP, REAL_TIME priority, express."""
    return node.session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True
    )


def _wait_direct(node: Node, pub, timeout_s: float = 15.0) -> bool:
    """Until the other peer is connected directly (not through the router) and matched."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not node.stop.is_set():
        if list(node.session.info.peers_zid()) and pub.matching_status.matching:
            return True
        time.sleep(0.01)
    return False


def echo(args: argparse.Namespace) -> int:
    node = _session(args, "bench-echo", "controller")
    node.install_signal_handlers()
    pong = _publisher(node, PONG_KEY)
    clock, pad = time.monotonic_ns, bytes(PAYLOAD_B - _HEAD.size)

    def on_ping(sample: zenoh.Sample) -> None:
        t_arr = clock()
        seq, t_sent, _, _ = _HEAD.unpack_from(sample.payload.to_bytes())
        pong.put(_HEAD.pack(seq, t_sent, t_arr, clock()) + pad)

    sub = node.session.declare_subscriber(PING_KEY, on_ping)
    print("echo ready", flush=True)
    try:
        while not node.stop.wait(0.2):
            pass
    finally:
        sub.undeclare()
        pong.undeclare()
        node.close()
    return 0


def ping(args: argparse.Namespace) -> int:
    node = _session(args, "bench-ping", "robot")
    node.install_signal_handlers()
    total = args.n + WARMUP
    rec = np.zeros((total, 4), dtype=np.int64)  # t_sent, t_echo_arrival, t_echo_sent, t_back
    got = np.zeros(total, dtype=bool)
    clock, pad = time.monotonic_ns, bytes(PAYLOAD_B - _HEAD.size)
    answered = threading.Event()

    def on_pong(sample: zenoh.Sample) -> None:
        t_back = clock()
        seq, t_sent, t_arr, t_echo = _HEAD.unpack_from(sample.payload.to_bytes())
        if 0 <= seq < total:
            rec[seq] = (t_sent, t_arr, t_echo, t_back)
            got[seq] = True
        answered.set()

    sub = node.session.declare_subscriber(PONG_KEY, on_pong)
    pub = _publisher(node, PING_KEY)
    result: dict = {"lowlatency": bool(args.lowlatency), "payload_b": PAYLOAD_B, "rate_hz": 500.0}
    try:
        result["direct_peer_link"] = _wait_direct(node, pub)
        for _ in range(500):  # until the echo answers (its subscriber may still be declaring)
            pub.put(_HEAD.pack(-1, clock(), 0, 0) + pad)
            if answered.wait(0.01):
                break
        deadline = Deadline(0.002)
        for seq in range(total):
            deadline.wait()
            pub.put(_HEAD.pack(seq, clock(), 0, 0) + pad)
        time.sleep(0.2)
        ok = got.copy()
        ok[:WARMUP] = False
        r = rec[ok]
        result.update(
            sent=int(args.n), received=int(ok.sum()), pacing=deadline.metrics(),
            one_hop_ns=np.concatenate((r[:, 1] - r[:, 0], r[:, 3] - r[:, 2])).tolist(),
            round_trip_ns=(r[:, 3] - r[:, 0]).tolist(),
        )  # fmt: skip
    finally:
        sub.undeclare()
        pub.undeclare()
        node.close()
    with open(args.out, "w") as f:
        json.dump(result, f)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m upaa.services.bench.probe", description=__doc__)
    parser.add_argument("role", choices=["ping", "echo"])
    parser.add_argument("--connect", required=True)
    parser.add_argument("--lowlatency", action="store_true")
    parser.add_argument("--n", type=int, default=5000)
    parser.add_argument("--out", default="")
    args = parser.parse_args(argv)
    return ping(args) if args.role == "ping" else echo(args)


if __name__ == "__main__":
    sys.exit(main())
