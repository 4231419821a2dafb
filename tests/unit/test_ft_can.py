"""F/T over CAN: codec round trips and bounds, every bad-frame class, sensor and source on a virtual bus."""

from __future__ import annotations

import itertools
import math
import struct
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from upaa.common.config import FtConfig
from upaa.common.wire import can_frames as ft_can
from upaa.common.wire.can_frames import FORCE_LSB_N, INT16_MAX, TORQUE_LSB_NM, FtCanDecoder, Reject
from upaa.common.wire.messages import RobotState
from upaa.services.controller.ft_source import CanFtSource, RtdeFtSource, make_ft_source
from upaa.services.robot.sim.ft_can_sensor import FtCanSensor

F_MAX, T_MAX = INT16_MAX * FORCE_LSB_N, INT16_MAX * TORQUE_LSB_NM
FORCE = st.floats(-F_MAX, F_MAX)
TORQUE = st.floats(-T_MAX, T_MAX)
WRENCH = st.tuples(FORCE, FORCE, FORCE, TORQUE, TORQUE, TORQUE)
LSB = (FORCE_LSB_N,) * 3 + (TORQUE_LSB_NM,) * 3
_ts = itertools.count()


def ts() -> float:
    """An ever-increasing timestamp, shared by all tests."""
    return float(next(_ts))


def feed_pair(dec: FtCanDecoder, frames) -> ft_can.FtSample | None:
    out = None
    for f in frames:
        out = dec.feed(f.arbitration_id, f.data, ts())
    return out


def only(dec: FtCanDecoder, reason: Reject, n: int = 1) -> None:
    assert dec.rejected == {r: (n if r is reason else 0) for r in Reject}


@given(WRENCH, st.integers(0, 255), st.integers(1, 127))
def test_round_trip_within_half_an_lsb(w, counter, node):
    f1, f2 = ft_can.encode_wrench(w, counter, 0, node)
    assert (f1.arbitration_id, f2.arbitration_id) == (0x180 + node, 0x280 + node)
    assert len(f1.data) == len(f2.data) == 8
    s = feed_pair(FtCanDecoder(node), (f1, f2))
    assert s is not None and s.counter == counter and s.status == (0, 0)
    for got, true, lsb in zip(s.wrench, w, LSB, strict=True):
        assert abs(got - true) <= lsb / 2
    assert feed_pair(FtCanDecoder(node), ft_can.encode_wrench(s.wrench, counter, 0, node)).wrench == s.wrench


@given(st.lists(st.integers(-32768, 32767), min_size=6, max_size=6))
def test_grid_values_survive_bit_for_bit(counts):
    w = tuple(c * lsb for c, lsb in zip(counts, LSB, strict=True))
    assert feed_pair(FtCanDecoder(), ft_can.encode_wrench(w, 7)).wrench == w


@given(st.integers(0, 5), st.floats(1.01, 1e6), st.sampled_from([-1.0, 1.0]))
def test_saturation_clips_and_flags_the_axis(axis, factor, sign):
    w = [1.0, -2.0, 3.0, 0.1, -0.2, 0.3]
    limit = (F_MAX if axis < 3 else T_MAX) + LSB[axis]
    w[axis] = sign * limit * factor
    s = feed_pair(FtCanDecoder(), ft_can.encode_wrench(w, 0))
    assert s is not None and s.saturated == tuple(i == axis for i in range(6))
    edge = INT16_MAX if sign > 0 else -32768
    assert s.wrench[axis] == edge * LSB[axis]
    assert all(abs(s.wrench[i] - w[i]) <= LSB[i] / 2 for i in range(6) if i != axis)


def test_frame_layout_is_little_endian_int16_counter_status():
    f1, f2 = ft_can.encode_wrench([1.0, -1.0, 0.5, 0.001, 0, -0.002], 0x1AB, ft_can.STATUS_FAULT, 3)
    assert f1 == (0x183, struct.pack("<hhhBB", 64, -64, 32, 0xAB, 0x80))
    assert f2 == (0x283, struct.pack("<hhhBB", 1, 0, -2, 0xAB, 0x80))
    assert ft_can.SYNC == (0x080, b"") and ft_can.is_sync(0x080, b"") and not ft_can.is_sync(0x080, b"\0")


def test_encode_rejects_bad_arguments():
    with pytest.raises(ValueError):
        ft_can.encode_wrench([0.0] * 5, 0)
    with pytest.raises(ValueError):
        ft_can.encode_wrench([0.0] * 6, 0, node_id=128)


