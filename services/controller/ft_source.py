"""The controller's F/T input: RTDE's actual_TCP_force or a CANopen-style sensor read with python-can."""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import can
import numpy as np
import serial

from upaa.common.config import FtConfig
from upaa.common.wire import can_frames as ft_can
from upaa.common.wire.messages import RobotState
from upaa.services.controller import protocol_bufsocket


def buffered_socket_url(url: str) -> str:
    """socket://HOST:PORT as bufsocket://HOST:PORT, pyserial's socket port with a receive buffer
    (protocol_bufsocket.py: python-can's slcan then costs two system calls per read, not two a byte)."""
    if __package__ not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(__package__)
    return protocol_bufsocket.SCHEME + url[len("socket") :]


class FtSource(Protocol):
    """Per tick: request(state) when state(k) arrives, then read(now_s); stale(now_s) for the checks.

    now_s is the robot's state timestamp in lockstep (staleness counts ticks) and a monotonic wall
    clock in realtime.
    """

    def request(self, state: RobotState | None = None) -> None: ...

    def read(self, now_s: float) -> np.ndarray | None: ...

    def stale(self, now_s: float) -> bool: ...

    def close(self) -> None: ...


class RtdeFtSource:
    """The wrench the robot reports in state.actual_TCP_force."""

    def __init__(self, timeout_ms: float) -> None:
        self.timeout_s = timeout_ms / 1000.0
        self._wrench: np.ndarray | None = None
        self._last_ok_s = -math.inf

    def request(self, state: RobotState | None = None) -> None:
        w = None if state is None else np.asarray(state.actual_TCP_force, dtype=float)
        ok = w is not None and w.shape == (6,) and all(map(math.isfinite, w.tolist()))
        self._wrench = w if ok else None

    def read(self, now_s: float) -> np.ndarray | None:
        w, self._wrench = self._wrench, None
        if w is not None:
            self._last_ok_s = now_s
        return w

    def stale(self, now_s: float) -> bool:
        return now_s - self._last_ok_s > self.timeout_s

    def close(self) -> None:
        pass


@dataclass(frozen=True, slots=True)
class CanFtStats:
    accepted: int
    rejected: dict[str, int]  # by ft_can.Reject reason
    timeouts: int  # read() found no answer to its SYNC within wait
    late: int  # answers to an earlier SYNC (by their counter), skipped
    bus_errors: int  # send/recv raised, or an error frame arrived


