"""The real ur_rtde receive client, and raw sockets, against the stand-in's RTDE wire server."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from tests.integration import procs
from upaa.common.config import Config
from upaa.common.wire import messages as T
from upaa.common.wire.messages import RobotState, SpeedJ
from upaa.services.robot.core import RtdeCore
from upaa.services.robot.rtde_server import RtdeServer

# ur_rtde 1.6.5's RTDEReceiveInterface(hostname, frequency, variables, verbose, use_upper_range_registers,
# rt_priority) has no port argument: it always dials 30004. Its constructor holds the GIL while it waits
# for the first 'U' packet, so the client runs in a child process, never in the server's process.
UR_RTDE_PORT = 30004
EXPLICIT = ["actual_q", "actual_TCP_pose", "actual_TCP_force", "robot_mode", "safety_mode", "timestamp"]
DT = 0.002


# -- the child: a ur_rtde client that prints what it reads -------------------------------------------
def _client_main(argv: list[str]) -> int:
    import rtde_receive

    p = argparse.ArgumentParser()
    p.add_argument("--variables", default="")  # comma-separated; empty = ur_rtde's default list
    p.add_argument("--samples", type=int, default=30)
    p.add_argument("--seconds", type=float, default=0.0)  # keep reading this long (garbage test)
    a = p.parse_args(argv)
    variables = [v for v in a.variables.split(",") if v]
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", -1.0, variables)
    print("connected", flush=True)
    t_end = time.monotonic() + a.seconds
    last_ts, n = None, 0
    while n < a.samples or time.monotonic() < t_end:
        ts = r.getTimestamp()
        s = {
            "ts": ts,
            "q": r.getActualQ(),
            "pose": r.getActualTCPPose(),
            "force": r.getActualTCPForce(),
            "robot_mode": r.getRobotMode(),
            "safety_mode": r.getSafetyMode(),
        }
        if not variables:
            s |= {
                "bits": r.getSafetyStatusBits(),
                "runtime": r.getRuntimeState(),
                "ft": r.getFtRawWrench(),
                "joint_mode": r.getJointMode(),
                "status": r.getRobotStatus(),
            }
        if r.getTimestamp() == ts and ts != last_ts:  # strictly rising stamps: all read from one packet
            print("sample " + json.dumps(s), flush=True)
            last_ts, n = ts, n + 1
        time.sleep(0.01)
    r.disconnect()
    print("bye", flush=True)
    return 0


# -- the test side --------------------------------------------------------------------------------
def synthetic(k: int) -> RobotState:
    """A 6-joint state with known values; a protective stop every other 50 ticks."""
    q = np.sin(0.01 * k + np.arange(6))
    stopped = (k // 50) % 2 == 1
    return RobotState(
        timestamp=k * DT,
        seq=k,
        actual_q=q,
        actual_qd=np.cos(0.01 * k + np.arange(6)),
        actual_TCP_pose=np.concatenate([q[:3] * 0.5, q[3:] * 0.1]),
        actual_TCP_speed=np.zeros(6),
        actual_TCP_force=np.array([10.0, -20.0, 30.0, 0.1, -0.2, 0.3]) * math.cos(0.003 * k),
        safety_mode=T.SAFETY_MODE_PROTECTIVE_STOP if stopped else T.SAFETY_MODE_NORMAL,
        safety_status_bits=(T.SAFETY_BIT_PROTECTIVE_STOPPED | T.SAFETY_BIT_STOPPED_DUE_TO_SAFETY)
        if stopped
        else T.SAFETY_BIT_NORMAL,
        runtime_state=T.RUNTIME_STOPPED if stopped else T.RUNTIME_PLAYING,
    )


def pointmass_core(server: RtdeServer) -> Callable[[int], RobotState]:
    """The real RtdeCore + pointmass plant pushing the box along +Y; vetoed 150 ticks after a client came."""
    from upaa.services.robot.sim.pointmass import PointmassPlant

    cfg = Config()
    core = RtdeCore(PointmassPlant(cfg), cfg)
    came: list[int] = []

    def tick(k: int) -> RobotState:
        if not came and server.client_count:
            came.append(k)
        veto = bool(came) and k >= came[0] + 150
        return core.tick(SpeedJ(k, np.array([0.0, 0.05, 0.0]), 5.0), enabled=True, veto=veto)

    return tick


class Publisher:
    """Calls server.publish() at about 500 Hz from a thread, keeping every state by timestamp."""

    def __init__(self, server: RtdeServer, make: Callable[[int], RobotState]) -> None:
        self.server, self.make = server, make
        self.states: dict[float, RobotState] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            s = self.make(k)
            self.states[s.timestamp] = s
            self.server.publish(s)
            k += 1
            time.sleep(DT)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


@pytest.fixture
def ur_server() -> Iterator[RtdeServer]:
    """A server on 127.0.0.1:30004, where ur_rtde looks; skipped if the port stays taken for 10 s."""
    pytest.importorskip("rtde_receive")
    deadline = time.monotonic() + 10.0
    while True:
        try:
            server = RtdeServer("127.0.0.1", UR_RTDE_PORT, partial_timeout_s=0.3)
            break
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE or time.monotonic() > deadline:
                pytest.skip(f"127.0.0.1:{UR_RTDE_PORT} is taken ({exc}); ur_rtde cannot use another port")
            time.sleep(0.2)
    try:
        yield server
    finally:
        server.close()


@pytest.fixture
def server() -> Iterator[RtdeServer]:
    s = RtdeServer("127.0.0.1", 0, keepalive_s=0.2, partial_timeout_s=0.3)
    try:
        yield s
    finally:
        s.close()


@contextlib.contextmanager
def publishing(server: RtdeServer, make: Callable[[int], RobotState]) -> Iterator[Publisher]:
    pub = Publisher(server, make)
    try:
        yield pub
    finally:
        pub.stop()


@contextlib.contextmanager
def ur_client(*args: str) -> Iterator[procs.Child]:
    child = procs.start_module("tests.integration.test_rtde_server", "--client", *args)
    try:
        child.wait_for_line(r"^connected$", timeout_s=15)
        yield child
    finally:
        child.stop()


def samples(child: procs.Child) -> list[dict]:
    lines = child.output().splitlines()
    return [json.loads(line[len("sample ") :]) for line in lines if line.startswith("sample ")]


def check_matches(got: list[dict], states: dict[float, RobotState]) -> None:
    """Each sample equals the published state with the same timestamp, to float precision."""
    assert got, "no samples"
    for s in got:
        state = states[s["ts"]]  # a double survives the wire bit for bit
        q6 = np.zeros(6)
        q6[: len(state.actual_q)] = state.actual_q
        np.testing.assert_allclose(s["q"], q6, rtol=1e-15, atol=0)
        np.testing.assert_allclose(s["pose"], state.actual_TCP_pose, rtol=1e-15, atol=0)
        np.testing.assert_allclose(s["force"], state.actual_TCP_force, rtol=1e-15, atol=0)
        assert (s["robot_mode"], s["safety_mode"]) == (state.robot_mode, state.safety_mode)
        if "bits" in s:
            assert (s["bits"], s["runtime"]) == (state.safety_status_bits, state.runtime_state)
            np.testing.assert_allclose(s["ft"], state.actual_TCP_force, rtol=1e-15, atol=0)
            playing = state.runtime_state == T.RUNTIME_PLAYING
            assert s["joint_mode"] == [253] * 6 and s["status"] == 0b01 | (0b10 if playing else 0)


def test_default_variable_list_reads_the_published_ticks(ur_server: RtdeServer) -> None:
    with publishing(ur_server, synthetic) as pub, ur_client("--samples", "40") as child:
        child.wait_for_line(r"^bye$", timeout_s=30)
    got = samples(child)
    check_matches(got, pub.states)
    assert {s["safety_mode"] for s in got} == {T.SAFETY_MODE_NORMAL, T.SAFETY_MODE_PROTECTIVE_STOP}
    assert ur_server.counters.garbage_disconnects == 0


def test_explicit_variable_list_reads_the_real_rtde_core(ur_server: RtdeServer) -> None:
    with (
        publishing(ur_server, pointmass_core(ur_server)) as pub,
        ur_client("--variables", ",".join(EXPLICIT), "--samples", "40") as child,
    ):
        child.wait_for_line(r"^bye$", timeout_s=30)
    got = samples(child)
    check_matches(got, pub.states)
    assert any(s["force"][1] < 0.0 for s in got), "the tool never pushed the box"
    assert all(s["q"][3:] == [0.0, 0.0, 0.0] for s in got)  # 3 pointmass joints, padded to 6
    assert T.SAFETY_MODE_PROTECTIVE_STOP in {s["safety_mode"] for s in got}


GARBAGE = {
    "bad size": struct.pack(">HB", 2, ord("V")),
    "unknown type": struct.pack(">HB", 3, ord("Z")),
    "oversize": struct.pack(">HB", 60000, ord("O")) + b"\0" * 100,
    "bad V payload": struct.pack(">HB", 4, ord("V")) + b"\x02",
    "NaN frequency": struct.pack(">HBd", 11, ord("O"), math.nan),
    "non-ASCII names": struct.pack(">HBd", 13, ord("O"), 500.0) + b"\xff\xfe",
    "U without recipe": struct.pack(">HBB", 4, ord("U"), 7),
}


def _expect_disconnect(port: int, data: bytes, close_after: bool = False) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
        s.sendall(data)
        if close_after:
            s.shutdown(socket.SHUT_WR)
        assert s.recv(100) == b"", "the server answered garbage instead of hanging up"


def test_garbage_clients_are_dropped_while_a_real_client_reads(ur_server: RtdeServer) -> None:
    with (
        publishing(ur_server, synthetic),
        ur_client("--variables", ",".join(EXPLICIT), "--seconds", "3", "--samples", "0") as child,
    ):
        child.wait_for_line(r"^sample ", timeout_s=10)
        for n, data in enumerate(GARBAGE.values(), start=1):
            _expect_disconnect(UR_RTDE_PORT, data)
            assert ur_server.counters.garbage_disconnects == n
        _expect_disconnect(UR_RTDE_PORT, struct.pack(">HB", 40, ord("O")) + b"\0" * 10, close_after=True)
        _expect_disconnect(UR_RTDE_PORT, struct.pack(">HB", 40, ord("O")) + b"\0" * 10)  # stalls: timed out
        assert ur_server.counters.garbage_disconnects == len(GARBAGE) + 2
        seen = len(samples(child))
        child.wait_for_line(r"^bye$", timeout_s=15)
        after = samples(child)[seen:]
    assert len(after) >= 10 and all(b["ts"] > a["ts"] for a, b in zip(after, after[1:], strict=False))
    assert ur_server.counters.slow_disconnects == 0


# -- raw wire tests (a free port: no ur_rtde involved) -----------------------------------------------
class Raw:
    """A minimal blocking RTDE client that reads replies one packet at a time."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=3.0)

    def send(self, kind: str, payload: bytes = b"") -> None:
        self.sock.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)

    def read(self) -> tuple[str, bytes]:
        size, kind = struct.unpack(">HB", self._exact(3))
        return chr(kind), self._exact(size - 3)

    def reply(self, kind: str) -> bytes:
        """The next non-'U' packet, which must be the reply of this kind."""
        while True:
            got, body = self.read()
            if got != "U":
                assert got == kind
                return body

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            assert chunk, "server closed"
            buf += chunk
        return buf

    def close(self) -> None:
        self.sock.close()


