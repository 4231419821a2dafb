"""Every logged signal of a run, one pre-allocated row per tick, saved as NPZ."""

from __future__ import annotations

import operator
from pathlib import Path

import numpy as np

from upaa.common.wire.messages import Limits, RobotState, Telemetry

VECTORS = ("x", "x_d", "xdot", "x_err", "eps", "w_ext", "w_bar", "kd", "kp", "w_ff", "p", "gamma",
           "gamma_star", "w_c_star")  # fmt: skip
SCALARS = ("t", "running", "alpha", "d", "drawn_j", "stored_j", "tank_energy_j", "applied_power_w", "vetoed")
# after the telemetry's vectors: (column, values recorded, values kept: the position, not the rotation)
MEASURED = (("p_plus", 3, 3), ("tcp", 6, 3), ("tcp_speed", 6, 3), ("box", 3, 3), ("force", 6, 3))
_TELEMETRY_VECTORS = operator.itemgetter(*(Telemetry._fields.index(name) for name in VECTORS))


class Series:
    """Columns of n_max rows; record() writes row k; data() returns the rows written so far.

    A tick's vectors go into one row of one buffer with one np.concatenate, its scalars into another
    with one assignment (a column at a time cost twice as much); data() cuts the columns out."""

    def __init__(self, n_max: int, m: int = 3) -> None:
        self.n = 0
        columns = [(name, m, m) for name in VECTORS] + list(MEASURED)
        starts = np.cumsum([0] + [width for _, width, _ in columns]).tolist()
        self._vectors = np.zeros((n_max, starts[-1]))
        self._scalars = np.zeros((n_max, len(SCALARS)))
        self._spans = {name: (a, a + keep) for (name, _, keep), a in zip(columns, starts[:-1], strict=True)}

    def record(self, tel: Telemetry, limits: Limits, state: RobotState, box_pos: np.ndarray) -> None:
        """Row for tick tel.seq: the telemetry, the limits it used, and the measured state."""
        k = self.n
        np.concatenate(
            (*_TELEMETRY_VECTORS(tel), limits.p_plus_w, state.actual_TCP_pose, state.actual_TCP_speed,
             box_pos, state.actual_TCP_force),
            out=self._vectors[k],
        )  # fmt: skip
        self._scalars[k] = (state.timestamp, tel.running, tel.alpha, tel.d, tel.drawn_j, tel.stored_j,
                            limits.tank_energy_j, 0.0, limits.veto)  # fmt: skip
        self.n += 1

    def data(self) -> dict[str, np.ndarray]:
        """Each column as its own contiguous array (a copy), rows 0 .. n-1."""
        n, spans = self.n, self._spans
        out = {name: np.ascontiguousarray(self._vectors[:n, slice(*spans[name])]) for name in VECTORS}
        out.update({name: self._scalars[:n, i].copy() for i, name in enumerate(SCALARS)})
        # summed per row in index order, as a tick's 3-vector sum would be, bit for bit
        out["applied_power_w"] = (out["xdot"] * out["gamma_star"] * out["w_bar"]).sum(axis=1)
        out.update(
            {name: np.ascontiguousarray(self._vectors[:n, slice(*spans[name])]) for name, _, _ in MEASURED}
        )
        return out


def save_npz(path: str | Path, data: dict[str, np.ndarray]) -> None:
    np.savez_compressed(path, **data)