class CanFtSource:
    """SYNC out, TPDO pair back, over any python-can interface (socketcan, pcan, slcan, virtual...).

    request() sends SYNC; read() then waits at most wait_ms (default timeout_ms) of wall clock for
    the answer to that SYNC and returns it at once, so in lockstep each tick reads the answer to its
    own SYNC. The answer is told by its counter, which the sensor raises by one per answer: the first
    sample sets the count, and each SYNC after it expects the next counter. A sample with an earlier
    counter answers an earlier SYNC: read() skips it (counted as late) and reads on, so answers that
    queue up in a transport are consumed, never taken for the current tick's. One with a later
    counter (the sensor answered SYNCs this source did not send) resets the count. So does a stale
    source: a sensor that missed a SYNC answers one behind from then on, its answers are skipped for
    timeout_ms, and the supervisor holds meanwhile. Bus errors (an unplugged adapter) are counted,
    never raised; stale() then turns true.
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        bitrate: int = 1_000_000,
        timeout_ms: float = 20.0,
        node_id: int = 1,
        wait_ms: float | None = None,
        **bus_kwargs: Any,
    ) -> None:
        if interface == "slcan" and channel.startswith("socket://"):
            bus_kwargs.setdefault("sleep_after_open", 0.0)  # no USB device to settle
            channel = buffered_socket_url(channel)
        self.timeout_s = timeout_ms / 1000.0
        self.wait_s = self.timeout_s if wait_ms is None else wait_ms / 1000.0
        self.decoder = ft_can.FtCanDecoder(node_id)
        self.last: ft_can.FtSample | None = None
        self._timeouts = self._late = self._bus_errors = 0
        self._outstanding = False
        self._expected: int | None = None  # the counter of the answer to the newest SYNC
        self._last_ok_s = -math.inf
        self._sync = can.Message(arbitration_id=ft_can.SYNC_ID, data=b"", is_extended_id=False)
        self._bus: can.BusABC | None = can.Bus(
            interface=interface, channel=channel, bitrate=bitrate, **bus_kwargs
        )

    def _recv(self, timeout_s: float) -> tuple[bool, ft_can.FtSample | None]:
        """One frame through the decoder: (a frame arrived, the sample it completed)."""
        if self._bus is None:
            return False, None
        try:
            msg = self._bus.recv(timeout_s)
        except (can.CanError, OSError):
            self._bus_errors += 1
            return False, None
        if msg is None:
            return False, None
        if msg.is_error_frame:
            self._bus_errors += 1
            return True, None
        data = b"" if msg.is_remote_frame else bytes(msg.data)
        return True, self.decoder.feed(msg.arbitration_id, data, msg.timestamp, msg.is_extended_id)

    def request(self, state: RobotState | None = None) -> None:
        """Send this tick's SYNC (state is unused: the wrench comes from the wire)."""
        self._outstanding = False
        if self._bus is None:
            return
        try:
            self._bus.send(self._sync)
        except (can.CanError, OSError):
            self._bus_errors += 1
            return
        self._outstanding = True
        if self._expected is not None:
            self._expected = (self._expected + 1) % 256

    def read(self, now_s: float) -> np.ndarray | None:
        """The wrench answering the last SYNC [N, Nm], or None if none came within wait_s."""
        if not self._outstanding:
            return None
        if self.stale(now_s):
            self._expected = None  # the next answer sets the count again
        deadline = time.monotonic() + self.wait_s
        while True:
            errors = self._bus_errors
            arrived, sample = self._recv(max(deadline - time.monotonic(), 0.0))
            if sample is not None and self._answers_earlier_sync(sample):
                self._late += 1
            elif sample is not None:
                self._outstanding, self._expected = False, sample.counter
                self.last, self._last_ok_s = sample, now_s
                return np.array(sample.wrench)
            if (not arrived and self._bus_errors > errors) or time.monotonic() >= deadline:
                self._timeouts += 1
                return None

    def _answers_earlier_sync(self, sample: ft_can.FtSample) -> bool:
        """The sample's counter is behind the count (by less than half the counter's range)."""
        return self._expected is not None and 0 < (self._expected - sample.counter) % 256 < 128

    def stale(self, now_s: float) -> bool:
        """No valid sample for longer than timeout_ms (true before the first one)."""
        return now_s - self._last_ok_s > self.timeout_s

    @property
    def stats(self) -> CanFtStats:
        rejected = {str(k): v for k, v in self.decoder.rejected.items()}
        return CanFtStats(self.decoder.accepted, rejected, self._timeouts, self._late, self._bus_errors)

    def close(self) -> None:
        """Shut the bus down; never raises, even when the adapter is already gone."""
        bus, self._bus = self._bus, None
        if bus is None:
            return
        try:
            bus.shutdown()
        except (can.CanError, OSError):
            self._bus_errors += 1
        # slcan over socket:// with the peer gone: python-can's shutdown raises before it closes the
        # port, and pyserial's close skips socket.close() when shutdown() fails, so finish both here.
        port = getattr(bus, "serialPortOrig", None)
        sock = getattr(port, "_socket", None)
        if port is not None:
            with contextlib.suppress(OSError):
                port.close()
        if sock is not None:
            sock.close()


class HeldWrench:
    """The state as the controller reads it: the source's newest valid wrench (the last one while a
    sample is missing or non-finite), and whether the source is stale."""

    def __init__(self, source: FtSource) -> None:
        self.source = source
        self.wrench: np.ndarray | None = None

    def measured(self, state: RobotState, now_s: float) -> tuple[RobotState, bool]:
        self.source.request(state)
        wrench = self.source.read(now_s)
        if wrench is not None:
            self.wrench = wrench
        stale = self.source.stale(now_s) or self.wrench is None
        if stale or self.wrench is state.actual_TCP_force:  # the state's own wrench: nothing to replace
            return state, stale
        return state._replace(actual_TCP_force=self.wrench), stale


def make_ft_source(ft: FtConfig, channel: str | None = None, **bus_kwargs: Any) -> FtSource:
    """The source ft.source selects; channel overrides ft.can_channel (e.g. the stand-in's device.url)."""
    if ft.source == "rtde":
        return RtdeFtSource(ft.timeout_ms)
    chan = channel if channel is not None else ft.can_channel
    if not chan:
        raise ValueError("ft.source = 'can' needs ft.can_channel or the stand-in's adapter URL")
    return CanFtSource(ft.can_interface, chan, ft.can_bitrate, ft.timeout_ms, ft.can_node_id, **bus_kwargs)
