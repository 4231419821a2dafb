"""F/T over CAN through python-can's slcan interface and the emulated SLCAN adapter on 127.0.0.1."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from upaa.common.wire.can_frames import FORCE_LSB_N, TORQUE_LSB_NM
from upaa.services.controller.ft_source import CanFtSource
from upaa.services.robot.sim.ft_can_sensor import FtCanDevice

pytestmark = [pytest.mark.integration, pytest.mark.filterwarnings("error")]
HALF_LSB = np.array([FORCE_LSB_N] * 3 + [TORQUE_LSB_NM] * 3) / 2
DT = 0.002
OUR_THREADS = ("slcan-", "ft-can-sensor")


def _ours() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith(OUR_THREADS)]


@pytest.fixture
def rig() -> Iterator[tuple[FtCanDevice, CanFtSource]]:
    device = FtCanDevice(port=0)
    try:
        # a generous bounded wait: these tests check delivery and staleness, not speed (that is a benchmark)
        source = CanFtSource("slcan", device.url, bitrate=1_000_000, timeout_ms=20.0, wait_ms=250.0)
        try:
            yield device, source
        finally:
            source.close()
    finally:
        device.close()
    assert _ours() == []


def _cycle(device: FtCanDevice, source: CanFtSource, k: int, w: np.ndarray) -> np.ndarray | None:
    device.set_wrench(w)
    source.request()
    return source.read(k * DT)


def test_500_sync_cycles_deliver_every_wrench_in_order(rig):
    device, source = rig
    assert device.url == f"socket://127.0.0.1:{device.port}" and device.port > 0
    rng = np.random.default_rng(8)
    wrenches = np.hstack([rng.uniform(-300, 300, (500, 3)), rng.uniform(-30, 30, (500, 3))])
    rtt_us = []
    for k, w in enumerate(wrenches):
        t0 = time.perf_counter()
        got = _cycle(device, source, k, w)
        rtt_us.append((time.perf_counter() - t0) * 1e6)
        assert got is not None, f"no answer at cycle {k}"
        assert np.all(np.abs(got - w) <= HALF_LSB), (k, got, w)
        assert source.last.counter == k % 256
    stats = source.stats
    assert stats.accepted == 500 and not any(stats.rejected.values())
    assert (stats.timeouts, stats.late, stats.bus_errors) == (0, 0, 0)
    assert device.sensor.syncs == 500 and device.server.bad_lines == 0
    p50, p99, worst = np.percentile(rtt_us, [50, 99, 100])
    print(f"\nSYNC->wrench over slcan socket://: p50 {p50:.0f} us, p99 {p99:.0f} us, max {worst:.0f} us")


def test_silent_sensor_goes_stale_after_the_timeout_and_recovers(rig):
    device, source = rig
    w = np.array([10.0, -20.0, 30.0, 1.0, -2.0, 3.0])
    for k in range(20):
        assert _cycle(device, source, k, w) is not None
    device.sensor.answering = False
    k = 20
    while not source.stale(k * DT):
        assert _cycle(device, source, k, w) is None
        k += 1
    assert 10 <= k - 19 <= 11  # 20 ms at 2 ms per tick
    device.sensor.answering = True
    got = _cycle(device, source, k, w + 1.0)
    assert got is not None and np.all(np.abs(got - (w + 1.0)) <= HALF_LSB) and not source.stale(k * DT)
    assert source.stats.late == 0 and not any(source.stats.rejected.values())


@pytest.mark.parametrize("pull", ["close_server", "drop_client"])
def test_pulled_adapter_goes_stale_and_the_source_survives(rig, pull):
    device, source = rig
    w = np.array([5.0, 0.0, -5.0, 0.0, 0.5, 0.0])
    for k in range(20):
        assert _cycle(device, source, k, w) is not None
    if pull == "close_server":
        device.close()
    else:
        device.server.disconnect()
    k, t0 = 20, time.monotonic()
    while not source.stale(k * DT):
        assert _cycle(device, source, k, w) is None
        k += 1
    assert 10 <= k - 19 <= 11 and time.monotonic() - t0 < 1.0
    assert source.stats.bus_errors > 0
    for j in range(k, k + 5):  # keeps failing quietly
        assert _cycle(device, source, j, w) is None and source.stale(j * DT)
    source.close()
    source.close()
