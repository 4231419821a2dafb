"""The bound follows a changing task: a rough patch and an added mass; standard, vaa and upaa (both laws)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

import upaa.services.runs.plotting  # noqa: F401  (selects the Agg backend)
from upaa.common.config import Config
from upaa.common.law.reference import nominal_duration_s
from upaa.services.experiments.base import Experiment, md_table, provenance, save_figure
from upaa.services.runs.changes import GAMMA_MIN, TOLERANCE

# 60 s on both plants: the UR10e reaches along a 1.75 m line (scene.py), so the push is slow.
PATH = ["task.distance=1.5", "task.speed=0.025", "tank.initial_j=400", "tank.t_max_j=500"]
TARGET_S = 10.0  # p_plus within 20 % and gamma >= 0.9 within 10 s of each change (docs/results.md, 5.)
RUNS = {  # run name: (controller preset, p_plus_law)
    "standard": ("standard", "headroom"),
    "vaa": ("vaa", "headroom"),
    "upaa": ("upaa", "headroom"),
    "upaa_literal": ("upaa", "literal"),
}


def schedule(cfg: Config) -> list[str]:
    """The rough patch (mu x2) on the second quarter of the path, +2 kg at 3/4 of the push's time.

    (A middle-third patch and a step at 2/3 of the time put the patch's end and the step together,
    so the bound's way back down could not be seen; quarters give each change 15 s.)"""
    d, mu = cfg.task.distance, cfg.scenario.box_friction
    step_s = 0.75 * nominal_duration_s(cfg.task)
    return [
        f"scenario.friction_patches=[[{d / 4:g}, {d / 2:g}, {2 * mu:g}]]",
        f"scenario.mass_steps=[[{step_s:g}, 2.0]]",
    ]


def targets(changes: Sequence[Mapping], max_p_plus_w: float, p_max_w: float) -> dict[str, bool]:
    """The targets of docs/results.md, section 5, for one run."""
    settle = [c["p_plus_settle_s"] for c in changes]
    back = [c["gamma_back_s"] for c in changes]
    ends = [c for c in changes if c["kind"] == "patch_end"]
    return {
        "p_plus_within_20pct_in_10s": bool(changes) and all(s is not None and s <= TARGET_S for s in settle),
        "p_plus_never_above_p_max": max_p_plus_w <= p_max_w,
        "gamma_back_to_0_9_in_10s": bool(changes) and all(b is not None and b <= TARGET_S for b in back),
        "p_plus_down_after_the_patch": bool(ends) and all(c["p_plus_settle_s"] is not None for c in ends),
    }


def mark(ax: plt.Axes, changes: Sequence[Mapping], t0: float, t_end: float) -> None:
    starts = [c["t_s"] - t0 for c in changes if c["kind"] == "patch_start"]
    ends = [c["t_s"] - t0 for c in changes if c["kind"] == "patch_end"]
    for i, a in enumerate(starts):
        b = next((e for e in ends if e > a), t_end)
        ax.axvspan(
            a, b, color="tab:brown", alpha=0.12, label="rough patch (box centre on it)" if i == 0 else None
        )
    for i, c in enumerate(c for c in changes if c["kind"] == "mass_step"):
        ax.axvline(c["t_s"] - t0, color="tab:purple", ls="--", lw=1.2,
                   label=f"mass step +{c['after'] - c['before']:g} kg" if i == 0 else None)  # fmt: skip


def figure(
    runs: Mapping[str, Mapping[str, np.ndarray]], summaries: Mapping[str, Mapping], axis: int
) -> Figure:
    """Fig. 3's panels (pose, requested p with p_plus, gamma) per run, with the patch and the step marked."""
    names = list(runs)
    fig, axs = plt.subplots(3, len(names), figsize=(4.0 * len(names), 8.0), squeeze=False, sharex=True)
    a = "xyz"[axis]
    for j, name in enumerate(names):
        data, changes = runs[name], summaries[name]["changes"]
        run = data["running"] > 0.5
        t0 = float(data["t"][run][0])
        t = data["t"][run] - t0
        ax = axs[0, j]
        ax.plot(t, data["x_d"][run, axis], "k--", label=f"desired $x_{{d,{a}}}$")
        ax.plot(t, data["tcp"][run, axis], "C0", label=f"actual TCP ${a}$")
        ax.set_title(f"{name}: pose along {a.upper()}")
        ax.set_ylabel("position [m]")
        ax = axs[1, j]
        ax.plot(t, data["p"][run, axis], "C3", lw=0.8, label=f"requested $p_{{{a}}}$")
        ax.plot(t, data["applied_power_w"][run], "C2", lw=0.8, label="applied power")
        ax.plot(t, data["p_plus"][run, axis], "k", label=f"bound $p^+_{{{a}}}$")
        top = float(np.percentile(data["p"][run, axis], 99.5))
        ax.set_ylim(-0.05 * top, 1.15 * max(top, float(np.max(data["p_plus"][run, axis]))))
        ax.set_title(f"{name}: requested power")
        ax.set_ylabel("power [W]")
        ax = axs[2, j]
        ax.plot(t, data["gamma"][run, axis], "C1", lw=0.8, label=rf"valve $\gamma_{{{a}}}$")
        ax.axhline(GAMMA_MIN, color="0.4", ls=":", lw=1, label=f"$\\gamma$ = {GAMMA_MIN}")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f"{name}: valve gain")
        ax.set_ylabel(r"$\gamma$ [-]")
        ax.set_xlabel("task time [s]")
        for ax in axs[:, j]:
            mark(ax, changes, t0, float(t[-1]))
            ax.grid(alpha=0.3)
            ax.legend(loc="best", fontsize=7, framealpha=0.6)
    fig.tight_layout()
    return fig


