"""The wheel works anywhere: built from the checkout's files, installed into a fresh venv outside it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import NamedTuple

import pytest

REPO = Path(__file__).resolve().parents[2]
PUSH = ["--env", "pointmass", "--set", "task.distance=0.1"]  # 1 s of push: the run, not the physics


class Installed(NamedTuple):
    wheel: Path
    bin: Path  # the fresh venv's bin/
    elsewhere: Path  # a folder outside the checkout, the commands' working directory


def tracked_files() -> list[str]:
    """What a clone holds: tracked files and new ones not ignored (no venv, caches or outputs)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=REPO, capture_output=True, check=True)  # fmt: skip
    return [f for f in out.stdout.decode().split("\0") if f and (REPO / f).is_file()]


def clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith(("UPAA", "PYTHON", "VIRTUAL_ENV"))}


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for name in tracked_files():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", str(tmp / "dist"), str(src)], check=True, timeout=900)
    (wheel,) = (tmp / "dist").glob("upaa-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "--disable-pip-version-check", "-q", "install",
                    str(wheel)], check=True, timeout=1800, env=clean_env())  # fmt: skip
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return Installed(wheel, venv / "bin", elsewhere)


def run(inst: Installed, *argv: str, timeout_s: float = 300) -> subprocess.CompletedProcess:
    cmd = [str(inst.bin / argv[0]), *argv[1:]]
    return subprocess.run(cmd, cwd=inst.elsewhere, capture_output=True, text=True, timeout=timeout_s,
                          env=clean_env(), stdin=subprocess.DEVNULL)  # fmt: skip


def test_the_wheel_holds_one_upaa_package_with_every_subpackage_and_no_credentials(installed):
    names = zipfile.ZipFile(installed.wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"upaa", installed.wheel.name.split("-py3")[0] + ".dist-info"}
    packages = sorted(str(p.parent.relative_to(REPO)) for root in ("common", "services")
                      for p in (REPO / root).rglob("__init__.py"))  # fmt: skip
    assert len(packages) > 15
    assert [p for p in packages if f"upaa/{p}/__init__.py" not in names] == []
    assert "upaa/services/shell/zenoh-acl.json5" in names  # the default access control ships
    assert [n for n in names if n.endswith((".password", "users.txt"))] == []
    assert [n for n in names if n.endswith(".toml")] == []  # the defaults are code; the file is a copy


def test_outside_the_checkout_only_upaa_imports_and_python_m_upaa_works(installed):
    py = "python"
    code = "from upaa.services.shell import security\nfrom upaa.common import config\n"
    code += "print(security.DEFAULT_ACL, config.__file__)"
    out = run(installed, py, "-c", code)
    assert out.returncode == 0, out.stderr
    acl, config = out.stdout.split()
    assert Path(acl).is_file() and "site-packages" in acl and "site-packages" in config
    assert not Path(config).is_relative_to(REPO)
    for old in ("common", "services"):
        gone = run(installed, py, "-c", f"import {old}")
        assert gone.returncode != 0 and "ModuleNotFoundError" in gone.stderr
    help_ = run(installed, py, "-m", "upaa", "--help")
    assert help_.returncode == 0 and "sim" in help_.stdout and "experiment" in help_.stdout


def test_upaa_sim_and_a_short_upaa_up_run_from_the_wheel_and_agree(installed):
    sim = run(installed, "upaa", "sim", *PUSH, "--quiet", "--summary", "sim.json")
    assert sim.returncode == 0, sim.stderr
    up = run(installed, "upaa", "up", *PUSH, "--mode", "lockstep", "--port", "0", "--exit-on-veto",
             "--summary", "up.json", timeout_s=600)  # fmt: skip
    assert up.returncode == 0, up.stderr[-3000:]
    s = json.loads((installed.elsewhere / "sim.json").read_text())
    u = json.loads((installed.elsewhere / "up.json").read_text())
    assert s["running_ticks"] > 400 and not s["vetoed"] and s["box_travel_m"] > 0.02
    # lockstep equals the in-process run bit for bit, so their summaries agree exactly
    same = (
        "ticks",
        "median_abs_eps",
        "peak_requested_power_w",
        "final_p_plus_w",
        "box_travel_m",
        "tank_min_j",
    )
    assert {k: u[k] for k in same} == {k: s[k] for k in same}
