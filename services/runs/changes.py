"""How p_plus follows a time-varying scenario: each change (patch edge, mass step) and the figures after."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from upaa.common.config import ScenarioConfig
from upaa.services.robot.sim.varying import mass_edges, patch_edges

TOLERANCE = 0.2  # p_plus within 20 % of the new applied power (docs/results.md, 5.)
GAMMA_MIN = 0.9
REFERENCE_S = 2.0  # the new applied power: its mean over the last 2 s before the next change
GAMMA_AFTER_S = 5.0  # mean gamma over the 5 s after p_plus has settled
GAMMA_MEAN_S = 1.0  # gamma is "back" once its trailing 1 s mean stays >= 0.9 (ticks chatter in contact)


class Change(NamedTuple):
    kind: str  # patch_start, patch_end (the box centre crosses the edge) or mass_step
    t_s: float  # sim time
    before: float  # mu, or the box mass [kg]
    after: float


class Followed(NamedTuple):
    """What p_plus and gamma did between one change and the next (or the end of the run)."""

    kind: str
    t_s: float
    before: float
    after: float
    phase_s: float  # time to the next change or the end
    applied_w: float  # the new applied power: mean of sum xdot Gamma* w_bar, last REFERENCE_S of the phase
    p_plus_settle_s: float | None  # until p_plus stays within 20 % of applied_w (None: it never does)
    p_plus_overshoot_pct: float  # beyond applied_w, in the direction of the change
    mean_gamma_settled: float | None  # over GAMMA_AFTER_S after settling
    gamma_back_s: float | None  # until gamma's trailing 1 s mean stays >= 0.9 (None: never)
    peak_requested_power_w: float  # p along the push in the phase
    max_p_plus_w: float


def changes(data: Mapping[str, np.ndarray], s: ScenarioConfig, axis: int) -> list[Change]:
    """Patch edges when the box centre's travel first reaches them; mass steps at their time."""
    t = data["t"]
    travel = data["box"][:, axis] - data["box"][0, axis]
    found = []
    for x, mu0, mu1 in patch_edges(s.friction_patches, s.box_friction):
        hit = np.flatnonzero(travel >= x)
        if len(hit):
            found.append(
                Change("patch_start" if mu1 != s.box_friction else "patch_end", float(t[hit[0]]), mu0, mu1)
            )
    found += [
        Change("mass_step", ts, m0, m1) for ts, m0, m1 in mass_edges(s.mass_steps, s.box_mass) if ts <= t[-1]
    ]
    return sorted(found, key=lambda c: c.t_s)


def _for_good(ok: np.ndarray) -> int | None:
    """The first index from which ok holds to the end (None if it does not hold at the end)."""
    if not len(ok) or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if len(bad) else 0


def _trailing_mean(x: np.ndarray, n: int) -> np.ndarray:
    c = np.concatenate(([0.0], np.cumsum(x)))
    k = np.arange(1, len(x) + 1)
    lo = np.maximum(k - n, 0)
    return (c[k] - c[lo]) / (k - lo)


def follow(data: Mapping[str, np.ndarray], found: Sequence[Change], axis: int, dt: float) -> list[Followed]:
    """The figures of docs/results.md, 5., per change, over the RUNNING ticks up to the next change."""
    run = data["running"] > 0.5
    t, p_plus, gamma = data["t"][run], data["p_plus"][run, axis], data["gamma"][run, axis]
    applied, p = data["applied_power_w"][run], data["p"][run, axis]
    out = []
    for i, c in enumerate(found):
        end = found[i + 1].t_s if i + 1 < len(found) else np.inf
        phase = (t >= c.t_s) & (t < end)
        if not phase.any():
            continue
        tp, pp = t[phase], p_plus[phase]
        ref = float(np.mean(applied[phase][tp >= tp[-1] - REFERENCE_S]))
        settle = _for_good(np.abs(pp - ref) <= TOLERANCE * abs(ref))
        up = ref >= pp[0]
        over = (pp.max() - ref if up else ref - pp.min()) / max(abs(ref), 1e-9)
        g = gamma[phase]
        g_after = None
        if settle is not None:
            window = (tp >= tp[settle]) & (tp < tp[settle] + GAMMA_AFTER_S)
            g_after = float(np.mean(g[window]))
        back = _for_good(_trailing_mean(g, round(GAMMA_MEAN_S / dt)) >= GAMMA_MIN)
        out.append(Followed(
            c.kind, c.t_s, c.before, c.after, float(tp[-1] - c.t_s), ref,
            None if settle is None else float(tp[settle] - c.t_s), float(100.0 * max(over, 0.0)), g_after,
            None if back is None else float(tp[back] - c.t_s), float(p[phase].max()), float(pp.max()),
        ))  # fmt: skip
    return out
