"""The paper's Fig. 3 panels drawn from a recording's telemetry, limits, state and truth."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from upaa.common.wire import codec
from upaa.services.recording.mcap_file import Recording, RecordingError


def load_series(path: str | Path, axis: int | None = None) -> tuple[dict[str, Any], int, Recording]:
    """The Series columns upaa.services.runs.plotting.fig3 needs, rebuilt from the recorded telemetry, limits,
    state and truth (as upaa.services.runs.distributed.build_result does). Returns (data, axis, recording).

    A tick needs its telemetry and state; its limits are those the telemetry names (the first
    recorded limits stand in for the initial limits(-1)); without truth (a real robot) the box is NaN.
    axis: None infers the push axis as the one along which x_d moved most.
    """
    import numpy as np

    from upaa.common.wire.messages import Limits, RobotState, Telemetry
    from upaa.services.runs.series import Series

    rec = Recording(path)
    tel: dict[int, Telemetry] = {}
    state: dict[int, RobotState] = {}
    limits: dict[int, Limits] = {}
    box: dict[int, Any] = {}
    stores = {"telemetry": tel, "state": state, "limits": limits}
    for m in rec.messages():
        if m.schema not in ("telemetry", "state", "limits", "truth"):
            continue
        try:
            msg = codec.from_dict(m.data)
        except codec.DecodeError:
            continue
        if m.schema == "truth":
            box[msg.seq] = msg.box_pos
        else:
            stores[m.schema][msg.seq] = msg
    ticks = [k for k in sorted(tel) if k in state]
    if not ticks or not limits:
        raise RecordingError(f"{path}: no telemetry with its state and limits to plot")
    first = limits[min(limits)]
    series = Series(len(ticks))
    nan3 = np.full(3, np.nan)
    for k in ticks:
        t = tel[k]
        series.record(t, limits.get(t.limits_seq, first), state[k], box.get(k, nan3))
    data = series.data()
    if axis is None:
        run = data["running"] > 0.5
        x_d = data["x_d"][run] if run.any() else data["x_d"]
        axis = int(np.argmax(np.ptp(x_d, axis=0)))
    return data, axis, rec


def plot(path: str | Path, out_dir: str | Path | None = None, axis: int | None = None) -> Path:
    """Fig. 3 (pose, requested power with p_plus, valve gain) of a recording, as <stem>.fig3.png."""
    from upaa.services.runs.plotting import fig3

    path = Path(path)
    data, axis, _ = load_series(path, axis)
    out = Path(out_dir) if out_dir else path.parent
    out.mkdir(parents=True, exist_ok=True)
    return fig3({path.stem: data}, axis, out / f"{path.stem}.fig3.png")
