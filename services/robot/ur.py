"""The real UR10e's robot core: the stand-in's step contract (contract.py) over ur_rtde's interfaces."""

from __future__ import annotations

import contextlib
import math
import socket
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from upaa.common.config import Config
from upaa.common.model import ur10e
from upaa.common.wire.messages import (
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    SAFETY_MODE_PROTECTIVE_STOP,
    RobotState,
    SafetyCodes,
    SpeedJ,
)
from upaa.services.robot.contract import (
    MOVING_SAFETY_MODES,
    SpeedjContract,
    SpeedjCounters,
    StopLatch,
    robot_state,
)

# docs/ur10e.md, "RTDE on the wire": RTDE on 30004; the control interface also needs the dashboard
# (29999) and the script port (30003).
RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
RTDE_HZ = 500.0  # the e-Series' RTDE rate (docs/ur10e.md, "The control period")
N_JOINTS = 6
# ur_rtde rejects joint speeds above 3.14 rad/s (docs/ur10e.md, "speedj").
QD_MAX = np.minimum(ur10e.QD_MAX, 3.14)
STILL_QD = 1e-3  # [rad/s] a measured joint speed below this counts as standing still
RETRY_S = 1.0  # [s] between dashboard unlocks and script uploads while a reset waits
RECEIVE_VARIABLES = (
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "safety_status_bits",
    "runtime_state",
)


class UrConnectionError(RuntimeError):
    """The UR is unreachable, is not speaking RTDE, or the connection was lost."""


class ControlInterface(Protocol):
    """The part of ur_rtde's RTDEControlInterface the adapter uses."""

    def speedJ(self, qd: list[float], acceleration: float, time: float) -> bool: ...
    def speedStop(self, a: float) -> bool: ...
    def setWatchdog(self, min_frequency: float) -> bool: ...
    def kickWatchdog(self) -> bool: ...
    def isConnected(self) -> bool: ...
    def stopScript(self) -> None: ...
    def disconnect(self) -> None: ...
    def reuploadScript(self) -> bool: ...


class DashboardInterface(Protocol):
    """The part of ur_rtde's DashboardClient the adapter uses."""

    def unlockProtectiveStop(self) -> None: ...  # raises while the UR refuses (5 s after the stop)
    def disconnect(self) -> None: ...


class ReceiveInterface(Protocol):
    """The part of ur_rtde's RTDEReceiveInterface the adapter uses."""

    def getTimestamp(self) -> float: ...
    def getActualQ(self) -> list[float]: ...
    def getActualQd(self) -> list[float]: ...
    def getActualTCPPose(self) -> list[float]: ...
    def getActualTCPSpeed(self) -> list[float]: ...
    def getActualTCPForce(self) -> list[float]: ...
    def getRobotMode(self) -> int: ...
    def getSafetyMode(self) -> int: ...
    def getSafetyStatusBits(self) -> int: ...
    def getRuntimeState(self) -> int: ...
    def isConnected(self) -> bool: ...
    def disconnect(self) -> None: ...


@dataclass
class UrCounters(SpeedjCounters):
    ur_stops: int = 0  # the UR's own safety system stopped the arm
    control_errors: int = 0  # ur_rtde refused a call (returned False)
    unlock_refusals: int = 0  # the UR's dashboard refused to unlock its protective stop
    script_uploads: int = 0  # ur_rtde's control script sent again after the program had stopped


class UrReading(NamedTuple):
    timestamp: float
    q: np.ndarray
    qd: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    force: np.ndarray
    robot_mode: int
    codes: SafetyCodes


