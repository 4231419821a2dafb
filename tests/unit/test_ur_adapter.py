"""The UR10e adapter against a fake ur_rtde control/receive pair (the API boundary), and its connect()."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from upaa.common.config import Config
from upaa.common.wire import messages as T
from upaa.common.wire.messages import SpeedJ
from upaa.services.robot.rtde_server import RtdeServer
from upaa.services.robot.ur import RECEIVE_VARIABLES, UrAdapter, UrConnectionError, connect, probe_rtde

QD = [0.1, -0.2, 0.3, 0.0, 0.05, -0.05]
DECEL = Config().robot.protective_stop_decel  # 15 rad/s^2


class FakeReceive:
    """RTDEReceiveInterface's getters over plain attributes; `advance()` is one 2 ms RTDE period."""

    def __init__(self) -> None:
        self.ts, self.connected = 100.0, True
        self.q, self.qd = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0], [0.0] * 6
        self.pose, self.speed, self.force = (
            [0.5, -0.3, 0.2, 0.0, 3.14, 0.0],
            [0.0] * 6,
            [1.0, 2.0, 3.0, 0, 0, 0],
        )
        self.robot_mode, self.safety_mode = T.ROBOT_MODE_RUNNING, T.SAFETY_MODE_NORMAL
        self.bits, self.runtime = T.SAFETY_BIT_NORMAL, T.RUNTIME_PLAYING
        self.bump_once = False  # a new packet lands between the two timestamp reads

    def advance(self, s: float = 0.002) -> None:
        self.ts += s

    def getTimestamp(self) -> float:
        ts = self.ts
        if self.bump_once:
            self.bump_once = False
            self.ts += 0.002
        return ts

    def getActualQ(self):
        return list(self.q)

    def getActualQd(self):
        return list(self.qd)

    def getActualTCPPose(self):
        return list(self.pose)

    def getActualTCPSpeed(self):
        return list(self.speed)

    def getActualTCPForce(self):
        return list(self.force)

    def getRobotMode(self):
        return self.robot_mode

    def getSafetyMode(self):
        return self.safety_mode

    def getSafetyStatusBits(self):
        return self.bits

    def getRuntimeState(self):
        return self.runtime

    def isConnected(self):
        return self.connected

    def disconnect(self):
        self.connected = False


class FakeControl:
    """RTDEControlInterface that records every call; methods named in `refuse` return False."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.refuse: set[str] = set()
        self.connected = True

    def _call(self, name: str, *args) -> bool:
        self.calls.append((name, *args))
        return name not in self.refuse

    def speedJ(self, qd, acceleration, time):
        return self._call("speedJ", list(qd), acceleration, time)

    def speedStop(self, a):
        return self._call("speedStop", a)

    def setWatchdog(self, min_frequency):
        return self._call("setWatchdog", min_frequency)

    def kickWatchdog(self):
        return self._call("kickWatchdog")

    def isConnected(self):
        return self.connected

    def stopScript(self):
        self._call("stopScript")

    def reuploadScript(self):
        return self._call("reuploadScript")

    def disconnect(self):
        self._call("disconnect")
        self.connected = False

    def named(self, name: str) -> list[tuple]:
        return [c for c in self.calls if c[0] == name]


class FakeDashboard:
    """DashboardClient's unlock: refused (raises, as ur_rtde does) while `refusing`; the UR then unlocks."""

    def __init__(self, receive: FakeReceive) -> None:
        self.receive, self.refusing, self.unlocks = receive, True, 0

    def unlockProtectiveStop(self):
        self.unlocks += 1
        if self.refusing:
            raise RuntimeError("Unlock protective stop failure: Cannot unlock protective stop until 5s")
        self.receive.safety_mode, self.receive.bits = T.SAFETY_MODE_NORMAL, T.SAFETY_BIT_NORMAL

    def disconnect(self):
        pass


def fake_ur(cfg) -> tuple[UrAdapter, FakeControl, FakeReceive]:
    """An adapter over the fakes whose receive side lands a new packet before every tick, as
    ur_rtde's receive thread does every 2 ms."""
    control, receive = FakeControl(), FakeReceive()
    adapter = UrAdapter(control, receive, cfg)
    tick = adapter.tick

    def advance_and_tick(*args):
        receive.advance()
        return tick(*args)

    adapter.tick = advance_and_tick  # type: ignore[method-assign]
    return adapter, control, receive


