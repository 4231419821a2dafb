"""Fig. 8: a person opposes the push; vaa against upaa, and the force it takes to reverse the box."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

import upaa.services.runs.plotting  # noqa: F401  (selects the Agg backend)
from upaa.common.config import Config, ScenarioConfig
from upaa.services.experiments.base import Experiment, md_table, provenance, save_figure, stopped_early
from upaa.services.robot.sim.human import human_force

CONTROLLERS = ("vaa", "upaa")
COLORS = {"vaa": "tab:red", "upaa": "tab:blue"}
REVERSE_M = 0.005  # the box counts as reversed once it is 5 mm behind its furthest point
TIP_M = 0.005  # ... while it still sits on the table: its centre within 5 mm of its height at the start
PEAK_MAX_N = 300.0  # the top of scenario.human_peak_n's range
HRC = ['scenario.name="hrc"']
SMOOTH = 25  # ticks in the moving mean of the plotted F/T force


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="same") if len(x) >= n else x


class Interaction(NamedTuple):
    """What one hrc run shows during the person's gesture (window: start .. release end + 1 s)."""

    peak_n: float
    reversed: bool  # REVERSE_M back from its furthest point while upright
    vetoed: bool  # the supervisor stopped the robot (e.g. contact force above its limit)
    tipped: bool  # the box lifted more than TIP_M in the window (rides over the pusher)
    retreat_m: float  # how far the box went back from its furthest point
    reversal_t_s: float | None  # when the box last stood at its furthest point before going back
    human_at_reversal_n: float | None  # the person's force at that instant
    kp_at_start: float
    w_ff_at_start_n: float
    max_kp: float
    max_w_ff_n: float
    max_robot_force_n: float  # the F/T's push on the box, along the axis


def window_end_s(sc: ScenarioConfig) -> float:
    return sc.human_start_s + sc.human_ramp_s + sc.human_hold_s + sc.human_release_s + 1.0


def person(data: Mapping[str, np.ndarray], cfg: Config) -> np.ndarray:
    """The person's force [N] on each row (the plant applies it over the tick before the row)."""
    half = 0.5 * cfg.robot.dt_s
    return np.array([human_force(t - half, cfg.scenario) for t in data["t"]])


def interaction(data: Mapping[str, np.ndarray], cfg: Config) -> Interaction:
    """Reversal: the box goes REVERSE_M back from its furthest point within the window, upright."""
    sc, a = cfg.scenario, cfg.task.axis
    t = data["t"]
    w = (t >= sc.human_start_s) & (t <= window_end_s(sc))
    if not np.any(w):
        raise ValueError("the run ended before the person's gesture")
    box, tw, human = data["box"][w, a], t[w], person(data, cfg)[w]
    lift = np.abs(data["box"][w, 2] - data["box"][np.flatnonzero(w)[0], 2])
    retreat = np.maximum.accumulate(box) - box
    back = np.flatnonzero(retreat >= REVERSE_M)
    tips = np.flatnonzero(lift > TIP_M)
    upright = int(tips[0]) if len(tips) else len(lift)  # after this the box rides over the pusher
    reversed_ = bool(len(back)) and int(back[0]) < upright
    rev_t = rev_f = None
    if reversed_:
        k = int(np.argmax(box[: back[0] + 1]))
        rev_t, rev_f = float(tw[k]), float(human[k])
    k0 = int(np.flatnonzero(w)[0])
    return Interaction(
        peak_n=sc.human_peak_n,
        reversed=reversed_,
        vetoed=stopped_early(data, cfg),
        tipped=bool(lift.max() > TIP_M),
        retreat_m=float(np.max(retreat[:upright], initial=0.0)),
        reversal_t_s=rev_t,
        human_at_reversal_n=rev_f,
        kp_at_start=float(data["kp"][k0, a]),
        w_ff_at_start_n=float(data["w_ff"][k0, a]),
        max_kp=float(data["kp"][w, a].max()),
        max_w_ff_n=float(np.abs(data["w_ff"][w, a]).max()),
        max_robot_force_n=float(np.max(-data["force"][w, a])),
    )


class Threshold(NamedTuple):
    """The bracket [lo, hi] on human_peak_n: lo does not reverse the box, hi does (None: 300 N fails)."""

    lo_n: float
    hi_n: float | None
    runs: int


def threshold(exp: Experiment, name: str, first: Interaction, steps: int) -> Threshold:
    """Bisect human_peak_n (the gesture's timing kept) for the smallest peak that reverses the box."""
    sc0 = exp.config(controller=name, fixed=HRC).scenario
    short = [*HRC, f"task.duration_s={window_end_s(sc0):.6g}"]  # the run ends with the window

    def reverses(peak: float) -> bool:
        cfg = exp.config(controller=name, fixed=[*short, f"scenario.human_peak_n={peak:.6g}"])
        return interaction(exp.run(f"{name}_peak_{peak:07.2f}N", cfg).series, cfg).reversed

    lo, hi = (0.0, first.peak_n) if first.reversed else (first.peak_n, PEAK_MAX_N)
    runs = 0
    if not first.reversed:
        runs += 1
        if not reverses(PEAK_MAX_N):
            return Threshold(PEAK_MAX_N, None, runs)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if reverses(mid) else (mid, hi)
        runs += 1
    return Threshold(lo, hi, runs)


