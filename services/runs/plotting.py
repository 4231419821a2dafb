"""Paper-style figures from recorded series (Fig. 3 panels for one or several runs)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def running_window(data: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The RUNNING ticks and their time from the start of the task [s]."""
    run = data["running"] > 0.5
    t = data["t"][run]
    return run, t - (t[0] if len(t) else 0.0)


def fig3(runs: Mapping[str, Mapping[str, np.ndarray]], axis: int, path: str | Path) -> Path:
    """Fig. 3: desired and actual pose, requested power p with p_plus, and valve gain gamma.

    One column per run (controller), as in the paper.
    """
    names = list(runs)
    fig, axs = plt.subplots(3, len(names), figsize=(4.2 * len(names), 7.5), squeeze=False, sharex="col")
    label = "xyz"[axis]
    for j, name in enumerate(names):
        data = runs[name]
        run, t = running_window(data)
        ax = axs[0, j]
        ax.plot(t, data["x_d"][run, axis], "k--", label=f"desired $x_{{d,{label}}}$")
        ax.plot(t, data["tcp"][run, axis], "C0", label=f"actual TCP ${label}$")
        ax.plot(t, data["box"][run, axis], "C2", alpha=0.6, label="box centre")
        ax.set_title(f"{name}: pose along {label.upper()}")
        ax.set_ylabel("position [m]")
        ax.legend(loc="upper left", fontsize=8)
        ax = axs[1, j]
        ax.plot(t, data["p"][run, axis], "C3", label=f"requested $p_{{{label}}}$")
        ax.plot(t, data["p_plus"][run, axis], "k", label=f"bound $p^+_{{{label}}}$")
        ax.set_title(f"{name}: requested power")
        ax.set_ylabel("power [W]")
        ax.legend(loc="upper left", fontsize=8)
        ax = axs[2, j]
        ax.plot(t, data["gamma"][run, axis], "C1", label=rf"valve $\gamma_{{{label}}}$")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f"{name}: valve gain")
        ax.set_ylabel(r"$\gamma$ [-]")
        ax.set_xlabel("task time [s]")
        ax.legend(loc="lower left", fontsize=8)
    for ax in axs.flat:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
