"""`upaa sim`'s own outputs: the summary's telemetry_sha256 with --digests."""

import json
import os
import subprocess
import sys

from upaa.common.config import load_config
from upaa.services.runs.inprocess import run_inprocess, telemetry_sha256


def test_upaa_sim_digests_hash_the_same_run_as_the_runner_and_a_changed_one_differently(tmp_path):
    """`upaa sim --digests` puts the run's telemetry_sha256 in its summary: the in-process runner's own,
    and another one for a run that differs (the control)."""
    sets = ['robot.env="pointmass"', "task.distance=0.05"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("UPAA__")}
    hashes = []
    for extra in ([], ["task.speed=0.09"]):
        out = tmp_path / f"summary{len(hashes)}.json"
        args = [a for s in [*sets, *extra] for a in ("--set", s)]
        command = [sys.executable, "-m", "upaa", "sim", "--quiet", "--digests", *args, "--summary", str(out)]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
        assert done.returncode == 0, done.stderr
        hashes.append(json.loads(out.read_text())["telemetry_sha256"])
    local = run_inprocess(load_config(overrides=sets, controller="upaa"), record_digests=True)
    assert hashes[0] == local.summary["telemetry_sha256"] == telemetry_sha256(local.digests) != hashes[1]
    assert "telemetry_sha256" not in run_inprocess(load_config(overrides=sets)).summary  # only when asked