def fig8(runs: Mapping[str, Mapping[str, np.ndarray]], cfg: Config) -> Figure:
    """Kp, w_ff, the interaction forces and the box position over time, vaa (red) and upaa (blue)."""
    sc, a = cfg.scenario, cfg.task.axis
    fig, axs = plt.subplots(4, 1, figsize=(8.0, 9.5), sharex=True)
    for name, data in runs.items():
        t, c = data["t"], COLORS.get(name)
        axs[0].plot(t, data["kp"][:, a], color=c, label=name)
        axs[1].plot(t, data["w_ff"][:, a], color=c, label=name)
        axs[2].plot(t, smooth(-data["force"][:, a], SMOOTH), color=c, label=f"{name}: robot on box (F/T)")
        axs[3].plot(t, data["box"][:, a] - data["box"][0, a], color=c, label=name)
    longest = max(runs.values(), key=lambda d: len(d["t"]))
    axs[2].plot(longest["t"], person(longest, cfg), "k--", label="person on box")
    titles = (
        (f"stiffness $K_{{p,{'xyz'[a]}}}$", "stiffness [N/m]"),
        (f"feedforward force $w_{{ff,{'xyz'[a]}}}$", "force [N]"),
        (f"interaction force along the push ({SMOOTH * cfg.robot.dt_s * 1e3:g} ms mean)", "force [N]"),
        ("box travel along the push", "position [m]"),
    )
    travel = np.concatenate([d["tcp"][:, a] - d["tcp"][0, a] for d in runs.values()])
    axs[3].set_ylim(min(-0.05, travel.min() - 0.1), cfg.task.distance + 0.2)  # a box that tips flies off
    for ax, (title, unit) in zip(axs, titles, strict=True):
        ax.axvspan(sc.human_start_s, window_end_s(sc) - 1.0, color="0.85", alpha=0.5, lw=0)
        ax.set_title(title)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("time [s] (grey: the person pushes)")
    fig.suptitle(f"HRC: a person opposes the push with up to {sc.human_peak_n:g} N")
    fig.tight_layout()
    return fig


def run(exp: Experiment) -> list[Path]:
    steps = max(0, int(getattr(exp.args, "bisect_steps", 7)))
    exp.planned = len(CONTROLLERS) * (2 + steps)
    cfgs = {name: exp.config(controller=name, fixed=HRC) for name in CONTROLLERS}
    results = {name: exp.run(name, cfg) for name, cfg in cfgs.items()}
    found = {name: interaction(results[name].series, cfgs[name]) for name in CONTROLLERS}
    limits = {name: threshold(exp, name, found[name], steps) for name in CONTROLLERS}
    report = {
        "metric": (
            "smallest human_peak_n (same ramp/hold/release) whose gesture moves the box back by "
            f"{REVERSE_M * 1e3:g} mm from its furthest point while it stays upright (lifted less than "
            f"{TIP_M * 1e3:g} mm); bracket [lo_n, hi_n] after bisection, hi_n None if {PEAK_MAX_N:g} N fails"
        ),
        "controllers": {
            n: {**found[n]._asdict(), "threshold": limits[n]._asdict(), "summary": results[n].summary}
            for n in CONTROLLERS
        },
    }
    hi = {n: limits[n].hi_n if limits[n].hi_n is not None else float("inf") for n in CONTROLLERS}
    report["more_compliant"] = min(CONTROLLERS, key=lambda n: hi[n]) if hi["vaa"] != hi["upaa"] else None
    out = exp.out
    (out / "hrc.json").write_text(json.dumps(report, indent=2) + "\n")
    rows = [[n, *f, limits[n].lo_n, limits[n].hi_n] for n, f in found.items()]
    header = ["controller", *Interaction._fields, "threshold lo_n", "threshold hi_n"]
    cfg = cfgs["upaa"]
    text = (
        f"# HRC: the person opposes the push (Fig. 8) on `{cfg.robot.env}`\n\n"
        f"Person: ramp to the peak from {cfg.scenario.human_start_s} s over {cfg.scenario.human_ramp_s} s, "
        f"hold {cfg.scenario.human_hold_s} s, release over {cfg.scenario.human_release_s} s.\n"
        f"Compliance metric: {report['metric']}. More compliant: **{report['more_compliant']}**.\n\n"
        + md_table(header, rows)
        + "\n"
        + provenance(exp)
    )
    (out / "hrc.md").write_text(text)
    fig = fig8({n: r.series for n, r in results.items()}, cfg)
    return [out / "hrc.md", out / "hrc.json", save_figure(fig, out / "fig8.png")]
