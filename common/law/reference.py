"""The task reference x_d(t): a constant-velocity push whose clock pauses while tracking lags."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from upaa.common.config import TaskConfig


class Reference(NamedTuple):
    """Per-axis floats, as the law takes them (common/law/floats.py)."""

    x_d: list[float]  # [m]
    xdot_d: list[float]  # [m/s]


def nominal_duration_s(task: TaskConfig) -> float:
    """How long the reference takes when it never pauses."""
    if task.duration_s > 0.0:
        return task.duration_s
    return task.distance / task.speed if task.speed > 0.0 else 0.0


def reference_at(task: TaskConfig, origin: np.ndarray, tau: float) -> Reference:
    """x_d at task-clock time tau [s] from origin, along task.axis.

    With back_and_forth the reference runs to distance and back, again and again (a triangle).
    """
    x_d = origin.tolist()
    xdot_d = [0.0] * len(x_d)
    if task.speed <= 0.0 or task.distance <= 0.0:
        return Reference(x_d, xdot_d)
    leg = task.distance / task.speed
    if task.back_and_forth:
        phase = tau % (2.0 * leg)
        forward = phase < leg
        s = task.speed * (phase if forward else 2.0 * leg - phase)
        v = task.speed if forward else -task.speed
    else:
        s = task.speed * min(tau, leg)
        v = task.speed if tau < leg else 0.0
    x_d[task.axis] += s
    xdot_d[task.axis] = v
    return Reference(x_d, xdot_d)
