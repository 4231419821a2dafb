"""The Rerun side of the view: the web viewer on 127.0.0.1, the layout, and the log calls made."""

from __future__ import annotations

import os
import subprocess
import urllib.parse
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from upaa.services.runs.children import Child, own_group_dies_with_parent, wait_for_line
from upaa.services.view.mapping import AXES, EVENTS, SCALAR, SERIES, LogCall

APP_ID = "upaa"
BIND = "127.0.0.1"  # rerun's own serve calls listen on 0.0.0.0: its CLI, with --bind, does not
SERVER_MEMORY = "512MB"  # what the viewer server keeps for a browser that connects late (oldest dropped)
EYE_M, LOOK_AT_M = (1.2, -2.6, 1.4), (-0.35, -0.45, 0.2)  # the 3D camera: the arm and the box from the side
INSTALL_HINT = 'upaa view needs the optional Rerun extra: pip install "upaa[view]" (rerun-sdk)'


def require_rerun() -> None:
    """ImportError with the install hint when rerun-sdk is missing."""
    try:
        import rerun  # noqa: F401
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc


def grpc_url(port: int) -> str:
    return f"rerun+http://{BIND}:{port}/proxy"


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The page a browser opens: the web viewer, connected to the server's data."""
    return f"http://{BIND}:{web_port}/?url={urllib.parse.quote(grpc_url(grpc_port), safe='')}"


def _cli() -> Path:
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def analytics_off(workdir: Path) -> dict[str, str]:
    """The environment for the Rerun CLI with its usage analytics off. They are on by default: serving
    the web viewer posts an event to the vendor's server. Rerun reads the setting from
    $XDG_CONFIG_HOME/rerun (its data from $XDG_DATA_HOME), so both point into workdir, where Rerun's own
    `analytics disable` writes it; the user's own Rerun configuration is left as it is. (The logging SDK
    keeps no analytics of its own: it wrote nothing there, measured.)"""
    env = {**os.environ, "XDG_CONFIG_HOME": str(workdir / "config"), "XDG_DATA_HOME": str(workdir / "data")}
    done = subprocess.run([str(_cli()), "analytics", "disable"], capture_output=True, text=True, env=env,
                          timeout=60)  # fmt: skip
    if done.returncode != 0 or "Analytics disabled" not in done.stdout + done.stderr:
        raise RuntimeError(f"rerun analytics disable failed: {(done.stdout + done.stderr)[-500:]}")
    return env


def serve(grpc_port: int, web_port: int, workdir: Path) -> Child:
    """The Rerun CLI as a child in its own process group: a gRPC server and the web viewer, both on
    127.0.0.1 only, its analytics off. The logging SDK connects to the first, a browser to the second."""
    exe, env = _cli(), analytics_off(workdir)  # before the log opens: a failure leaves no open file
    log_path = workdir / "rerun.log"
    args = ["--serve-web", "--bind", BIND, "--port", str(grpc_port), "--web-viewer-port", str(web_port),
            "--server-memory-limit", SERVER_MEMORY]  # fmt: skip
    log = open(log_path, "w")  # noqa: SIM115 - owned by the child for its lifetime
    proc = subprocess.Popen([str(exe), *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env=env, preexec_fn=own_group_dies_with_parent)  # fmt: skip
    child = Child("rerun", proc, log_path)
    try:
        wait_for_line(child, "Listening for gRPC connections", 30.0)
    except Exception:
        child.stop()
        raise
    return child


def blueprint() -> Any:
    """The 3D scene and the event log on the left, one plot per quantity (every axis) on the right."""
    import rerun.blueprint as rrb

    plots = [rrb.TimeSeriesView(origin=f"/{e}", name=e) for e in ("power", "gamma", "tank", "kp", "w_ff",
                                                                  "eps", "force")]  # fmt: skip
    eye = rrb.EyeControls3D(position=EYE_M, look_target=LOOK_AT_M, eye_up=(0.0, 0.0, 1.0))
    left = rrb.Vertical(rrb.Spatial3DView(origin="/world", name="UR10e, box, TCP", eye_controls=eye),
                        rrb.TextLogView(origin=f"/{EVENTS}", name="events"), row_shares=[3, 1])  # fmt: skip
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Grid(*plots), column_shares=[2, 3]), collapse_panels=True)


class RerunSink:
    """Applies LogCalls to one Rerun recording stream, sent to every sink given (gRPC, .rrd file)."""

    def __init__(self, sinks: Iterable[Any], recording_id: str | None = None) -> None:
        import rerun as rr

        self.rr = rr
        self.stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.stream.set_sinks(*sinks, default_blueprint=blueprint())
        for entity in SERIES:
            name = entity.rsplit("/", 1)[-1]
            self.stream.log(entity, rr.SeriesLines(names=[f"{name} {a}" for a in AXES]), static=True)
        for entity in SCALAR:
            self.stream.log(entity, rr.SeriesLines(names=[entity.rsplit("/", 1)[-1]]), static=True)
        self.calls = 0

    def apply(self, calls: Iterable[LogCall]) -> None:
        """Log each call at its tick on the timeline "tick" (tick -1: static)."""
        for c in calls:
            if c.tick >= 0:
                self.stream.set_time("tick", sequence=c.tick)
            self.stream.log(c.entity, self._archetype(c), static=c.tick < 0)
            self.calls += 1

    def _archetype(self, c: LogCall) -> Any:
        rr = self.rr
        if c.kind == "scalars":
            return rr.Scalars(c.values)
        if c.kind == "event":
            return rr.TextLog(c.values[1], level=c.values[0])
        if c.kind == "points":
            return rr.Points3D(c.values, radii=0.02, colors=[255, 200, 0])
        if c.kind == "strip":
            return rr.LineStrips3D([c.values], radii=0.03, colors=[80, 160, 255])
        color = [90, 90, 90] if c.tick < 0 else [200, 90, 40]  # the table, the box
        return rr.Boxes3D(centers=[c.values[0]], half_sizes=[c.values[1]], colors=[color], fill_mode="solid")

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
