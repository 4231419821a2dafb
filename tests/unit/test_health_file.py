"""The health file behind the container healthchecks: touched while the probe holds, gone after close."""

from __future__ import annotations

import os
import subprocess
import time

from upaa.services.shell.health import HealthFile

CHECK = 'test -n "$(find "$UPAA_HEALTH_FILE" -newermt \'-5 seconds\' 2>/dev/null)"'  # docker-compose.yml's


def healthy(path) -> bool:
    env = {"UPAA_HEALTH_FILE": str(path), "PATH": "/usr/bin:/bin"}
    return subprocess.run(["sh", "-c", CHECK], env=env).returncode == 0


def test_touched_while_the_probe_holds_and_removed_on_close(tmp_path):
    path, ok = tmp_path / "upaa.health", [False]
    health = HealthFile(path, lambda: ok[0], period_s=0.05).start()
    try:
        time.sleep(0.3)
        assert not path.exists() and not healthy(path)  # not joined yet: no file, unhealthy
        ok[0] = True
        time.sleep(0.3)
        assert path.exists() and healthy(path)  # positive control: the same check passes now
        ok[0] = False
        before = path.stat().st_mtime_ns
        time.sleep(0.3)
        assert path.stat().st_mtime_ns == before  # the router lost sight of it: no longer touched
    finally:
        health.close()
    assert not path.exists()


def test_the_compose_check_fails_on_an_old_file(tmp_path):
    path = tmp_path / "upaa.health"
    path.write_text("1\n")
    assert healthy(path)
    old = time.time() - 10.0
    os.utime(path, (old, old))
    assert not healthy(path)
