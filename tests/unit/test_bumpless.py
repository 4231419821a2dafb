"""Live parameter changes mid-push, bumpless: the per-tick deltas of w_c_star and speedj, with and without
the ramp. In process on the point mass (lockstep runs the same cores, bit for bit:
tests/integration/test_params_system.py).
Three changes, each 2 s apart in a 10 s push: the adaptation gains of eq. (23), task.speed, and p_max
below the p_plus of the moment. The figures of one run: docs/operating.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from upaa.common.config import load_config
from upaa.common.params import BOUND_S
from upaa.services.controller.core import ControllerCore
from upaa.services.runs.inprocess import run_inprocess

DT, AXIS, SECOND = 0.002, 1, 500
CHANGES = {  # tick: --param-at items (RUNNING from tick 52)
    "gains": (1552, ["controller.beta_p=[0, 160, 0, 0, 0, 0]", "controller.gamma_p=[0, 16, 0, 0, 0, 0]"]),
    "speed": (2552, ["task.speed=0.13"]),
    "p_max": (3552, ["controller.p_max=0.8"]),
}


def run(ramp_s: float):
    specs = [f"{tick}:{item}" for tick, items in CHANGES.values() for item in items]
    sets = ['robot.env="pointmass"', "task.distance=1.0", f"live.ramp_s={ramp_s}",
            f"scenario.params_at={json.dumps(specs)}"]  # fmt: skip
    qd = []
    step = ControllerCore.step

    def recording(self, *args, **kwargs):  # the real step; its speedj kept (the series has no speedj)
        out = step(self, *args, **kwargs)
        qd.append(out.speedj.qd.copy())
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ControllerCore, "step", recording)
        result = run_inprocess(load_config(overrides=sets, controller="upaa"))
    assert not result.summary["vetoed"]
    d = result.series
    return d, np.abs(np.diff(d["w_c_star"][:, AXIS])), np.max(np.abs(np.diff(np.array(qd), axis=0)), axis=1)


def around(deltas: np.ndarray, tick: int) -> tuple[float, float]:
    """(largest per-tick delta in the second before tick, largest in the second from it)."""
    return float(deltas[tick - SECOND : tick].max()), float(deltas[tick : tick + SECOND].max())


@pytest.fixture(scope="module")
def runs():
    return {ramp: run(ramp) for ramp in (0.5, 0.0)}


def test_the_changes_took_effect(runs):
    d, _, _ = runs[0.5]
    k = CHANGES["speed"][0]
    v = np.diff(d["x_d"][:, AXIS]) / DT
    assert v[k - 10] == pytest.approx(0.1) and v[k + SECOND] == pytest.approx(0.13)  # ramped to the new speed
    k = CHANGES["p_max"][0]
    assert d["p_plus"][k, AXIS] > 1.0 and np.all(d["p_plus"][k + SECOND :, AXIS] <= 0.8)  # it bound, then 0.8
    assert np.all(np.diff(d["p_plus"][k : k + SECOND, AXIS]) <= 0.0)  # down, never up, while it falls
    assert np.max(d["kp"][:, AXIS]) > 100.0  # the gains adapt Kp


def test_with_the_ramp_no_change_bumps_beyond_the_second_before_or_its_bound(runs):
    d, dw, dq = runs[0.5]
    for name in ("gains", "speed"):  # eq. (23)'s gains are rates: Kp and w_ff stay continuous
        k = CHANGES[name][0]
        assert around(dw, k)[1] <= around(dw, k)[0] * 1.5 and around(dq, k)[1] <= around(dq, k)[0] * 1.5, name
    # p_max: while the valve binds, w_c* = p_plus / xdot (eqs. 19, 21), so a bound falling linearly by
    # dp over BOUND_S moves w_c* by dp dt / (BOUND_S |xdot|) a tick; twice that is the bound asserted.
    k = CHANGES["p_max"][0]
    dp, xdot = d["p_plus"][k, AXIS] - 0.8, float(np.min(np.abs(d["xdot"][k : k + SECOND, AXIS])))
    assert xdot > 0.05  # the push goes on while p_plus falls
    assert around(dw, k)[1] <= max(around(dw, k)[0], 2.0 * dp * DT / (BOUND_S * xdot))
    assert around(dq, k)[1] <= 1e-3  # m/s a tick: 0.5 m/s^2, a fortieth of speedj's 20 rad/s^2


def test_without_the_ramp_p_max_bumps_and_the_ramp_removes_it(runs):
    _, dw_ramp, dq_ramp = runs[0.5]
    _, dw_step, dq_step = runs[0.0]
    k = CHANGES["p_max"][0]
    assert around(dw_step, k)[1] > 50.0 * around(dw_ramp, k)[1]  # a step of the bound is a step of w_c*
    assert around(dq_step, k)[1] > 3.0 * around(dq_ramp, k)[1]
