"""Real router process + sessions built by the project's config: data, peer-to-peer, liveliness."""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from tests.integration import procs
from upaa.common.config import load_config
from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import Kill, Lifecycle, RobotState, Status
from upaa.services.shell import client as tools
from upaa.services.shell import zenoh_config
from upaa.services.shell.node import Mailbox, Node

pytestmark = pytest.mark.integration
KEYS = Keys("itest")


def _state(seq: int) -> RobotState:
    return RobotState(seq * 0.002, seq, *[np.full(6, float(seq))] * 5)


def _exchange(pub_s: zenoh.Session, sub_s: zenoh.Session, key: str, n: int = 20) -> list:
    got: queue.Queue = queue.Queue()
    sub = sub_s.declare_subscriber(key, lambda s: got.put(s))
    pub = pub_s.declare_publisher(
        key,
        encoding=zenoh.Encoding(codec.ENCODING),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    try:
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(n):
            pub.put(codec.encode(_state(i)))
        out = []
        while len(out) < n:
            try:
                out.append(got.get(timeout=3))
            except queue.Empty:
                break
        return out
    finally:
        pub.undeclare()
        sub.undeclare()


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_two_sessions_exchange_through_router(router, mode):
    cfg = zenoh_config.build(mode, connect=[router])
    with zenoh_config.session(cfg) as a, zenoh_config.session(cfg) as b:
        samples = _exchange(a, b, KEYS.state)
    assert len(samples) == 20
    assert str(samples[0].encoding) == codec.ENCODING
    decoded = [codec.decode(RobotState, s.payload, n=6) for s in samples]
    assert [d.seq for d in decoded] == list(range(20))


def test_peers_keep_talking_after_router_dies(router_proc):
    """Gossip: peers that met through the router connect directly; the router is not on the path."""
    child, ep = router_proc
    cfg = zenoh_config.build("peer", connect=[ep])
    with zenoh_config.session(cfg) as a, zenoh_config.session(cfg) as b:
        assert len(_exchange(a, b, KEYS.state)) == 20  # discovery done
        t0 = time.monotonic()
        while b.zid() not in list(a.info.peers_zid()) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert b.zid() in list(a.info.peers_zid())
        child.kill(signal.SIGSTOP)  # a frozen router: traffic through it would stall
        assert len(_exchange(a, b, KEYS.limits)) == 20
        child.kill()  # SIGKILL the router's group
        child.popen.wait(5)
        time.sleep(0.3)
        assert list(a.info.routers_zid()) == []
        assert len(_exchange(a, b, KEYS.telemetry)) == 20


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_liveliness_token_lost_on_sigkill(router, mode):
    key = KEYS.alive("robot")
    events: queue.Queue = queue.Queue()
    cfg = zenoh_config.build("peer", connect=[router])
    with zenoh_config.session(cfg) as s:
        sub = s.liveliness().declare_subscriber(
            key, lambda x: events.put((time.monotonic(), x.kind)), history=True
        )
        child = procs.start_module(
            "tests.integration.procs", "--connect", router, "--key", key, "--mode", mode
        )
        try:
            child.wait_for_line("^token ready$", timeout_s=15)
            t, kind = events.get(timeout=5)
            assert kind == zenoh.SampleKind.PUT
            assert procs.wait_for_token(s, KEYS.all_alive, timeout_s=5) < 5
            t_kill = time.monotonic()
            child.kill()  # SIGKILL
            # history=True may deliver the token's PUT twice (the history reply and the live declaration:
            # CI saw a second PUT where the DELETE was expected); a PUT is fine only from before the kill
            t, kind = events.get(timeout=15)
            while kind == zenoh.SampleKind.PUT:
                assert t < t_kill, "the token was put again after its holder was killed"
                t, kind = events.get(timeout=15)
            assert kind == zenoh.SampleKind.DELETE
            loss_ms = (t - t_kill) * 1e3
            print(f"liveliness loss detected after {loss_ms:.1f} ms ({mode} holder)", file=sys.stderr)
            assert loss_ms < 2000
        finally:
            child.stop()
            sub.undeclare()


def test_router_stops_cleanly_and_leaves_nothing():
    port = zenoh_config.free_port()
    child = procs.start_module("upaa.services.shell.router", "--port", str(port))
    try:
        child.wait_for_line(r"^router listening on tcp/127\.0\.0\.1:\d+$", timeout_s=15)
        assert child.group_alive()
    finally:
        code = child.stop(timeout_s=5)
    assert code == 0, child.output()  # SIGTERM -> session closed in finally -> exit 0
    assert not child.group_alive()
    with socket.socket() as sock:  # the port is free again
        sock.bind(("127.0.0.1", port))


def test_stop_kills_a_child_that_ignores_sigterm():
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('up', flush=True); time.sleep(60)"
    )
    child = procs.start([sys.executable, "-c", code])
    child.wait_for_line("^up$")
    assert child.stop(timeout_s=0.5) == -9
    assert not child.group_alive()