def test_consecutive_pairs_and_counter_wrap():
    dec = FtCanDecoder()
    got = [feed_pair(dec, ft_can.encode_wrench([0.01 * c] * 6, c % 256)) for c in range(250, 262)]
    assert [s.counter for s in got] == [c % 256 for c in range(250, 262)]
    assert dec.accepted == 12 and not any(dec.rejected.values())


def test_wrong_dlc_rejected_and_counted():
    dec = FtCanDecoder()
    f1, f2 = ft_can.encode_wrench([1.0] * 6, 0)
    assert dec.feed(f1.arbitration_id, f1.data[:7], ts()) is None
    only(dec, Reject.DLC)
    assert dec.feed(f2.arbitration_id, f2.data + b"\0", ts()) is None
    only(dec, Reject.DLC, 2)
    assert feed_pair(dec, ft_can.encode_wrench([1.0] * 6, 1)) is not None


def test_unknown_id_rejected_and_counted():
    dec = FtCanDecoder(node_id=1)
    other = ft_can.encode_wrench([1.0] * 6, 0, node_id=2)
    assert feed_pair(dec, other) is None
    dec.feed(0x080, b"", ts())  # a SYNC seen from the bus
    dec.feed(0x181, bytes(8), ts(), extended=True)
    only(dec, Reject.UNKNOWN_ID, 4)


def test_counter_jump_rejected_counted_then_resynced():
    dec = FtCanDecoder()
    assert feed_pair(dec, ft_can.encode_wrench([0.0] * 6, 10)) is not None
    assert feed_pair(dec, ft_can.encode_wrench([0.0] * 6, 12)) is None  # 11 lost
    only(dec, Reject.COUNTER_JUMP)
    assert feed_pair(dec, ft_can.encode_wrench([0.0] * 6, 13)).counter == 13
    assert feed_pair(dec, ft_can.encode_wrench([0.0] * 6, 13)) is None  # repeated
    only(dec, Reject.COUNTER_JUMP, 2)


def test_mismatched_counters_rejected_and_counted():
    dec = FtCanDecoder()
    a1, _ = ft_can.encode_wrench([1.0] * 6, 5)
    _, b2 = ft_can.encode_wrench([1.0] * 6, 6)
    assert feed_pair(dec, (a1, b2)) is None
    only(dec, Reject.COUNTER_MISMATCH)


def test_non_monotonic_timestamp_rejected_and_counted():
    dec = FtCanDecoder()
    f1, f2 = ft_can.encode_wrench([1.0] * 6, 0)
    dec.feed(*f1, 10.0)
    assert dec.feed(*f2, 9.999) is None
    only(dec, Reject.TIMESTAMP)
    assert dec.feed(*f2, 10.0) is not None  # equal timestamps are fine


def test_unpaired_and_fault_rejected_and_counted():
    dec = FtCanDecoder()
    f1, f2 = ft_can.encode_wrench([1.0] * 6, 0)
    dec.feed(*f2, 0.0)
    only(dec, Reject.UNPAIRED)
    dec.feed(*f1, 1.0)
    dec.feed(*f1, 2.0)
    only(dec, Reject.UNPAIRED, 2)
    assert feed_pair(FtCanDecoder(), ft_can.encode_wrench([1.0] * 6, 0, ft_can.STATUS_FAULT)) is None
    bad = FtCanDecoder()
    f1, f2 = ft_can.encode_wrench([math.nan, 0, 0, 0, 0, 0], 0)
    assert f1.data[7] & ft_can.STATUS_INVALID and feed_pair(bad, (f1, f2)) is None
    only(bad, Reject.FAULT)


def test_rtde_source_uses_actual_tcp_force():
    src = make_ft_source(FtConfig(source="rtde", timeout_ms=20.0))
    assert isinstance(src, RtdeFtSource) and src.stale(0.0)
    w = np.arange(6.0)
    src.request(RobotState(0.0, 0, *[np.zeros(6)] * 4, w))
    assert np.array_equal(src.read(0.0), w) and not src.stale(0.02)
    assert src.read(0.002) is None and src.stale(0.0201)


@pytest.fixture
def wire() -> Iterator[tuple[can.BusABC, str]]:
    """A unique virtual channel and the sensor-side bus on it."""
    channel = f"ft-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield bus, channel
    finally:
        bus.shutdown()


