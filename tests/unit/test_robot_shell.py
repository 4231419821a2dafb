"""The robot service's shell over a pluggable core: a real-UR core on fake ur_rtde interfaces, and the
stand-in with its RTDE wire server; a fake node stands in for Zenoh."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np
import pytest

from tests.unit.test_ur_adapter import QD, FakeControl, FakeReceive, fake_ur
from upaa.common.config import load_config
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import Lifecycle, Limits, RobotState, SpeedJ, Truth
from upaa.services.robot import backends
from upaa.services.robot.backends import Robot, make_robot
from upaa.services.robot.service import RobotShell
from upaa.services.robot.sim import make_plant
from upaa.services.robot.ur import N_JOINTS
from upaa.services.shell import zenoh_config
from upaa.services.shell.node import Arrival

CONTROLLER = "controller-zid"


class FakeNode:
    """What RobotShell uses of upaa.services.shell.node.Node, with every publication kept per key."""

    def __init__(self, cfg, mode: str = "realtime") -> None:
        self.cfg, self.mode, self.keys = cfg, mode, Keys(cfg.robot.id)
        self.lifecycle = Lifecycle.READY
        self.stop = threading.Event()
        self.closers: list = []
        self.ticks, self.deadline_misses, self.extra_rejected = 0, 0, 0
        self.metrics: dict[str, float] = {}
        self.subscribed: dict[str, tuple[type, dict]] = {}
        self.published: dict[str, list[Any]] = {}

    def subscribe(self, key, cls, box, seq_of=None, **dims) -> None:
        self.subscribed[key] = (cls, dims)

    def publisher(self, key):
        out = self.published.setdefault(key, [])
        return out.append

    def close(self) -> None:
        for closer in reversed(self.closers):
            closer()


def ur_robot(cfg) -> tuple[Robot, FakeControl, FakeReceive]:
    adapter, control, receive = fake_ur(cfg)
    return Robot(adapter, N_JOINTS, None, False, adapter.close), control, receive


def limits(seq: int, lifecycle: Lifecycle, basis_seq: int = -1, t: float | None = None) -> Arrival:
    lim = Limits(seq, np.full(3, 10.0), 1.0, 1.0, 5.0, lifecycle, basis_seq=basis_seq)
    return Arrival(lim, time.monotonic() if t is None else t, "sup")


def speedj(seq: int) -> Arrival:
    return Arrival(SpeedJ(seq, np.array(QD), 20.0, 0.0), time.monotonic(), CONTROLLER)


def drive(shell: RobotShell, lifecycle: Lifecycle, seconds: float, until=lambda: True) -> None:
    """Feed fresh limits and a speedj every 4 ms, as the supervisor and controller would (the speedj answers
    the newest state): for `seconds`, then on until `until()` holds (10 s at most; a loaded machine may
    not schedule the shell's thread)."""
    t_min, t_max, k = time.monotonic() + seconds, time.monotonic() + 10.0, 0
    while time.monotonic() < t_min or (not until() and time.monotonic() < t_max):
        seq = shell.core.seq
        shell.limits.put(k, limits(k, lifecycle, basis_seq=seq))  # judging the newest state
        shell.speedj.put(seq, speedj(seq))
        k += 1
        time.sleep(0.004)


@pytest.fixture
def ur_shell():
    cfg = load_config(overrides=['robot.env="ur"'])
    robot, control, receive = ur_robot(cfg)
    node = FakeNode(cfg)
    shell = RobotShell(node, robot)
    thread = threading.Thread(target=shell.run_realtime, daemon=True)
    thread.start()
    try:
        yield shell, node, control, receive
    finally:
        node.stop.set()
        thread.join(5.0)
        node.close()
    assert not thread.is_alive()


def test_ur_shell_publishes_state_and_never_moves_before_armed(ur_shell) -> None:
    shell, node, control, receive = ur_shell
    keys = node.keys
    assert set(node.subscribed) == {keys.speedj, keys.limits, keys.stop, keys.veto}
    assert node.subscribed[keys.speedj][1] == {"n": 6}
    published = lambda: len(node.published.get(keys.state, ())) > 20  # noqa: E731
    drive(shell, Lifecycle.READY, 0.15, published)  # peers ready, not armed: speedj must be ignored
    states = list(node.published[keys.state])
    assert len(states) > 20 and all(isinstance(s, RobotState) for s in states)
    assert [s.seq for s in states] == list(range(len(states)))
    assert states[-1].actual_TCP_force.tolist() == receive.force
    assert control.named("speedJ") == [], "speedJ before the supervisor armed the robot"
    assert keys.truth not in node.published, "a real robot has no ground truth"
    drive(shell, Lifecycle.ARMED, 0.1)  # armed, not running: still no motion
    assert control.named("speedJ") == []
    drive(shell, Lifecycle.RUNNING, 0.1, lambda: len(control.named("speedJ")) > 5)
    moved = control.named("speedJ")
    assert moved and all(c == ("speedJ", QD, 20.0, 0.0) for c in moved)
    assert shell.controller_zid == CONTROLLER
    # an accepted speedj is applied at the next tick: give the last one its tick (a stalled thread more)
    deadline = time.monotonic() + 5.0
    while shell.counter_metrics()["robot_accepted"] > len(control.named("speedJ")) and (
        time.monotonic() < deadline
    ):
        time.sleep(0.01)
    m = shell.counter_metrics()  # what the status reply carries (refreshed every 250 ticks)
    assert m["robot_accepted"] == len(control.named("speedJ")) and m["robot_ignored"] > 0
    assert "rtde_clients" not in m


def test_ur_shell_obeys_a_veto_with_a_protective_stop(ur_shell) -> None:
    shell, node, control, receive = ur_shell
    drive(shell, Lifecycle.RUNNING, 0.1, lambda: bool(control.named("speedJ")))
    assert control.named("speedJ")
    shell.stops.put(0, Arrival(object(), time.monotonic(), "sup"))
    stopped = lambda: node.published[node.keys.state][-1].safety_mode == 3  # noqa: E731  PROTECTIVE_STOP
    drive(shell, Lifecycle.RUNNING, 0.0, stopped)
    control.calls.clear()
    drive(shell, Lifecycle.RUNNING, 0.1)  # commands keep coming: the stop is latched
    assert control.named("speedJ") == []
    assert node.published[node.keys.state][-1].safety_mode == 3  # PROTECTIVE_STOP


def test_ur_shell_refuses_lockstep() -> None:
    cfg = load_config(overrides=['robot.env="ur"'])
    robot, _, _ = ur_robot(cfg)
    with pytest.raises(ValueError, match="realtime"):
        RobotShell(FakeNode(cfg, mode="lockstep"), robot)


def test_the_registry_picks_the_core_by_robot_env(monkeypatch) -> None:
    assert set(backends.ROBOTS) == {"pointmass", "mujoco", "ur"}
    sim = make_robot(load_config(overrides=['robot.env="pointmass"']))
    assert sim.simulated and sim.n_joints == 3 and sim.truth is not None
    calls = []
    monkeypatch.setattr("upaa.services.robot.ur.connect", lambda cfg: calls.append(cfg) or _Adapter())
    ur = make_robot(load_config(overrides=['robot.env="ur"', 'robot.ur_host="10.0.0.2"']))
    assert not ur.simulated and ur.truth is None and ur.n_joints == 6
    assert calls[0].robot.ur_host == "10.0.0.2"
    with pytest.raises(ValueError, match="no simulated plant"):
        make_plant(load_config(overrides=['robot.env="ur"']))


class _Adapter:
    def close(self) -> None:
        pass


def test_stand_in_publishes_truth_and_serves_rtde_with_counts_in_status() -> None:
    port = zenoh_config.free_port()
    cfg = load_config(overrides=['robot.env="pointmass"', f"robot.rtde_port={port}"])
    node = FakeNode(cfg, mode="lockstep")
    shell = RobotShell(node, make_robot(cfg))
    try:
        assert shell.rtde_server is not None and shell.rtde_server.port == port
        state = shell.core.reset()
        shell.publish(state)
        assert isinstance(node.published[node.keys.truth][0], Truth)
        assert shell.rtde_server._latest is state
        import socket

        with socket.create_connection(("127.0.0.1", port), timeout=2.0) as s:
            s.sendall(b"\x00\x03Z")  # an unknown packet type: disconnected and counted
            assert s.recv(10) == b""
        m = shell.counter_metrics()
        assert m["rtde_garbage_disconnects"] == 1.0 and m["rtde_connections"] == 1.0
    finally:
        node.close()
    with pytest.raises(ConnectionRefusedError):
        __import__("socket").create_connection(("127.0.0.1", port), timeout=1.0).close()


def test_rtde_port_in_use_is_a_clear_error() -> None:
    import socket

    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        cfg = load_config(overrides=['robot.env="pointmass"', f"robot.rtde_port={port}"])
        with pytest.raises(RuntimeError, match=f"cannot listen on 127.0.0.1:{port} \\(in use\\)"):
            RobotShell(FakeNode(cfg, mode="lockstep"), make_robot(cfg))


def test_run_robot_ur_unreachable_fails_fast_with_one_line() -> None:
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "upaa", "run", "robot-ur", "--set", 'robot.ur_host="127.0.0.1"',
         "--connect", "tcp/127.0.0.1:9"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert time.monotonic() - t0 < 20.0
    assert p.returncode == 1, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("upaa run robot-ur: ") and "127.0.0.1" in lines[0]


def test_a_late_speedj_is_timed_when_it_comes_and_a_lost_one_never() -> None:
    """The e2e latency covers every command received, the late ones too: timed only at the next tick, a
    speedj later than one period would never count, and the percentiles would stop at 2 ms."""
    cfg = load_config(overrides=['robot.env="pointmass"'])
    node = FakeNode(cfg)
    shell = RobotShell(node, make_robot(cfg))
    try:
        t0 = 100.0
        shell.published_t.update({k: t0 + 0.002 * k for k in range(5)})  # state(k) every 2 ms
        arrive = {0: 0.0008, 2: 0.0051, 3: 0.0009}  # speedj(2) 5.1 ms late; speedj(1) and (4) never come

        def receive(k: int) -> None:
            shell.speedj.put(k, Arrival(SpeedJ(k, np.zeros(3), 20.0, 0.0), t0 + 0.002 * k + arrive[k], "c"))

        receive(0)
        shell.record_latency(1)  # at tick 2: speedj(0) is in; speedj(1) is not (a miss)
        shell.record_latency(2)  # at tick 3: speedj(2) not yet either
        receive(2)
        receive(3)
        shell.record_latency(4)  # at tick 5: the late speedj(2) counts now, with speedj(3)
        shell.record_latency(4)  # nothing new: nothing counted twice
        got = sorted(shell.latency.samples.values())
        assert got == pytest.approx([0.0008, 0.0009, 0.0051], abs=1e-9)
        assert shell.latency.metrics()["e2e_max_us"] == pytest.approx(5100.0, abs=1e-3)
        # a foreign sender's seq past the newest state does not move the mark past that state
        shell.speedj.put(99, Arrival(SpeedJ(99, np.zeros(3), 20.0, 0.0), t0 + 1.0, "other"))
        shell.record_latency(4)
        assert shell.latency.recorded_seq == 4
    finally:
        node.close()


def test_realtime_limits_about_an_old_tick_do_not_enable_motion_however_fresh_they_arrive() -> None:
    """A backlog delivers old limits on time: the robot moves only on limits that arrived within
    heartbeat_timeout_ms and judged a tick less than watchdog_ms (10 ticks) before its own."""
    cfg = load_config(overrides=['robot.env="pointmass"'])
    node = FakeNode(cfg)
    shell = RobotShell(node, make_robot(cfg))
    try:
        now, k = time.monotonic(), 500
        run = Lifecycle.RUNNING
        assert shell.gate(limits(40, run, basis_seq=k - 9), now, k) == (True, False)  # the control
        assert shell.gate(limits(41, run, basis_seq=k - 10), now, k) == (False, False)
        assert shell.gate(limits(42, run, basis_seq=-1), now, k) == (False, False)  # judged nothing
        assert shell.counter_metrics()["robot_stale_limits"] == 2.0
        assert shell.counter_metrics()["robot_late_limits"] == 0.0  # the control: each arrived just now
        late = limits(43, run, basis_seq=k, t=now - 0.021)  # judged tick k, but arrived 21 ms ago
        assert shell.gate(late, now, k) == (False, False)
        assert shell.gate(limits(44, Lifecycle.HOLD, basis_seq=k), now, k) == (False, False)
        assert shell.counter_metrics()["robot_stale_limits"] == 2.0  # stale by content only
        assert shell.counter_metrics()["robot_late_limits"] == 1.0  # the 21 ms one (a HOLD is not counted)
        lockstep = RobotShell(FakeNode(cfg, mode="lockstep"), make_robot(cfg))
        try:
            assert lockstep.gate(limits(k, run, basis_seq=-1, t=now - 1.0), now, k) == (True, False)
        finally:
            lockstep.node.close()
    finally:
        node.close()


def test_commands_before_arming_are_not_foreign_and_after_it_only_the_locked_sender_counts() -> None:
    """Before arming the controller's answers are dropped, not counted as rejected: the status' rejected
    count is for commands from a sender other than the one locked at arming."""
    cfg = load_config(overrides=['robot.env="pointmass"'])
    node = FakeNode(cfg)
    shell = RobotShell(node, make_robot(cfg))
    try:
        assert shell.accept(speedj(0)) is None and shell.foreign == 0 and shell.controller_zid == ""
        node.lifecycle = Lifecycle.ARMED
        assert shell.accept(speedj(1)).seq == 1 and shell.controller_zid == CONTROLLER
        other = Arrival(SpeedJ(2, np.array(QD), 20.0, 0.0), time.monotonic(), "another-zid")
        assert shell.accept(other) is None and shell.foreign == 1 == node.extra_rejected  # the control
    finally:
        node.close()
