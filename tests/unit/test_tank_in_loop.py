"""The tank in the closed loop: the paper's push with a tank too small for it, and H + T over whole runs.

In process on the point mass (services/runs/inprocess.py): the real four cores, the shipped
configuration but for the tank's T(0). The paper's 1.57 m push draws about 12.5 J (docs/paper.md,
"Tank sizing"), so T(0) = 1.5 J runs dry within the first metre.
"""

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.common.tick import axes
from upaa.services.runs.inprocess import run_inprocess

SMALL_TANK_J = 1.5  # T- + alpha_band_j: alpha starts at 1 and shapes from the first joule drawn
STANDSTILL_M_S = 1e-3  # "stopped": the 1 mm/s the kill switch's TCP budget uses (docs/architecture.md)


def run(*sets):
    cfg = load_config(overrides=['robot.env="pointmass"', *sets], controller="upaa")
    return cfg, run_inprocess(cfg)


@pytest.fixture(scope="module")
def small():
    return run(f"tank.initial_j={SMALL_TANK_J}")


@pytest.fixture(scope="module")
def shipped():
    return run()


def box_speed(series) -> np.ndarray:
    return np.abs(np.gradient(series["box"][:, 1], series["t"]))


def test_a_tank_too_small_for_the_push_ends_at_its_floor_never_below_and_the_box_stops(small):
    cfg, res = small
    d, tank, sup = res.series, cfg.tank, cfg.supervisor
    assert res.summary["veto_reason"] == "" and not res.summary["vetoed"]  # no veto: the tank just runs dry
    energy = np.append(d["tank_energy_j"], res.summary["tank_min_j"])
    assert energy.min() >= tank.t_min_j - sup.energy_tolerance_j  # never below T-
    end_j = d["tank_energy_j"][-1]
    assert end_j < tank.t_min_j + 0.1 * tank.alpha_band_j  # at T-: deep in the alpha band
    # the series' T(k) is the tank after tick k - 1: all it had went into the draw, nothing more
    assert d["drawn_j"][-2] == pytest.approx(SMALL_TANK_J - end_j, abs=1e-9)
    last = d["t"] >= d["t"][-1] - 1.0
    assert box_speed(d)[last].max() < STANDSTILL_M_S  # the box has stopped
    assert res.summary["box_travel_m"] < 0.5 * cfg.task.distance  # well short of the task


def test_near_the_floor_alpha_shapes_the_draw(small):
    cfg, res = small
    d = res.series
    run_ = d["running"] > 0
    near = run_ & (d["tank_energy_j"] < cfg.tank.t_min_j + cfg.tank.alpha_band_j)
    assert np.count_nonzero(near) > 0.8 * np.count_nonzero(run_)
    assert np.all(d["alpha"][near] < 1.0) and d["alpha"][near].min() < 0.05
    inject = near[:, None] & (d["p"] > 0.0)
    # the controller applied alpha: Gamma* = alpha Gamma on every injecting axis (the cap never bound)
    np.testing.assert_allclose(
        d["gamma_star"][inject], (d["alpha"][:, None] * d["gamma"])[inject], rtol=1e-12
    )
    # and the tank paid for it: the draw each tick is dt * sum(Gamma* p) over injecting axes
    applied = np.where(d["p"] > 0.0, d["gamma_star"] * d["p"], 0.0).sum(axis=1)
    np.testing.assert_allclose(np.diff(d["drawn_j"]), cfg.robot.dt_s * applied[1:], rtol=1e-9, atol=1e-15)


def test_control_the_shipped_tank_keeps_alpha_at_one_and_the_box_moving(shipped, small):
    cfg, res = shipped
    d = res.series
    assert res.summary["veto_reason"] == ""
    assert np.all(d["alpha"] == 1.0) and d["tank_energy_j"].min() > cfg.tank.t_min_j + cfg.tank.alpha_band_j
    last = d["t"] >= d["t"][-1] - 1.0
    assert box_speed(d)[last].min() > 0.5 * cfg.task.speed  # still pushing at the end
    assert res.summary["box_travel_m"] > 1.5  # the paper's push done
    assert d["drawn_j"][-1] > 5 * SMALL_TANK_J  # the push needs several times the small tank


def energy_balance(cfg, series):
    """Per tick k (at its start): H + T, the port energy and Euler's residual, summed up to k.

    H = xdot^T M xdot / 2 (eq. 9): with the tank the storage is H + T (eq. 18), since the spring and
    feedforward in w_bar are paid for from T. Semi-implicit Euler changes H by exactly
    dt xdot.F + dt^2 |F|^2 / (2 M) per axis (F = w_c* + w_ext, common/law/admittance.py), so the
    second term is the integrator's residual, summed tick by tick: the tolerance of eq. (18).
    """
    mass, dt = axes(cfg.controller.mass_kg), cfg.robot.dt_s
    xdot, w_ext, force = series["xdot"], series["w_ext"], series["w_c_star"] + series["w_ext"]
    h = 0.5 * np.sum(mass * xdot**2, axis=1)
    stored = h + series["tank_energy_j"]
    port = np.concatenate([[0.0], np.cumsum(dt * np.sum(xdot * w_ext, axis=1))[:-1]])
    residual = np.concatenate([[0.0], np.cumsum(np.sum(dt**2 * force**2 / (2 * mass), axis=1))[:-1]])
    dissipated = np.concatenate([[0.0], np.cumsum(dt * series["d"])[:-1]])
    return stored - stored[0], port, residual, dissipated


@pytest.mark.parametrize("which", ["small", "shipped"])
def test_h_plus_t_never_exceeds_its_start_plus_the_port_energy(which, request):
    """Eq. (18) over a whole run: H + T - (H + T)(0) <= the energy in through the environment port."""
    cfg, res = request.getfixturevalue(which)
    growth, port, residual, dissipated = energy_balance(cfg, res.series)
    rounding = 1e-9 * (1.0 + np.abs(port) + cfg.tank.initial_j)  # float sums over ~10^4 ticks
    assert np.all(growth <= port + residual + rounding)
    assert residual[-1] < 1e-3 and port[-1] < 0.0  # the residual is small; the box took energy out
    # the control: with eta = 0, and phi = 1 (T far below T+) so that braking power returns to the
    # tank in full, the balance is an equality whose margin is the dissipation d
    assert cfg.controller.eta == 0.0 and np.all(res.series["tank_energy_j"] < cfg.tank.t_max_j - 1.0)
    np.testing.assert_allclose(growth, port + residual - dissipated, atol=1e-6)
