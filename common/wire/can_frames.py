"""CANopen-style F/T frames: SYNC, two int16 TPDOs with counter and status, and a validating decoder."""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

# Frame layout, IDs and scales: docs/ft_can.md.
SYNC_ID = 0x080
TPDO1_BASE = 0x180  # Fx, Fy, Fz
TPDO2_BASE = 0x280  # Tx, Ty, Tz
DLC = 8
FORCE_LSB_N = 1.0 / 64.0  # 0.015625 N per count: +-511.98 N
TORQUE_LSB_NM = 1.0 / 1024.0  # ~0.000977 Nm per count: +-31.999 Nm
INT16_MIN, INT16_MAX = -32768, 32767
STATUS_SAT_MASK = 0x07  # bit i: axis i of this frame was clipped to the int16 range
STATUS_INVALID = 0x40  # a value was not finite and was sent as 0
STATUS_FAULT = 0x80  # the sensor reports a fault (overload, hardware)
_PAYLOAD = struct.Struct("<hhhBB")


class Frame(NamedTuple):
    arbitration_id: int
    data: bytes


class Tpdo(NamedTuple):
    """One decoded TPDO: which (1 forces, 2 torques), three values in N or Nm, counter, status."""

    index: int
    values: tuple[float, float, float]
    counter: int
    status: int


class Reject(StrEnum):
    DLC = "dlc"
    UNKNOWN_ID = "unknown_id"
    COUNTER_JUMP = "counter_jump"
    COUNTER_MISMATCH = "counter_mismatch"
    TIMESTAMP = "timestamp"  # earlier than the previous frame's
    UNPAIRED = "unpaired"  # a TPDO whose partner was lost or rejected
    FAULT = "fault"  # STATUS_FAULT or STATUS_INVALID set


class FrameError(ValueError):
    def __init__(self, reason: Reject, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class FtSample:
    """A complete wrench from one TPDO pair; timestamp is the second frame's."""

    wrench: tuple[float, float, float, float, float, float]  # Fx, Fy, Fz [N], Tx, Ty, Tz [Nm]
    counter: int
    status: tuple[int, int]  # TPDO1's, TPDO2's
    timestamp: float

    @property
    def saturated(self) -> tuple[bool, ...]:
        return tuple(bool(s & (1 << i)) for s in self.status for i in range(3))


SYNC = Frame(SYNC_ID, b"")


def is_sync(arbitration_id: int, data: bytes) -> bool:
    return arbitration_id == SYNC_ID and len(data) == 0


def _quantize(values: Sequence[float], lsb: float) -> tuple[list[int], int]:
    counts, status = [], 0
    for i, v in enumerate(values):
        if not math.isfinite(v):
            counts.append(0)
            status |= STATUS_INVALID
            continue
        n = round(v / lsb)
        if not INT16_MIN <= n <= INT16_MAX:
            n = min(max(n, INT16_MIN), INT16_MAX)
            status |= 1 << i
        counts.append(n)
    return counts, status


def encode_wrench(
    wrench6: Sequence[float], counter: int, status: int = 0, node_id: int = 1
) -> tuple[Frame, Frame]:
    """(TPDO1, TPDO2) for a wrench; status bits are ORed with the computed saturation/invalid bits."""
    if len(wrench6) != 6:
        raise ValueError(f"wrench6 must have 6 values, got {len(wrench6)}")
    if not 1 <= node_id <= 127:
        raise ValueError(f"node_id must be in [1, 127], got {node_id}")
    c, base = counter & 0xFF, status & ~STATUS_SAT_MASK & 0xFF
    frames = []
    for cob, lsb, part in ((TPDO1_BASE, FORCE_LSB_N, wrench6[:3]), (TPDO2_BASE, TORQUE_LSB_NM, wrench6[3:])):
        counts, bits = _quantize([float(v) for v in part], lsb)
        frames.append(Frame(cob + node_id, _PAYLOAD.pack(*counts, c, base | bits)))
    return frames[0], frames[1]


def decode_frame(arbitration_id: int, data: bytes, node_id: int = 1) -> Tpdo:
    """One TPDO of node_id, or FrameError(UNKNOWN_ID | DLC)."""
    if arbitration_id == TPDO1_BASE + node_id:
        index, lsb = 1, FORCE_LSB_N
    elif arbitration_id == TPDO2_BASE + node_id:
        index, lsb = 2, TORQUE_LSB_NM
    else:
        raise FrameError(Reject.UNKNOWN_ID, f"0x{arbitration_id:03X}")
    if len(data) != DLC:
        raise FrameError(Reject.DLC, f"0x{arbitration_id:03X} has {len(data)} bytes")
    a, b, c, counter, status = _PAYLOAD.unpack(bytes(data))
    return Tpdo(index, (a * lsb, b * lsb, c * lsb), counter, status)


class FtCanDecoder:
    """Pairs TPDO1+TPDO2 into FtSamples, rejecting and counting every bad frame by Reject reason.

    A pair's counter must be the previous accepted (or jumped) pair's + 1 mod 256; after a jump the
    decoder re-synchronises on the new counter, so one lost answer costs one rejected pair.
    """

    def __init__(self, node_id: int = 1) -> None:
        self.node_id = node_id
        self.rejected: dict[Reject, int] = dict.fromkeys(Reject, 0)
        self.accepted = 0
        self.last_reject: FrameError | None = None
        self._pending: Tpdo | None = None
        self._last_counter: int | None = None
        self._last_ts: float | None = None

    def _reject(self, reason: Reject, detail: str) -> None:
        self.rejected[reason] += 1
        self.last_reject = FrameError(reason, detail)

    def feed(
        self, arbitration_id: int, data: bytes, timestamp: float, extended: bool = False
    ) -> FtSample | None:
        """Take one received frame; return a sample when it completes a valid pair."""
        if self._last_ts is not None and timestamp < self._last_ts:
            self._reject(Reject.TIMESTAMP, f"{timestamp} < {self._last_ts}")
            return None
        self._last_ts = timestamp
        if extended:
            self._reject(Reject.UNKNOWN_ID, f"extended 0x{arbitration_id:08X}")
            return None
        try:
            tpdo = decode_frame(arbitration_id, data, self.node_id)
        except FrameError as exc:
            self._reject(exc.reason, str(exc))
            return None
        if tpdo.index == 1:
            if self._pending is not None:
                self._reject(Reject.UNPAIRED, f"TPDO1 {self._pending.counter} had no TPDO2")
            self._pending = tpdo
            return None
        first, self._pending = self._pending, None
        if first is None:
            self._reject(Reject.UNPAIRED, f"TPDO2 {tpdo.counter} had no TPDO1")
            return None
        if first.counter != tpdo.counter:
            self._reject(Reject.COUNTER_MISMATCH, f"TPDO1 {first.counter} vs TPDO2 {tpdo.counter}")
            return None
        previous, self._last_counter = self._last_counter, tpdo.counter
        if previous is not None and tpdo.counter != (previous + 1) % 256:
            self._reject(Reject.COUNTER_JUMP, f"{previous} -> {tpdo.counter}")
            return None
        if (first.status | tpdo.status) & (STATUS_FAULT | STATUS_INVALID):
            self._reject(Reject.FAULT, f"status 0x{first.status:02X} 0x{tpdo.status:02X}")
            return None
        self.accepted += 1
        return FtSample((*first.values, *tpdo.values), tpdo.counter, (first.status, tpdo.status), timestamp)