class UrAdapter:
    """tick(cmd, enabled, veto) -> RobotState, as RtdeCore, for a real UR10e.

    - speedJ is sent only while enabled (armed, fresh heartbeat), not latched, and robot_mode RUNNING;
    - a veto, or the UR's own stop (safety_mode not NORMAL/REDUCED, or its program stopped), latches
      a protective stop: speedStop at robot.protective_stop_decel, and no motion until
      unlock_protective_stop(), which also unlocks the UR through its dashboard and restarts the script;
    - disabling, or no accepted command for robot.watchdog_ms, sends speedStop;
    - ur_rtde's watchdog (robot.ur_watchdog_hz) is set by reset(), right before the shell's first tick,
      and kicked on every tick that wrote no command (a command is a kick; a kick after it in the same
      controller cycle would overwrite it), so a dead process stops the arm.
    The shell paces the ticks (500 Hz); tick() itself never sleeps.
    """

    def __init__(self, control: ControlInterface, receive: ReceiveInterface, cfg: Config,
                 dashboard: DashboardInterface | None = None) -> None:  # fmt: skip
        self.control, self.receive, self.cfg, self.dashboard = control, receive, cfg, dashboard
        self.n, self.dt, self.qd_max = N_JOINTS, cfg.robot.dt_s, QD_MAX.copy()
        self.watchdog_hz = cfg.robot.ur_watchdog_hz
        self.counters = UrCounters()
        self.contract = SpeedjContract(self.n, self.qd_max, cfg.robot, self.counters)
        self.latch = StopLatch(cfg.robot)
        self.watchdog_set, self.wrote, self.retry_t = False, False, -math.inf
        self._restart()

    @property
    def protective(self) -> bool:
        return self.latch.latched

    def reset(self) -> RobotState:
        """Stop any motion, restart the tick count and set the watchdog; a latched stop stays latched.

        The shell calls it right before its first tick: a watchdog set earlier (at connect, before
        joining Zenoh) would stop the UR's program before the loop ever kicked it."""
        self._restart()
        if not self._set_watchdog():
            raise UrConnectionError(f"ur_rtde refused setWatchdog({self.watchdog_hz})")
        return self.state()

    def _restart(self) -> None:
        self.seq, self.moving = 0, True  # unknown motion: the first stop is always sent
        self.contract.forget()
        self.reading = self._read()
        self.t = self.reading.timestamp
        self._stop(self.cfg.robot.protective_stop_decel)

    def _set_watchdog(self) -> bool:
        self.watchdog_set = bool(self.control.setWatchdog(self.watchdog_hz))
        if not self.watchdog_set:
            self._error(f"ur_rtde refused setWatchdog({self.watchdog_hz})")
        return self.watchdog_set

    # -- commands -------------------------------------------------------------------------------
    def protective_stop(self) -> None:
        self.latch.latch(self.t)
        self._stop(self.cfg.robot.protective_stop_decel)  # fixed, never the last speedj's a

    def unlock_protective_stop(self) -> bool:
        """Refused for unlock_delay_s, while the UR itself is stopped, and while the arm still moves.

        Past the delay, with the arm still, it works towards the unlock one step per call (at most
        every RETRY_S): the UR's protective stop through the dashboard (the UR refuses it for 5 s
        itself), then ur_rtde's control script again if the program stopped, then the watchdog."""
        r = self.reading
        if not self.protective or self.latch.too_early(self.t) or np.any(np.abs(r.qd) > STILL_QD):
            return False
        if r.codes.safety_mode not in MOVING_SAFETY_MODES:
            if r.codes.safety_mode == SAFETY_MODE_PROTECTIVE_STOP and self._retry_due():
                self._dashboard_unlock()
            return False
        if r.codes.runtime_state != RUNTIME_PLAYING:
            if self._retry_due() and self.control.reuploadScript():
                self.counters.script_uploads += 1
                self.watchdog_set = False
            return False
        if not self.watchdog_set and not self._set_watchdog():
            return False  # retried by the next call
        self.latch.latched = False
        self.contract.forget()
        return True

    def _retry_due(self) -> bool:
        due = self.t - self.retry_t >= RETRY_S
        self.retry_t = self.t if due else self.retry_t
        return due

    def _dashboard_unlock(self) -> None:
        if self.dashboard is None:
            return  # cleared on the teach pendant
        try:
            self.dashboard.unlockProtectiveStop()
        except RuntimeError as exc:  # the UR's refusal, e.g. within 5 s of the stop
            self.counters.unlock_refusals += 1
            self.counters.last_error = str(exc)

    def speed_stop(self, a: float | None = None) -> None:
        a = a if a and a > 0 else self.cfg.robot.protective_stop_decel
        self._stop(self.cfg.robot.protective_stop_decel if self.protective else a)

    def _speedj(self, cmd: SpeedJ) -> None:
        if not self.contract.admit(cmd, self.seq):
            return
        qd = [float(v) for v in cmd.qd]
        if not self.control.speedJ(qd, self.contract.accel(cmd), float(cmd.t)):  # t = 0: until the next
            self._error("ur_rtde refused speedJ")
            self.moving = True  # unknown: stop whatever speed mode may still run
            self._stop(self.cfg.robot.protective_stop_decel)
            return
        self.moving = self.wrote = True
        self.contract.accepted(cmd, self.seq)

    def _stop(self, a: float) -> None:
        if not self.moving:
            return
        if self.control.speedStop(min(a, self.cfg.robot.accel_max)):
            self.moving, self.wrote = False, True
        else:  # retried next tick; a UR that stopped itself (or its program) has no speed mode to stop
            self._error("ur_rtde refused speedStop")
            self.moving = self._ur_running()

    def _error(self, text: str) -> None:
        self.counters.control_errors += 1
        self.counters.last_error = text

    # -- one tick ---------------------------------------------------------------------------------
    def tick(self, cmd: SpeedJ | None, enabled: bool, veto: bool) -> RobotState:
        """Read the UR, apply what arrived under the same gates as RtdeCore, kick the watchdog."""
        self.reading = r = self._read()
        self.t, self.wrote = r.timestamp, False
        if not self._ur_running() and not self.protective:
            self.counters.ur_stops += 1
            self.latch.latch(self.t)
        if veto or self.protective:
            self.protective_stop()
        if cmd is not None:
            if enabled and not self.protective and r.robot_mode == ROBOT_MODE_RUNNING:
                self._speedj(cmd)
            else:
                self.counters.ignored += 1
        if not enabled:
            self._stop(self.cfg.robot.protective_stop_decel)
        self._watchdog()
        if not self.wrote and r.codes.runtime_state == RUNTIME_PLAYING and not self.control.kickWatchdog():
            self._error("ur_rtde refused kickWatchdog")
        self.seq += 1
        return self.state()

    def _ur_running(self) -> bool:
        """The UR itself lets the arm move: a moving safety mode, and ur_rtde's program running."""
        codes = self.reading.codes
        return codes.safety_mode in MOVING_SAFETY_MODES and codes.runtime_state == RUNTIME_PLAYING

    def _watchdog(self) -> None:
        stop, starved = self.contract.due_stop(self.seq)
        if self.moving and stop:
            self.counters.watchdog_stops += int(starved)  # an expired t is a normal end
            self._stop(self.cfg.robot.protective_stop_decel)

    def _read(self) -> UrReading:
        """One consistent sample: the getters are re-read if a new RTDE packet landed in between."""
        rx = self.receive
        if not (rx.isConnected() and self.control.isConnected()):
            raise UrConnectionError("lost the RTDE connection to the UR")
        for _ in range(3):
            ts = rx.getTimestamp()
            vec = [
                np.asarray(f(), dtype=float)
                for f in (
                    rx.getActualQ,
                    rx.getActualQd,
                    rx.getActualTCPPose,
                    rx.getActualTCPSpeed,
                    rx.getActualTCPForce,
                )
            ]
            mode = int(rx.getRobotMode())
            codes = SafetyCodes(
                int(rx.getSafetyMode()), int(rx.getSafetyStatusBits()), int(rx.getRuntimeState())
            )
            if rx.getTimestamp() == ts:
                break
        return UrReading(float(ts), *vec, mode, codes)

    def state(self) -> RobotState:
        """The UR's own codes; while only our latch holds (the UR itself fine), a protective stop."""
        r = self.reading
        return robot_state(r.timestamp, self.seq, r.q, r.qd, r.pose, r.speed, r.force, r.robot_mode, r.codes,
                           latched=self.protective)  # fmt: skip

    def close(self) -> None:
        """Best effort: stop, end the control script, disconnect both interfaces."""
        for call in (
            lambda: self.control.speedStop(self.cfg.robot.protective_stop_decel),
            self.control.stopScript,
            self.control.disconnect,
            self.receive.disconnect,
            *([self.dashboard.disconnect] if self.dashboard is not None else []),
        ):
            with contextlib.suppress(RuntimeError, OSError):
                call()


