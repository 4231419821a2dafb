"""The run's recorded series: every column holds, bit for bit, what each tick's messages carried."""

from __future__ import annotations

import numpy as np

from upaa.common.wire.messages import Lifecycle, Limits, RobotState, Telemetry
from upaa.services.runs.series import MEASURED, SCALARS, VECTORS, Series

N = 400


def vector(rng: np.random.Generator, n: int) -> np.ndarray:
    """Values over many magnitudes, with signed zeros, NaN and infinities mixed in."""
    v = rng.normal(0.0, 1.0, n) * 10.0 ** rng.integers(-12, 12, n)
    u = rng.uniform(size=n)
    v[u < 0.05], v[(u >= 0.05) & (u < 0.1)] = 0.0, -0.0
    v[(u >= 0.1) & (u < 0.12)] = np.nan
    v[(u >= 0.12) & (u < 0.13)] = np.inf
    return v


def ticks(rng: np.random.Generator):
    for k in range(N):
        tel = Telemetry(
            k, k - 1, bool(k % 3), *(vector(rng, 3) for _ in range(12)), np.abs(vector(rng, 3)),
            np.abs(vector(rng, 3)), float(rng.uniform()), vector(rng, 3), *map(float, vector(rng, 3)),
        )  # fmt: skip
        limits = Limits(k, np.abs(vector(rng, 3)), 1.0, 0.5, float(vector(rng, 1)[0]), Lifecycle.RUNNING,
                        veto=bool(k % 7 == 0))  # fmt: skip
        state = RobotState(0.002 * k, k, vector(rng, 6), vector(rng, 6), vector(rng, 6), vector(rng, 6),
                           vector(rng, 6))  # fmt: skip
        yield tel, limits, state, vector(rng, 3)


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@np.errstate(invalid="ignore")  # the rows mix in NaN and infinities on purpose
def test_every_column_holds_what_its_tick_carried_bit_for_bit():
    recorded = list(ticks(np.random.default_rng(3)))
    series = Series(N + 10)
    for tick in recorded:
        series.record(*tick)
    data = series.data()
    assert list(data) == [*VECTORS, *SCALARS, *(name for name, _, _ in MEASURED)]
    assert all(len(col) == N and col.flags.c_contiguous for col in data.values())
    for name in VECTORS:
        assert same(data[name], np.array([getattr(tel, name) for tel, _, _, _ in recorded])), name
    pick = {
        "p_plus": lambda t, lim, s, box: lim.p_plus_w,
        "tcp": lambda t, lim, s, box: s.actual_TCP_pose[:3],
        "tcp_speed": lambda t, lim, s, box: s.actual_TCP_speed[:3],
        "force": lambda t, lim, s, box: s.actual_TCP_force[:3],
        "box": lambda t, lim, s, box: box,
    }
    for name, f in pick.items():
        assert same(data[name], np.array([f(*tick) for tick in recorded])), name
    scalars = {
        "t": lambda t, lim, s: s.timestamp, "running": lambda t, lim, s: float(t.running),
        "alpha": lambda t, lim, s: t.alpha, "d": lambda t, lim, s: t.d,
        "drawn_j": lambda t, lim, s: t.drawn_j, "stored_j": lambda t, lim, s: t.stored_j,
        "tank_energy_j": lambda t, lim, s: lim.tank_energy_j,
        "vetoed": lambda t, lim, s: float(lim.veto),
        # the per-tick numpy form the series once computed a tick at a time
        "applied_power_w": lambda t, lim, s: float((t.xdot * t.gamma_star * t.w_bar).sum()),
    }  # fmt: skip
    for name, f in scalars.items():
        assert same(data[name], np.array([f(*tick[:3]) for tick in recorded])), name
    # the control: these rows do tell summation orders apart, so the power column's check has teeth
    terms = [(t.xdot * t.gamma_star * t.w_bar).tolist() for t, _, _, _ in recorded]
    reordered = np.array([(b + c) + a for a, b, c in terms])
    assert not same(reordered, data["applied_power_w"])


def test_data_returns_copies_and_only_the_rows_written():
    series = Series(50)
    for tick in list(ticks(np.random.default_rng(4)))[:5]:
        series.record(*tick)
    first = series.data()
    first["x"][:] = 123.0
    second = series.data()
    assert len(second["x"]) == 5 and not (second["x"] == 123.0).any()
