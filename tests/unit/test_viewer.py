"""`upaa sim --frames DIR` and `--view`: frames or a clear skip message, and never a crash."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from upaa.common.config import load_config
from upaa.services.robot.sim.viewer import Looker

PNG = b"\x89PNG\r\n\x1a\n"
SHORT = ["--set", "task.distance=0.1", "--quiet"]  # 1 s of pushing


def sim(tmp_path: Path, *args: str, **env: str | None) -> subprocess.CompletedProcess[str]:
    environ = {k: v for k, v in {**os.environ, **env}.items() if v is not None}
    cmd = [sys.executable, "-m", "upaa", "sim", "--env", "mujoco", *SHORT, *args]
    return subprocess.run(cmd, env=environ, capture_output=True, text=True, timeout=300, cwd=tmp_path)


def test_frames_are_written_or_skipped_with_a_message(tmp_path):
    out = tmp_path / "frames"
    run = sim(tmp_path, "--frames", str(out))
    assert run.returncode == 0, run.stderr
    frames = sorted(out.glob("*.png")) if out.exists() else []
    if frames:
        assert len(frames) >= 10  # one per 50 ms of sim time
        assert all(f.read_bytes()[:8] == PNG for f in frames)
        assert "wrote" in run.stderr
    else:
        assert "no offscreen OpenGL" in run.stderr or "rendering failed" in run.stderr, run.stderr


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
