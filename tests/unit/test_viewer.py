"""`upaa sim --frames DIR` and `--view`: frames or a clear skip message, and never a crash."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from matplotlib.image import imread

from upaa.common.config import load_config
from upaa.services.robot.sim.viewer import HEIGHT, OFFSCREEN_GL, PROBE, WIDTH, Looker

PNG = b"\x89PNG\r\n\x1a\n"
SHORT = ["--set", "task.distance=0.1", "--quiet"]  # 1 s of pushing


def sim(tmp_path: Path, *args: str, **env: str | None) -> subprocess.CompletedProcess[str]:
    environ = {k: v for k, v in {**os.environ, **env}.items() if v is not None}
    cmd = [sys.executable, "-m", "upaa", "sim", "--env", "mujoco", *SHORT, *args]
    return subprocess.run(cmd, env=environ, capture_output=True, text=True, timeout=300, cwd=tmp_path)


def offscreen_gl_here() -> list[str]:
    """The MUJOCO_GL backends that render on this machine without a display (the test's own probe)."""
    headless = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    return [gl for gl in OFFSCREEN_GL
            if subprocess.run([sys.executable, "-c", PROBE], env={**headless, "MUJOCO_GL": gl},
                              capture_output=True, timeout=120).returncode == 0]  # fmt: skip


def test_frames_are_written_headless_where_offscreen_gl_renders(tmp_path):
    """Headless (no DISPLAY): frames wherever EGL or OSMesa renders, else the documented fallback."""
    out = tmp_path / "frames"
    run = sim(tmp_path, "--frames", str(out), DISPLAY=None, WAYLAND_DISPLAY=None, MUJOCO_GL=None)
    assert run.returncode == 0, run.stderr
    assert '"box_travel_m"' in run.stdout  # the run itself went on
    backends = offscreen_gl_here()
    if not backends:  # this machine cannot render headless: the fallback, said plainly, and no frames
        assert "no offscreen OpenGL here (tried MUJOCO_GL=egl, osmesa); no frames" in run.stderr, run.stderr
        assert not (out.exists() and list(out.glob("*.png")))
        return
    frames = sorted(out.glob("*.png")) if out.exists() else []
    assert len(frames) >= 10, run.stderr  # one per 50 ms of sim time, over 1 s of pushing and the tare
    assert f"wrote {len(frames)} PNG frames to {out} (offscreen, MUJOCO_GL={backends[0]})" in run.stderr
    assert all(f.read_bytes()[:8] == PNG for f in frames)
    first, last = (imread(f) for f in (frames[0], frames[-1]))  # decodes: a valid PNG, not just its magic
    assert first.shape[:2] == (HEIGHT, WIDTH)
    for image in (first, last):  # not blank: a lit scene has many shades, a blank frame one
        assert image[..., :3].std() > 0.05 and len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 100
    assert np.abs(last[..., :3] - first[..., :3]).max() > 0.1  # the frames follow the run: the tool moved


def test_frames_without_a_working_gl_are_skipped_with_a_message(tmp_path):
    out = tmp_path / "frames"
    run = sim(tmp_path, "--frames", str(out), MUJOCO_GL="glfw", DISPLAY=None, WAYLAND_DISPLAY=None)
    assert run.returncode == 0, run.stderr
    assert "no offscreen OpenGL" in run.stderr, run.stderr
    assert not (out.exists() and list(out.glob("*.png")))
    assert '"box_travel_m"' in run.stdout  # the run itself went on


def test_view_without_a_display_says_so_and_runs_on(tmp_path):
    run = sim(tmp_path, "--view", DISPLAY=None, WAYLAND_DISPLAY=None)
    assert run.returncode == 0, run.stderr
    assert "no display" in run.stderr and '"box_travel_m"' in run.stdout


def test_the_point_mass_has_nothing_to_look_at(capsys, tmp_path):
    cfg = load_config(overrides=['robot.env="pointmass"'])
    looker = Looker(cfg, view=True, frames=str(tmp_path / "f"))
    looker(0)
    looker.close()
    assert "need the MuJoCo environment" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
