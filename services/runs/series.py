"""Every logged signal of a run, one pre-allocated row per tick, saved as NPZ."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from upaa.common.wire.messages import Limits, RobotState, Telemetry

VECTORS = ("x", "x_d", "xdot", "x_err", "eps", "w_ext", "w_bar", "kd", "kp", "w_ff", "p", "gamma",
           "gamma_star", "w_c_star")  # fmt: skip
SCALARS = ("t", "running", "alpha", "d", "drawn_j", "stored_j", "tank_energy_j", "applied_power_w", "vetoed")


class Series:
    """Columns of n_max rows; record() writes row k; data() returns the rows written so far."""

    def __init__(self, n_max: int, m: int = 3) -> None:
        self.n = 0
        self.cols: dict[str, np.ndarray] = {name: np.zeros((n_max, m)) for name in VECTORS}
        self.cols.update({name: np.zeros(n_max) for name in SCALARS})
        for name in ("p_plus", "tcp", "tcp_speed", "box", "force"):
            self.cols[name] = np.zeros((n_max, 3))

    def record(self, tel: Telemetry, limits: Limits, state: RobotState, box_pos: np.ndarray) -> None:
        """Row for tick tel.seq: the telemetry, the limits it used, and the measured state."""
        k, c = self.n, self.cols
        for name in VECTORS:
            c[name][k] = getattr(tel, name)
        c["t"][k] = state.timestamp
        c["running"][k] = tel.running
        c["alpha"][k] = tel.alpha
        c["d"][k] = tel.d
        c["drawn_j"][k] = tel.drawn_j
        c["stored_j"][k] = tel.stored_j
        c["tank_energy_j"][k] = limits.tank_energy_j
        c["applied_power_w"][k] = float((tel.xdot * tel.gamma_star * tel.w_bar).sum())
        c["vetoed"][k] = limits.veto
        c["p_plus"][k] = limits.p_plus_w
        c["tcp"][k] = state.actual_TCP_pose[:3]
        c["tcp_speed"][k] = state.actual_TCP_speed[:3]
        c["force"][k] = state.actual_TCP_force[:3]
        c["box"][k] = box_pos
        self.n += 1

    def data(self) -> dict[str, np.ndarray]:
        return {name: col[: self.n] for name, col in self.cols.items()}


def save_npz(path: str | Path, data: dict[str, np.ndarray]) -> None:
    np.savez_compressed(path, **data)