@pytest.fixture
def ur() -> tuple[UrAdapter, FakeControl, FakeReceive]:
    control, receive = FakeControl(), FakeReceive()
    adapter = UrAdapter(control, receive, Config())
    adapter.reset()
    control.calls.clear()
    return adapter, control, receive


def run(adapter: UrAdapter, receive: FakeReceive, n: int, cmd=None, enabled=True, veto=False):
    state = None
    for k in range(n):
        receive.advance()
        c = cmd if cmd is None or isinstance(cmd, SpeedJ) else cmd(k)
        c = c if c is None else c._replace(seq=adapter.seq)  # answers the newest state
        state = adapter.tick(c, enabled, veto)
    return state


def cmd(qd=QD, a=20.0, t=0.0) -> SpeedJ:
    return SpeedJ(0, np.array(qd), a, t)


def test_watchdog_is_set_by_reset_and_kicked_on_every_tick_without_a_command() -> None:
    control, receive = FakeControl(), FakeReceive()
    adapter = UrAdapter(control, receive, Config())
    assert control.named("setWatchdog") == []  # not at connect: the shell's loop may start seconds later
    adapter.reset()
    assert control.named("setWatchdog") == [("setWatchdog", 10.0)]  # robot.ur_watchdog_hz: ur_rtde's 10 Hz
    run(adapter, receive, 7)
    assert len(control.named("kickWatchdog")) == 7
    run(adapter, receive, 3, cmd())  # speedJ writes the register the watchdog watches: it is the kick
    assert len(control.named("kickWatchdog")) == 7 and len(control.named("speedJ")) == 3
    assert len(control.named("setWatchdog")) == 1


def test_refused_watchdog_is_a_clear_error() -> None:
    control = FakeControl()
    control.refuse.add("setWatchdog")
    adapter = UrAdapter(control, FakeReceive(), Config())
    with pytest.raises(UrConnectionError, match="setWatchdog"):
        adapter.reset()


def test_speedj_only_when_enabled(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 5, cmd(), enabled=False)
    assert control.named("speedJ") == [] and adapter.counters.ignored == 5
    run(adapter, receive, 3, cmd(a=15.0), enabled=True)
    assert control.named("speedJ") == [("speedJ", QD, 15.0, 0.0)] * 3
    assert adapter.counters.accepted == 3


def test_disable_sends_one_speed_stop_and_no_more_motion(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 3, cmd())
    control.calls.clear()
    run(adapter, receive, 5, cmd(), enabled=False)
    assert control.named("speedStop") == [("speedStop", DECEL)] and control.named("speedJ") == []


def test_not_running_robot_gets_no_speedj(ur) -> None:
    adapter, control, receive = ur
    receive.robot_mode = T.ROBOT_MODE_IDLE
    run(adapter, receive, 3, cmd())
    assert control.named("speedJ") == [] and adapter.counters.ignored == 3


def test_veto_latches_a_protective_stop_at_the_fixed_deceleration(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 3, cmd(a=35.0))
    control.calls.clear()
    state = run(adapter, receive, 1, cmd(a=35.0), veto=True)
    assert control.named("speedStop") == [("speedStop", DECEL)]  # not the speedj's 35
    assert control.named("speedJ") == []
    assert state.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP and state.runtime_state == T.RUNTIME_STOPPED
    assert state.safety_status_bits & T.SAFETY_BIT_PROTECTIVE_STOPPED
    state = run(adapter, receive, 10, cmd())  # veto gone, still latched
    assert control.named("speedJ") == [] and state.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP
    assert not adapter.unlock_protective_stop()  # refused for 5 s
    receive.advance(5.0)
    receive.qd = [0.01] + [0.0] * 5
    run(adapter, receive, 1)
    assert not adapter.unlock_protective_stop()  # still moving
    receive.qd = [0.0] * 6
    run(adapter, receive, 1)
    assert adapter.unlock_protective_stop()
    state = run(adapter, receive, 1, cmd())
    assert len(control.named("speedJ")) == 1 and state.safety_mode == T.SAFETY_MODE_NORMAL