def test_handshake_replies_one_per_request(server: RtdeServer) -> None:
    c, d = Raw(server.port), Raw(server.port)
    try:
        c.send("V", struct.pack(">H", 2))
        assert c.read() == ("V", b"\x01")
        c.send("V", struct.pack(">H", 1))
        assert c.read() == ("V", b"\x00")
        c.send("v")
        assert c.read() == ("v", struct.pack(">4I", 5, 20, 0, 0))
        c.send("O", struct.pack(">d", 125.0) + b"timestamp,no_such_name,")
        assert c.read() == ("O", b"\x00DOUBLE,NOT_FOUND")
        c.send("O", struct.pack(">d", 125.0) + b"timestamp,actual_q,joint_mode,robot_mode,payload_cog,")
        assert c.read() == ("O", b"\x01DOUBLE,VECTOR6D,VECTOR6INT32,INT32,VECTOR3D")
        c.send("I", b"input_int_register_24,speed_slider_fraction")
        assert c.read() == ("I", b"\x01INT32,DOUBLE")
        d.send("I", b"input_int_register_24,nope")
        assert d.read() == ("I", b"\x00IN_USE,NOT_FOUND")
        d.send("S")
        assert d.read() == ("S", b"\x00")  # no recipe yet
        c.send("U", struct.pack(">Bid", 1, 7, 0.5))  # input recipes count from 1, apart from outputs
        c.send("S")
        assert c.read() == ("S", b"\x01")
        with publishing(server, synthetic):
            stamps = []
            while len(stamps) < 20:
                kind, body = c.read()
                assert kind == "U" and body[0] == 1 and len(body) == 1 + 8 + 48 + 24 + 4 + 24
                stamps.append(struct.unpack_from(">d", body, 1)[0])
            c.send("P")
            assert c.reply("P") == b"\x01"
            c.sock.settimeout(0.4)
            with pytest.raises(TimeoutError):
                c.read()  # paused: nothing more, not even a second reply
        assert all(b - a >= 1 / 125.0 - 1e-6 for a, b in zip(stamps, stamps[1:], strict=False))
        assert server.counters.inputs_received == 1 and server.counters.garbage_disconnects == 0
    finally:
        c.close()
        d.close()


def test_keepalive_resends_the_newest_state_while_the_robot_is_paused(server: RtdeServer) -> None:
    server.publish(synthetic(7))
    c = Raw(server.port)
    try:
        c.send("O", struct.pack(">d", 500.0) + b"timestamp")
        assert c.read()[0] == "O"
        c.send("S")
        assert c.read() == ("S", b"\x01")
        t0 = time.monotonic()
        got = [c.read() for _ in range(3)]
        assert all(g == ("U", b"\x01" + struct.pack(">d", 7 * DT)) for g in got)
        assert time.monotonic() - t0 >= 0.3  # about keepalive_s apart, not a flood
    finally:
        c.close()


def test_close_stops_everything() -> None:
    before = {t.ident for t in threading.enumerate()}
    s = RtdeServer("127.0.0.1", 0)
    c = Raw(s.port)
    s.close()
    s.close()
    assert c.sock.recv(10) == b""
    c.close()
    assert {t.ident for t in threading.enumerate()} <= before
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", s.port), timeout=1.0).close()
    with pytest.raises(ValueError):
        RtdeServer("0.0.0.0", 0)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--client"]:
        sys.exit(_client_main(sys.argv[2:]))