def test_tools_against_router(router):
    cfg = zenoh_config.build("peer", connect=[router])
    with zenoh_config.session(cfg) as s:
        keys = Keys("itest")
        answer = Status("robot", Lifecycle.READY, 7, 1, 0, "", "h", str(s.zid()))
        q = s.declare_queryable(
            keys.status("robot"),
            lambda query: query.reply(
                keys.status("robot"),
                codec.encode(answer),
                encoding=zenoh.Encoding(codec.ENCODING),
            ),
        )
        token = s.liveliness().declare_token(keys.alive("robot"))
        kills: queue.Queue = queue.Queue()
        ks = s.declare_subscriber(keys.kill, lambda x: kills.put(x))
        stop = threading.Event()

        def publish() -> None:
            pub = s.declare_publisher(keys.state)
            seq = 0
            while not stop.is_set():
                pub.put(codec.encode(_state(seq)))
                seq += 1
                time.sleep(0.01)
            pub.undeclare()

        thread = threading.Thread(target=publish)
        thread.start()
        try:
            rows = tools.topics(router, "itest", duration_s=1.0)
            assert [r.key for r in rows] == [keys.state] and 40 < rows[0].rate_hz < 110
            echoed = list(tools.echo(router, "itest", "robot/state", count=3, timeout_s=5))
            assert len(echoed) == 3 and all(e["s"] == "state" and e["key"] == keys.state for e in echoed)
            assert len(echoed[0]["actual_q"]) == 6
            line = next(tools.echo_lines(router, "itest", keys.state, count=1, timeout_s=5))
            assert '"s": "state"' in line
            h = tools.hz(router, "itest", "robot/state", duration_s=1.0)
            assert 40 < h.rate_hz < 110 and h.min_period_s <= h.mean_period_s <= h.max_period_s
            st = {r.service: r for r in tools.status(router, "itest")}
            assert st["robot"].alive and st["robot"].status["ticks"] == 7
            assert st["robot"].status["lifecycle"] == "READY"
            assert not st["supervisor"].alive and st["supervisor"].status is None
            t_before = time.monotonic()
            sent = tools.kill(router, "itest", reason="test")
            assert sent.matched
            got = codec.decode(Kill, kills.get(timeout=5).payload)
            assert got.reason == "test" and t_before <= got.t_monotonic <= time.monotonic()
            assert tools.reset(router, "itest").message["s"] == "reset"
        finally:
            stop.set()
            thread.join()
            ks.undeclare()
            token.undeclare()
            q.undeclare()


def test_a_service_with_no_router_gives_up_with_one_line():
    """A peer opens with nothing at its endpoint; the service must not wait out the 60 s peer timeout."""
    endpoint = zenoh_config.endpoint(zenoh_config.free_port())
    t0 = time.monotonic()
    argv = [sys.executable, "-m", "upaa", "run", "supervisor", "--connect", endpoint]
    done = subprocess.run(argv, cwd=procs.REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert f"no router at {endpoint} took this peer's link" in done.stderr.strip().splitlines()[-1]
    assert time.monotonic() - t0 < 40.0


def test_a_polled_subscription_takes_the_newest_sample_dated_at_the_previous_take(router):
    """Node.poll: nothing before a take; then only the newest of what arrived, dated at `since` (the
    older ones are never decoded); a bad newest sample is counted and files nothing."""
    cfg = load_config(overrides=[f'robot.id="{KEYS.robot_id}"'])
    reader, writer = Node("supervisor", cfg, router, "realtime"), Node("robot", cfg, router, "realtime")
    try:
        box = Mailbox()
        take = reader.poll(KEYS.state, RobotState, box, n=6)
        put = writer.publisher(KEYS.state)
        deadline = time.monotonic() + 10
        while not put.matching():
            assert time.monotonic() < deadline, "the polled subscription never matched the publisher"
            time.sleep(0.05)
        for seq in range(3):
            put(_state(seq))
        time.sleep(0.5)
        assert box.newest() is None  # the sample waits in the channel until the reader takes it
        arrival = take(12.5)
        assert arrival is not None and (arrival.msg.seq, arrival.t, arrival.zid) == (2, 12.5, writer.zid)
        assert box.count == 1 and box.get(0) is None and box.get(1) is None  # superseded, never decoded
        assert take(13.0) is None and box.count == 1  # nothing new: the control
        writer.session.put(KEYS.state, b"\x93garbage")
        time.sleep(0.5)
        assert take(14.0) is None and reader.bad[KEYS.state].count == 1
        assert box.newest().msg.seq == 2 and box.newest().t == 12.5
    finally:
        writer.close()
        reader.close()