def test_the_urs_own_protective_stop_is_mapped_and_latched(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 3, cmd())
    control.calls.clear()
    receive.safety_mode, receive.runtime = T.SAFETY_MODE_PROTECTIVE_STOP, T.RUNTIME_STOPPED
    receive.bits = T.SAFETY_BIT_PROTECTIVE_STOPPED | T.SAFETY_BIT_STOPPED_DUE_TO_SAFETY
    control.refuse.add("speedStop")  # the UR's script is stopped: ur_rtde refuses
    state = run(adapter, receive, 4, cmd())
    assert (state.safety_mode, state.safety_status_bits) == (receive.safety_mode, receive.bits)
    assert adapter.counters.ur_stops == 1 and control.named("speedJ") == []
    assert len(control.named("speedStop")) == 1  # tried once, not on every tick
    receive.advance(6.0)
    assert not adapter.unlock_protective_stop()  # the UR itself is still stopped
    receive.safety_mode, receive.bits, receive.runtime = 1, T.SAFETY_BIT_NORMAL, T.RUNTIME_PLAYING
    state = run(adapter, receive, 2, cmd())
    assert control.named("speedJ") == [] and state.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP
    assert adapter.unlock_protective_stop()


def test_a_reset_unlocks_the_ur_through_its_dashboard_then_restarts_the_script(ur) -> None:
    adapter, control, receive = ur
    adapter.dashboard = dashboard = FakeDashboard(receive)
    run(adapter, receive, 3, cmd())
    receive.safety_mode, receive.runtime = T.SAFETY_MODE_PROTECTIVE_STOP, T.RUNTIME_STOPPED
    receive.bits = T.SAFETY_BIT_PROTECTIVE_STOPPED
    run(adapter, receive, 2, cmd())
    assert not adapter.unlock_protective_stop() and dashboard.unlocks == 0  # within 5 s: not even asked
    receive.advance(5.0)
    run(adapter, receive, 1)
    assert not adapter.unlock_protective_stop() and dashboard.unlocks == 1  # the UR refuses
    assert adapter.counters.unlock_refusals == 1
    run(adapter, receive, 1)
    assert not adapter.unlock_protective_stop() and dashboard.unlocks == 1  # retried after RETRY_S only
    receive.advance(1.0)
    dashboard.refusing = False
    run(adapter, receive, 1)
    assert not adapter.unlock_protective_stop() and dashboard.unlocks == 2
    assert receive.safety_mode == T.SAFETY_MODE_NORMAL  # unlocked; the program is still stopped
    receive.advance(1.0)
    run(adapter, receive, 1)
    control.calls.clear()
    assert not adapter.unlock_protective_stop() and control.named("reuploadScript") == [("reuploadScript",)]
    receive.runtime = T.RUNTIME_PLAYING
    run(adapter, receive, 1)
    assert adapter.unlock_protective_stop() and control.named("setWatchdog") == [("setWatchdog", 10.0)]
    run(adapter, receive, 1, cmd())
    assert len(control.named("speedJ")) == 1


def test_a_stopped_program_is_a_ur_stop(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 3, cmd())
    receive.runtime = T.RUNTIME_STOPPED  # e.g. ur_rtde's watchdog stopped it
    control.refuse.update({"speedStop", "kickWatchdog"})
    control.calls.clear()
    state = run(adapter, receive, 5, cmd())
    assert adapter.counters.ur_stops == 1 and control.named("speedJ") == []
    assert state.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP
    assert len(control.named("speedStop")) == 1 and control.named("kickWatchdog") == []  # no retry storm


@pytest.mark.parametrize(
    "bad",
    [
        cmd(qd=QD[:3]),
        cmd(qd=[np.nan] + QD[1:]),
        cmd(qd=[2.2] + QD[1:]),  # shoulder pan limit is 120 deg/s = 2.094 rad/s
        cmd(qd=[0.0] * 5 + [3.15]),  # ur_rtde's 3.14 rad/s cap
        cmd(a=0.0),
        cmd(a=41.0),
        cmd(t=-0.1),
        SpeedJ(0, np.array(QD), "fast"),  # type: ignore[arg-type]
    ],
)
def test_invalid_commands_are_rejected(ur, bad: SpeedJ) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 2, bad)
    assert control.named("speedJ") == [] and adapter.counters.rejected == 2
    assert adapter.counters.last_error.startswith("speedj")


def test_missing_commands_trip_the_watchdog(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 1, cmd())
    run(adapter, receive, 9)
    assert control.named("speedStop") == []  # 9 ticks = 18 ms < 20 ms
    run(adapter, receive, 1)
    assert control.named("speedStop") == [("speedStop", DECEL)] and adapter.counters.watchdog_stops == 1


