"""Looking at a MuJoCo run: the passive viewer (--view) and offscreen PNG frames (--frames DIR)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from upaa.common.config import Config

FRAME_DT_S = 0.05  # one frame per 50 ms of simulated time (20 fps of sim time)
WIDTH, HEIGHT = 640, 480
OFFSCREEN_GL = ("egl", "osmesa")  # MUJOCO_GL backends that need no display, in order of preference
PROBE = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8).render()"


def say(message: str) -> None:
    print(f"upaa sim: {message}", file=sys.stderr, flush=True)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def choose_offscreen_gl() -> str | None:
    """Set MUJOCO_GL to the first backend that renders, or None if none does.

    mujoco reads MUJOCO_GL once, at import, so each candidate is tried in a child process; a
    preset MUJOCO_GL is the only candidate. Once mujoco is imported here, its choice stands.
    """
    if "mujoco" in sys.modules:
        return os.environ.get("MUJOCO_GL", "")
    preset = os.environ.get("MUJOCO_GL")
    for gl in [preset] if preset else OFFSCREEN_GL:
        try:
            probe = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, "MUJOCO_GL": gl},
                                   capture_output=True, timeout=120)  # fmt: skip
        except (OSError, subprocess.TimeoutExpired):
            continue
        if probe.returncode == 0:
            os.environ["MUJOCO_GL"] = gl
            return gl
    return None


def push_camera(mujoco: Any, box_start: np.ndarray, cfg: Config) -> Any:
    """A free camera from the side of the push, framing the box's whole path."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    mid = box_start.copy()
    mid[cfg.task.axis] += 0.5 * cfg.task.distance
    cam.lookat[:] = mid
    cam.distance = 1.2 + 1.2 * cfg.task.distance
    cam.azimuth = 30.0 if cfg.task.axis == 1 else 120.0  # from outside the reach, behind the tool
    cam.elevation = -25.0
    return cam


class Looker:
    """run_inprocess's on_tick hook: syncs the passive viewer and writes PNG frames; never raises."""

    def __init__(self, cfg: Config, view: bool, frames: str | None) -> None:
        self.cfg, self.frames_dir = cfg, Path(frames) if frames else None
        self.view, self.viewer, self.renderer, self.cam, self.plant = view, None, None, None, None
        self.every = max(1, round(FRAME_DT_S / cfg.robot.dt_s))
        self.written, self.wall0 = 0, time.monotonic()
        if cfg.robot.env != "mujoco":
            say("--view and --frames need the MuJoCo environment (robot.env=mujoco); skipped")
            self.view, self.frames_dir = False, None
        if self.view and not has_display():
            say("--view: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); running without the viewer")
            self.view = False
        if self.frames_dir is not None and choose_offscreen_gl() is None:
            say(f"--frames: no offscreen OpenGL here (tried MUJOCO_GL={', '.join(OFFSCREEN_GL)}); no frames")
            self.frames_dir = None
        self.started = not (self.view or self.frames_dir)

    def _start(self) -> None:
        import mujoco

        from upaa.services.robot.sim.mujoco_plant import latest_plant

        self.started, self.plant = True, latest_plant()
        if self.plant is None:
            say("--view/--frames: no MuJoCo plant was built; skipped")
            return
        m, d = self.plant.model, self.plant.data
        self.cam = push_camera(mujoco, self.plant.layout.box_start, self.cfg)
        if self.view:
            try:
                import mujoco.viewer

                self.viewer = mujoco.viewer.launch_passive(m, d, show_left_ui=False, show_right_ui=False)
                for name in ("type", "lookat", "distance", "azimuth", "elevation"):
                    setattr(self.viewer.cam, name, getattr(self.cam, name))
            except Exception as exc:  # a missing viewer never stops the run
                say(f"--view: the viewer did not open ({exc}); running without it")
        if self.frames_dir is not None:
            try:
                self.frames_dir.mkdir(parents=True, exist_ok=True)
                w, h = min(WIDTH, m.vis.global_.offwidth), min(HEIGHT, m.vis.global_.offheight)
                self.renderer = mujoco.Renderer(m, h, w)
            except Exception as exc:
                say(f"--frames: offscreen rendering failed ({exc}); no frames")

    def __call__(self, k: int) -> None:
        if not self.started:
            self._start()
        if self.viewer is not None:
            self._sync(k)
        if self.renderer is not None and k % self.every == 0:
            try:
                self.renderer.update_scene(self.plant.data, camera=self.cam)
                self._save(self.renderer.render())
            except Exception as exc:
                say(f"--frames: rendering stopped after {self.written} frames ({exc})")
                self.renderer = None

    def _sync(self, k: int) -> None:
        """Show tick k, paced to real time so a person can follow it."""
        if not self.viewer.is_running():
            self.viewer = None
            return
        self.viewer.sync()
        self.plant.forget_forward()  # the viewer may have perturbed the data or toggled model options
        ahead = (k + 1) * self.cfg.robot.dt_s - (time.monotonic() - self.wall0)
        if ahead > 0.0:
            time.sleep(ahead)

    def _save(self, rgb: np.ndarray) -> None:
        from matplotlib.image import imsave

        imsave(self.frames_dir / f"frame_{self.written:05d}.png", rgb)
        self.written += 1

    def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
        if self.renderer is not None:
            self.renderer.close()
        if self.written:
            gl = os.environ.get("MUJOCO_GL", "")
            say(f"--frames: wrote {self.written} PNG frames to {self.frames_dir} (offscreen, MUJOCO_GL={gl})")
