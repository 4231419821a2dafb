"""Tare and first-order low-pass filter for the F/T wrench (docs/paper.md, "Axes and the F/T sensor")."""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable


@register_jitable
def low_pass(y, u, tare, a: float) -> np.ndarray:
    """y(k) = y(k-1) + a ((u(k) - tare) - y(k-1)), per axis: one step of the tared, filtered wrench [N]."""
    out = np.empty(len(y))
    for i in range(len(y)):
        out[i] = y[i] + a * ((u[i] - tare[i]) - y[i])
    return out


class FtFilter:
    """Averages samples into the tare until frozen, then low-passes (sample - tare).

    y(k) = y(k-1) + a (u(k) - y(k-1)), a = 1 - exp(-2 pi f_c dt): a first-order low-pass with
    cut-off f_c [Hz], exact for a zero-order-held input. low_pass takes that step; the controller's
    compiled tick takes it on self.y (common/law/compiled.py).
    """

    def __init__(self, size: int, cutoff_hz: float, dt: float, tare_samples: int) -> None:
        self.set_cutoff(cutoff_hz, dt)
        self.tare_samples = tare_samples
        self._sum = np.zeros(size)
        self._count = 0
        self.tare = np.zeros(size)
        self.y = np.zeros(size)  # the filter state [N]
        self.frozen = False
        self._retare: list[np.ndarray] | None = None  # a re-tare's samples, while one is under way

    def add_tare_sample(self, u: np.ndarray) -> None:
        """Before running: the last tare_samples samples make the tare (a running mean)."""
        if self._count >= self.tare_samples:
            self._sum *= (self.tare_samples - 1) / self.tare_samples
            self._count = self.tare_samples - 1
        self._sum += u
        self._count += 1
        self.tare = self._sum / self._count

    def set_cutoff(self, cutoff_hz: float, dt: float) -> None:
        """The cut-off [Hz]; a change keeps the filter state, so the output stays continuous."""
        self.a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)

    def begin_retare(self) -> None:
        """Start a re-tare (`upaa tare`): the next tare_samples samples make the new tare."""
        self._retare = []

    @property
    def retaring(self) -> bool:
        return self._retare is not None

    def add_retare_sample(self, u: np.ndarray) -> bool:
        """One sample of a re-tare; True once the window is full and the new tare in place. The sensor
        now reads its tare, so the filter restarts from zero: a run resumed after it starts bumpless."""
        self._retare.append(u.copy())
        if len(self._retare) < self.tare_samples:
            return False
        tare = np.mean(self._retare, axis=0)
        self.y = np.zeros(len(self.y))
        self.tare, self._retare = tare, None
        return True

    def abort_retare(self) -> None:
        """A re-tare cut short (the run started): the old tare stays."""
        self._retare = None

    def reset_output(self) -> None:
        self.y = np.zeros(len(self.y))