# -- connecting -------------------------------------------------------------------------------------
def probe_rtde(host: str, port: int = RTDE_PORT, timeout_s: float = 2.0) -> None:
    """A bounded RTDE handshake ('V', protocol 2): ur_rtde's own constructor can block indefinitely."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            s.settimeout(timeout_s)
            s.sendall(struct.pack(">HBH", 5, ord("V"), 2))
            reply = b""
            while len(reply) < 4:
                chunk = s.recv(4 - len(reply))
                if not chunk:
                    break
                reply += chunk
    except TimeoutError:
        raise UrConnectionError(
            f"no RTDE answer from {host}:{port} within {timeout_s} s: check robot.ur_host, the network "
            "and that the controller is on"
        ) from None
    except OSError as exc:
        raise UrConnectionError(f"cannot reach the UR's RTDE interface at {host}:{port}: {exc}") from None
    if reply != struct.pack(">HBB", 4, ord("V"), 1):
        raise UrConnectionError(f"{host}:{port} is not a UR RTDE interface (handshake reply {reply!r})")


def probe_tcp(host: str, port: int, timeout_s: float = 2.0) -> None:
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise UrConnectionError(f"cannot reach {host}:{port} within {timeout_s} s: {exc}") from None


def _ur_rtde_receive(host: str, frequency: float, variables: Sequence[str]) -> Any:
    import rtde_receive

    return rtde_receive.RTDEReceiveInterface(host, frequency, list(variables))


def _ur_rtde_control(host: str, frequency: float) -> Any:
    import rtde_control

    return rtde_control.RTDEControlInterface(host, frequency)


def _ur_rtde_dashboard(host: str) -> Any:
    import dashboard_client

    dashboard = dashboard_client.DashboardClient(host)
    dashboard.connect()
    return dashboard


def connect(
    cfg: Config,
    host: str | None = None,
    *,
    timeout_s: float = 2.0,
    rtde_port: int = RTDE_PORT,
    control_ports: Sequence[int] = (DASHBOARD_PORT, SCRIPT_PORT),
    receive_factory: Callable[[str, float, Sequence[str]], Any] = _ur_rtde_receive,
    control_factory: Callable[[str, float], Any] = _ur_rtde_control,
    dashboard_factory: Callable[[str], Any] | None = _ur_rtde_dashboard,
) -> UrAdapter:
    """Probe the UR with bounded timeouts, then build ur_rtde's interfaces and the adapter.

    Raises UrConnectionError with the address in the message instead of hanging.
    """
    host = host or cfg.robot.ur_host
    if not host:
        raise UrConnectionError("no UR address: set robot.ur_host")
    probe_rtde(host, rtde_port, timeout_s)
    for port in control_ports:
        probe_tcp(host, port, timeout_s)
    try:
        receive = receive_factory(host, RTDE_HZ, RECEIVE_VARIABLES)
    except RuntimeError as exc:
        raise UrConnectionError(f"ur_rtde could not open the receive interface at {host}: {exc}") from exc
    try:
        control = control_factory(host, RTDE_HZ)
    except RuntimeError as exc:
        receive.disconnect()
        raise UrConnectionError(f"ur_rtde could not open the control interface at {host}: {exc}") from exc
    try:
        dashboard = dashboard_factory(host) if dashboard_factory is not None else None
    except RuntimeError as exc:
        control.disconnect()
        receive.disconnect()
        raise UrConnectionError(f"ur_rtde could not open the dashboard at {host}: {exc}") from exc
    return UrAdapter(control, receive, cfg, dashboard)
