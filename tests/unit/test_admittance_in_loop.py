"""The real controller in the loop on MuJoCo: the sensed pushing force settles at mu m g."""

from __future__ import annotations

import numpy as np

from upaa.common.config import load_config
from upaa.services.runs.inprocess import run_inprocess

G = 9.81
MASS, MU = 2.0, 0.3


def test_the_measured_force_over_the_last_5_s_of_the_push_is_mu_m_g():
    sets = ['robot.env="mujoco"', 'scenario.name="pushing"', f"scenario.box_mass={MASS}",
            f"scenario.box_friction={MU}", "scenario.ft_noise_n=0.0"]  # fmt: skip
    res = run_inprocess(load_config(overrides=sets, controller="upaa"))
    d = res.series
    t, running = d["t"], d["running"] > 0
    assert res.summary["box_travel_m"] > 1.5  # the push was completed
    last = running & (t >= t[running][-1] - 5.0)
    assert np.count_nonzero(last) >= 2400  # 5 s at 500 Hz
    force_y = float(np.mean(d["force"][last, 1]))  # actual_TCP_force: the box pushes back, -Y
    assert abs(-force_y / (MU * MASS * G) - 1.0) < 0.10, force_y