def test_speedj_t_expires_without_counting_a_watchdog_trip(ur) -> None:
    adapter, control, receive = ur
    run(adapter, receive, 1, cmd(t=0.006))
    assert control.named("speedJ") == [("speedJ", QD, 20.0, 0.006)]
    run(adapter, receive, 3)
    assert len(control.named("speedStop")) == 1 and adapter.counters.watchdog_stops == 0


def test_a_refused_speedj_is_counted_and_stops(ur) -> None:
    adapter, control, receive = ur
    control.refuse.add("speedJ")
    run(adapter, receive, 1, cmd())
    assert adapter.counters.control_errors == 1 and adapter.counters.accepted == 0
    assert control.named("speedStop") == [("speedStop", DECEL)]


def test_state_carries_the_urs_values_from_one_packet(ur) -> None:
    adapter, control, receive = ur
    receive.bump_once = True
    state = run(adapter, receive, 1)
    assert state.timestamp == receive.ts  # re-read after the new packet
    np.testing.assert_array_equal(state.actual_q, receive.q)
    np.testing.assert_array_equal(state.actual_TCP_force, receive.force)
    assert (state.seq, state.robot_mode, state.safety_mode) == (1, T.ROBOT_MODE_RUNNING, T.SAFETY_MODE_NORMAL)


def test_a_lost_connection_raises(ur) -> None:
    adapter, control, receive = ur
    receive.connected = False
    with pytest.raises(UrConnectionError, match="lost"):
        adapter.tick(cmd(), True, False)


def test_close_stops_and_disconnects_even_when_ur_rtde_throws(ur) -> None:
    adapter, control, receive = ur

    def boom(a):
        raise RuntimeError("gone")

    control.speedStop = boom
    adapter.close()
    assert [c[0] for c in control.calls] == ["stopScript", "disconnect"] and not receive.connected


# -- connect(): bounded, clear errors; only 127.0.0.1 ------------------------------------------------
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _never(*args):
    raise AssertionError("ur_rtde must not be constructed when the probe fails")


def test_connect_to_a_closed_port_fails_fast_and_clearly() -> None:
    port = _closed_port()
    t0 = time.monotonic()
    with pytest.raises(UrConnectionError, match=f"127.0.0.1:{port}"):
        connect(
            Config(),
            "127.0.0.1",
            rtde_port=port,
            timeout_s=1.0,
            receive_factory=_never,
            control_factory=_never,
        )
    assert time.monotonic() - t0 < 1.0


def test_connect_to_a_silent_listener_times_out_instead_of_hanging() -> None:
    with socket.create_server(("127.0.0.1", 0)) as silent:  # accepts (backlog) and never answers
        t0 = time.monotonic()
        with pytest.raises(UrConnectionError, match="no RTDE answer"):
            connect(
                Config(),
                "127.0.0.1",
                rtde_port=silent.getsockname()[1],
                timeout_s=0.5,
                receive_factory=_never,
                control_factory=_never,
            )
        assert 0.4 < time.monotonic() - t0 < 2.0


def test_connect_needs_an_address() -> None:
    with pytest.raises(UrConnectionError, match="robot.ur_host"):
        connect(Config(), receive_factory=_never, control_factory=_never)


def test_connect_builds_the_adapter_after_a_real_rtde_handshake() -> None:
    made = []

    def receive_factory(host, frequency, variables):
        made.append((host, frequency, tuple(variables)))
        return FakeReceive()

    with RtdeServer("127.0.0.1", 0) as server:
        probe_rtde("127.0.0.1", server.port, 1.0)
        adapter = connect(
            Config(),
            "127.0.0.1",
            rtde_port=server.port,
            control_ports=(),
            receive_factory=receive_factory,
            control_factory=lambda h, f: FakeControl(),
            dashboard_factory=None,
        )
    assert made == [("127.0.0.1", 500.0, RECEIVE_VARIABLES)]
    assert adapter.control.named("setWatchdog") == []  # set by reset(), at the first tick


def test_connect_wraps_a_ur_rtde_failure() -> None:
    def failing(host, frequency, variables):
        raise RuntimeError("Error: Could not connect to: 127.0.0.1 at 30004, verify the IP")

    with RtdeServer("127.0.0.1", 0) as server, pytest.raises(UrConnectionError, match="receive interface"):
        connect(
            Config(),
            "127.0.0.1",
            rtde_port=server.port,
            control_ports=(),
            receive_factory=failing,
            control_factory=_never,
        )