def rows(summaries: Mapping[str, Mapping]) -> list[list]:
    out = []
    for name, s in summaries.items():
        for c in s["changes"]:
            what = f"mu {c['before']:g} -> {c['after']:g}" if c["kind"] != "mass_step" else (
                f"{c['before']:g} -> {c['after']:g} kg")  # fmt: skip
            out.append([name, c["kind"], what, round(c["t_s"], 1), c["applied_w"], c["p_plus_settle_s"],
                        c["p_plus_overshoot_pct"], c["mean_gamma_settled"], c["gamma_back_s"],
                        c["peak_requested_power_w"]])  # fmt: skip
    return out


def run(exp: Experiment) -> list[Path]:
    exp.planned = len(RUNS)
    base = exp.config(PATH)
    sets = [*PATH, *schedule(base)]
    cfgs = {
        n: exp.config(sets, controller=c, fixed=[f'controller.p_plus_law="{law}"'])
        for n, (c, law) in RUNS.items()
    }
    results = {name: exp.run(name, cfg) for name, cfg in cfgs.items()}
    cfg = cfgs["upaa"]
    summaries = {n: r.summary for n, r in results.items()}
    p_max = cfg.controller.p_max
    verdict = {
        n: targets(s["changes"], float(np.max(results[n].series["p_plus"][:, cfg.task.axis])), p_max)
        for n, s in summaries.items()
        if n.startswith("upaa")
    }
    out, env = exp.out, cfg.robot.env
    report = {"env": env, "sets": sets, "p_max_w": p_max, "targets": verdict,
              "changes": {n: s["changes"] for n, s in summaries.items()},
              "vetoed": {n: s["vetoed"] for n, s in summaries.items()}}  # fmt: skip
    (out / "varying.json").write_text(json.dumps(report, indent=2) + "\n")
    sc = cfg.scenario
    header = ["run", "change", "what", "at [s]", "new applied [W]", "p_plus settle [s]",
              "p_plus overshoot [%]", "mean gamma, 5 s after settling",
              "gamma >= 0.9 after [s]", "peak requested p [W]"]  # fmt: skip
    text = (
        f"# The bound follows a changing task on `{env}`\n\n"
        f"Box {sc.box_mass} kg, mu {sc.box_friction}; patches {[list(p) for p in sc.friction_patches]} "
        f"(start_m, end_m, mu in box-centre travel), mass steps {[list(m) for m in sc.mass_steps]} "
        f"(time_s, added_kg); {cfg.task.distance} m at {cfg.task.speed} m/s. Settle: p_plus stays within "
        f"{TOLERANCE:.0%} of the new applied power (its mean over the last 2 s before the next change). "
        "Vetoed: " + ", ".join(f"{n} {s['vetoed']}" for n, s in summaries.items()) + ".\n\n"
        + md_table(header, rows(summaries)) + "\n"
        + md_table(["run", *next(iter(verdict.values()))], [[n, *v.values()] for n, v in verdict.items()])
        + "\n"
        + provenance(exp)
    )  # fmt: skip
    (out / "varying.md").write_text(text)
    runs = {n: r.series for n, r in results.items()}
    return [
        out / "varying.md",
        out / "varying.json",
        save_figure(figure(runs, summaries, cfg.task.axis), out / "varying.png"),
    ]
