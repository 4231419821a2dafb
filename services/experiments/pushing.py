"""Sec. VI-A: standard, vaa and upaa push the box; summaries, results.md and Figs. 3-5."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from upaa.services.experiments.base import Experiment, provenance, save_figure, summary_table
from upaa.services.runs.plotting import fig3, running_window  # selects the Agg backend

CONTROLLERS = ("standard", "vaa", "upaa")
Series = Mapping[str, np.ndarray]


def fig4(runs: Mapping[str, Series], axis: int) -> Figure:
    """Fig. 4: Kp, w_ff and w_bar before (red) and after (blue) the saturation gamma* = alpha*gamma."""
    names = [n for n in ("vaa", "upaa") if n in runs]
    fig, axs = plt.subplots(3, len(names), figsize=(5.2 * len(names), 7.5), squeeze=False, sharex="col")
    a = "xyz"[axis]
    rows = (
        ("kp", f"stiffness $K_{{p,{a}}}$", "stiffness [N/m]"),
        ("w_ff", f"feedforward force $w_{{ff,{a}}}$", "force [N]"),
        ("w_bar", rf"interaction force $\bar w_{{c,{a}}}$", "force [N]"),
    )
    for j, name in enumerate(names):
        data = runs[name]
        run, t = running_window(data)
        g = data["gamma_star"][run, axis]
        for i, (key, title, unit) in enumerate(rows):
            ax = axs[i, j]
            pre = data[key][run, axis]
            ax.plot(t, pre, "tab:red", label="before saturation")
            ax.plot(t, g * pre, "tab:blue", label=r"after saturation ($\gamma^*\times$)")
            ax.set_title(f"{name}: {title}")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper left", fontsize=8)
        axs[-1, j].set_xlabel("task time [s]")
    fig.tight_layout()
    return fig


def fig5(runs: Mapping[str, Series], axis: int) -> Figure:
    """Fig. 5: the distribution of |eps| along the push axis while running, per controller."""
    names = list(runs)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    eps = [np.abs(runs[n]["eps"][runs[n]["running"] > 0.5, axis]) for n in names]
    ax.boxplot(eps, tick_labels=names, showfliers=True, flierprops={"markersize": 2, "alpha": 0.3})
    ax.set_title(rf"adaptive error $|\varepsilon_{{{'xyz'[axis]}}}|$ per controller")
    ax.set_ylabel(r"$|\varepsilon|$ [m/s]")
    ax.set_xlabel("controller")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def run(exp: Experiment) -> list[Path]:
    exp.planned = len(CONTROLLERS)
    cfgs = {name: exp.config(controller=name) for name in CONTROLLERS}
    results = {name: exp.run(name, cfg) for name, cfg in cfgs.items()}
    axis = cfgs["upaa"].task.axis
    runs = {name: r.series for name, r in results.items()}
    summaries = {name: r.summary for name, r in results.items()}
    cfg = cfgs["upaa"]
    out = exp.out
    text = (
        f"# Pushing comparison (Sec. VI-A) on `{cfg.robot.env}`\n\n"
        f"Box {cfg.scenario.box_mass} kg, mu {cfg.scenario.box_friction}, {cfg.task.distance} m at "
        f"{cfg.task.speed} m/s along {'XYZ'[axis]}; p_plus(0) {cfg.controller.p_plus_initial} W, "
        f"law `{cfg.controller.p_plus_law}`, tank T(0) {cfg.tank.initial_j} J.\n\n"
        + summary_table(summaries)
        + "\n"
        + provenance(exp)
    )
    (out / "results.md").write_text(text)
    paths = [out / "results.md", fig3(runs, axis, out / "fig3.png")]
    paths.append(save_figure(fig4(runs, axis), out / "fig4.png"))
    paths.append(save_figure(fig5(runs, axis), out / "fig5.png"))
    return paths
