"""upaa across box masses and frictions on long pushes: does p_plus settle at the power the task needs?"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

import upaa.services.runs.plotting  # noqa: F401  (selects the Agg backend)
from upaa.services.experiments.base import Experiment, ExperimentError, md_table, provenance, save_figure
from upaa.services.runs.changes import GAMMA_MIN, TOLERANCE  # p_plus within 20 %, gamma >= 0.9
from upaa.services.runs.summary import LAST_WINDOW_S

G = 9.81
TANK = ["tank.initial_j=400", "tank.t_max_j=500"]  # 5 kg at mu 0.6 draws ~3.5 W: ~210 J in 60 s
# The pusher can only push (one-sided contact on both plants), so a back-and-forth path loses the
# box on the way back: the long push needs a long table, which only the point-mass plant has.
PATHS = {
    "pointmass": ["task.distance=6.0", "supervisor.workspace_max=[1.6, 10.0, 1.5]", *TANK],
    "mujoco": TANK,  # the 1.57 m table of the MuJoCo scene: a 15.7 s push ("mujoco-short")
}


class Case(NamedTuple):
    law: str
    mass_kg: float
    mu: float
    sim_time_s: float
    vetoed: bool
    mean_p_plus_w: float  # the push axis, last 2 s
    mean_applied_w: float  # sum over axes of xdot * gamma* * w_bar, last 2 s
    speed_m_s: float  # mean admittance velocity along the push, last 2 s
    kd: float  # mean Kd along the push, last 2 s
    need_w: float  # mu m g v + Kd v^2
    mean_gamma: float  # last 2 s
    median_abs_eps: float
    power_ok: bool  # |p_plus - applied| <= 20% applied
    gamma_ok: bool  # mean gamma >= 0.9


def floats(text: str) -> list[float]:
    try:
        return [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ExperimentError(f"expected comma-separated numbers, got {text!r}") from None


def case(law: str, mass: float, mu: float, data: dict[str, np.ndarray], summary: dict, axis: int) -> Case:
    run = data["running"] > 0.5
    t = data["t"]
    last = run & (t >= t[run][-1] - LAST_WINDOW_S)
    v = float(np.mean(data["xdot"][last, axis]))
    kd = float(np.mean(data["kd"][last, axis]))
    p_plus, applied = summary["mean_p_plus_last_2s_w"], summary["mean_applied_power_last_2s_w"]
    gamma = summary["mean_gamma_last_2s"]
    return Case(
        law, mass, mu, summary["sim_time_s"], summary["vetoed"], p_plus, applied, v, kd,
        mu * mass * G * v + kd * v * v, gamma, summary["median_abs_eps"],
        abs(p_plus - applied) <= TOLERANCE * abs(applied), gamma >= GAMMA_MIN,
    )  # fmt: skip


def identity(ax: plt.Axes, values: Sequence[float]) -> None:
    top = 1.1 * max([*values, 1e-3])
    xs = np.array([0.0, top])
    ax.plot(xs, xs, "k-", lw=1, label="identity")
    ax.fill_between(xs, (1 - TOLERANCE) * xs, (1 + TOLERANCE) * xs, color="0.85", label="±20%")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)


STYLE = {"headroom": ("o", "tab:blue"), "literal": ("x", "tab:red")}


def fig_power(cases: Sequence[Case]) -> Figure:
    fig, axs = plt.subplots(1, 2, figsize=(10.5, 4.8))
    for ax, attr, xlabel in (
        (axs[0], "mean_applied_w", r"mean applied power $\sum \dot x\,\Gamma^*\bar w_c$ [W]"),
        (axs[1], "need_w", r"$\mu m g v + K_d v^2$ [W]"),
    ):
        identity(ax, [getattr(c, attr) for c in cases] + [c.mean_p_plus_w for c in cases])
        for law in dict.fromkeys(c.law for c in cases):
            sel = [c for c in cases if c.law == law]
            marker, color = STYLE.get(law, ("s", "tab:green"))
            ax.plot([getattr(c, attr) for c in sel], [c.mean_p_plus_w for c in sel], marker,
                    color=color, ls="none", label=f"p_plus_law = {law}")  # fmt: skip
        ax.set_xlabel(xlabel)
        ax.set_ylabel(r"mean $p^+$ over the last 2 s [W]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axs[0].set_title("bound against the power applied")
    axs[1].set_title("bound against friction + damping power")
    fig.tight_layout()
    return fig


def fig_error(cases: Sequence[Case]) -> Figure:
    labels = list(dict.fromkeys(f"{c.mass_kg:g} kg\nmu {c.mu:g}" for c in cases))
    laws = list(dict.fromkeys(c.law for c in cases))
    fig, axs = plt.subplots(2, 1, figsize=(max(6.0, 0.9 * len(labels) + 2), 6.5), sharex=True)
    width = 0.8 / len(laws)
    x = np.arange(len(labels))
    for i, law in enumerate(laws):
        by = {f"{c.mass_kg:g} kg\nmu {c.mu:g}": c for c in cases if c.law == law}
        _, color = STYLE.get(law, ("s", "tab:green"))
        eps = [by[lb].median_abs_eps if lb in by else np.nan for lb in labels]
        gam = [by[lb].mean_gamma if lb in by else np.nan for lb in labels]
        axs[0].bar(x + (i - (len(laws) - 1) / 2) * width, eps, width, color=color, label=law)
        axs[1].bar(x + (i - (len(laws) - 1) / 2) * width, gam, width, color=color, label=law)
    axs[1].axhline(GAMMA_MIN, color="k", ls="--", lw=1, label=f"gamma = {GAMMA_MIN}")
    axs[0].set_title(r"tracking error: median $|\varepsilon|$ per case")
    axs[0].set_ylabel(r"median $|\varepsilon|$ [m/s]")
    axs[1].set_title(r"valve gain: mean $\gamma$ over the last 2 s")
    axs[1].set_ylabel(r"$\gamma$ [-]")
    axs[1].set_xlabel("case (box mass, friction)")
    axs[1].set_xticks(x, labels)
    for ax in axs:
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def run(exp: Experiment) -> list[Path]:
    masses, mus = floats(exp.args.masses), floats(exp.args.frictions)
    laws = [law.strip() for law in str(exp.args.laws).split(",") if law.strip()]
    env = exp.config().robot.env
    path = PATHS.get(env, TANK)
    exp.planned = len(laws) * len(masses) * len(mus)
    grid = [(law, mass, mu) for law in laws for mass in masses for mu in mus]
    runs = [(f"{law}_m{mass:g}_mu{mu:g}", exp.config(path, controller="upaa", fixed=[
        f"scenario.box_mass={mass:g}", f"scenario.box_friction={mu:g}", f'controller.p_plus_law="{law}"']))
        for law, mass, mu in grid]  # fmt: skip
    results = exp.run_all(runs)  # --jobs at a time
    axis = runs[0][1].task.axis
    cases = [case(*point, res.series, res.summary, axis) for point, res in zip(grid, results, strict=True)]
    verdict = {
        law: {
            "cases": sum(c.law == law for c in cases),
            "power_within_20pct": all(c.power_ok for c in cases if c.law == law),
            "gamma_at_least_0_9": all(c.gamma_ok for c in cases if c.law == law),
            "min_sim_time_s": min(c.sim_time_s for c in cases if c.law == law),
        }
        for law in laws
    }
    out = exp.out
    report = {"env": env, "path_sets": path, "verdict": verdict, "cases": [c._asdict() for c in cases]}
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    header = ["law", "m [kg]", "mu", "sim [s]", "vetoed", "p_plus [W]", "applied [W]", "v [m/s]",
              "Kd", "mu m g v + Kd v^2 [W]", "mean gamma", "median abs eps", "p_plus ~ applied",
              "gamma >= 0.9"]  # fmt: skip
    verdict_rows = [[law, *v.values()] for law, v in verdict.items()]
    text = (
        f"# Sweep: upaa across box masses and frictions on `{env}`\n\n"
        f"Path and tank: `{' '.join(path)}`. Means over the last {LAST_WINDOW_S:g} s of each run; v and "
        "Kd from the series.\n\n"
        + md_table(header, [list(c) for c in cases])
        + "\n"
        + md_table(["law", "cases", "p_plus within 20%", "gamma >= 0.9", "shortest run [s]"], verdict_rows)
        + "\n"
        + provenance(exp)
    )
    (out / "sweep.md").write_text(text)
    return [
        out / "sweep.md",
        out / "sweep.json",
        save_figure(fig_power(cases), out / "sweep_power.png"),
        save_figure(fig_error(cases), out / "sweep_error.png"),
    ]