def test_sensor_and_source_on_a_virtual_bus(wire):
    bus, channel = wire
    sensor = FtCanSensor(bus, node_id=5)
    src = make_ft_source(
        FtConfig(source="can", can_interface="virtual", can_node_id=5, timeout_ms=20.0), channel=channel
    )
    try:
        for k in range(200):
            w = [0.5 * k, -k, 300.0, 0.01 * k, -29.0, 1e-3]
            sensor.set_wrench(w)
            src.request()
            got = src.read(0.002 * k)
            assert got is not None and np.all(np.abs(got - w) <= np.array(LSB) / 2)
            assert src.last.counter == k % 256 and not src.stale(0.002 * k)
        assert src.stats.accepted == 200 and src.stats.timeouts == 0 and sensor.syncs == 200
        sensor.answering = False
        k = 200
        while not src.stale(0.002 * k):
            src.request()
            assert src.read(0.002 * k) is None
            k += 1
        assert 10 <= k - 199 <= 11 and src.stats.timeouts == k - 200  # 20 ms = 10 ticks, +-1 rounding
    finally:
        sensor.close()
        src.close()


def test_answers_to_earlier_syncs_are_skipped_by_their_counter(wire):
    """The answer to tick 0 arrives after tick 1's SYNC: tick 1 skips it and reads its own; answers
    queued in a transport are never taken for the current tick's (a queue once held the wrench
    1.7 s behind the sensor, over the emulated SLCAN adapter, while the source counted as fresh)."""
    bus, channel = wire
    sensor = FtCanSensor(bus, start=False)
    src = CanFtSource("virtual", channel, timeout_ms=20.0, wait_ms=1.0)
    try:
        sensor.set_wrench([9.0] * 6)
        src.request()
        assert sensor.serve_once(1.0)
        assert np.array_equal(src.read(0.0), [9.0] * 6)  # the first answer sets the count
        src.request()
        assert src.read(0.002) is None  # nobody answered in time
        src.request()  # tick 2's SYNC goes out before tick 1's answer
        for k in (1, 2):
            sensor.set_wrench([float(k)] * 6)
            assert sensor.serve_once(1.0)
        assert np.array_equal(src.read(0.004), [2.0] * 6)  # its own, not tick 1's
        for k in range(3, 300):  # past the counter's wrap
            sensor.set_wrench([float(k % 30)] * 6)  # torques saturate at 32 Nm
            src.request()
            assert sensor.serve_once(1.0)
            assert np.array_equal(src.read(0.002 * k), [float(k % 30)] * 6), k
        s = src.stats
        assert (s.late, s.timeouts, s.accepted) == (1, 1, 300)
    finally:
        src.close()


def test_a_sensor_that_missed_a_sync_is_skipped_until_stale_then_counted_again(wire):
    """A SYNC the sensor never saw leaves its answers one behind the count: skipped (fail-safe: the
    source goes stale and the supervisor holds), then, stale, the next answer sets the count again."""
    bus, channel = wire
    sensor = FtCanSensor(bus, start=False)
    src = CanFtSource("virtual", channel, timeout_ms=20.0, wait_ms=1.0)
    try:
        src.request()
        assert sensor.serve_once(1.0) and src.read(0.0) is not None
        src.request()
        assert bus.recv(1.0) is not None  # SYNC 1 lost before the sensor saw it
        assert src.read(0.002) is None
        k = 2
        while not src.stale(0.002 * k):
            src.request()
            assert sensor.serve_once(1.0)
            assert src.read(0.002 * k) is None, k  # one behind: an earlier SYNC's, by the count
            k += 1
        assert 10 <= k - 1 <= 11  # 20 ms of ticks, +-1 rounding
        sensor.set_wrench([4.0] * 6)
        src.request()
        assert sensor.serve_once(1.0)
        assert np.array_equal(src.read(0.002 * k), [4.0] * 6)  # stale: counted again
        assert src.stats.late == k - 2
    finally:
        src.close()


def test_bad_frames_on_the_bus_are_counted_by_the_source(wire):
    bus, channel = wire
    src = CanFtSource("virtual", channel, timeout_ms=20.0, wait_ms=50.0)
    try:
        f1, f2 = ft_can.encode_wrench([3.0] * 6, 9)
        src.request()  # the answer after its SYNC: what came before it is drained as old
        for arb, data in [(0x181, f1.data[:6]), (0x7E5, b"\1"), (0x281, f2.data), f1, f2]:
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        assert np.array_equal(src.read(0.0), [3.0] * 6)
        rejected = src.stats.rejected
        assert (rejected["dlc"], rejected["unknown_id"], rejected["unpaired"]) == (1, 1, 1)
    finally:
        src.close()
