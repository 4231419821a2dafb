"""`upaa view`'s pure core and feed: messages to log calls, down-sampling, and the optional extra."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from upaa.common.model.kinematics import Ur10eKinematics
from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import (
    Kill,
    Lifecycle,
    Limits,
    Reset,
    RobotState,
    SpeedJ,
    Telemetry,
    Truth,
    Veto,
)
from upaa.services.shell.zenoh_config import free_port
from upaa.services.view import feed, mapping
from upaa.services.view.mapping import Scene, Seen, log_calls

REPO = Path(__file__).resolve().parents[2]
K = Keys("r0")
SCENE = Scene(0.1)
HOME_Q = (0.769154, -0.672766, 0.985704, -1.883735, -1.570796, 0.769154)  # the stand-in's home [rad]


def telemetry(seq: int) -> Telemetry:
    a = [np.array([0.1, 0.2, 0.3]) * (i + 1) + seq for i in range(12)]
    return Telemetry(seq, seq - 1, True, *a, np.array([0.5, 0.9, 1.0]), np.array([0.4, 0.8, 0.9]), 0.9,
                     np.zeros(3), 0.0, 1.0, 0.5)  # fmt: skip


def limits(seq: int, life: Lifecycle, holds: int = 0, hold_reason: str = "", veto_reason: str = "") -> Limits:
    return Limits(seq, np.array([1.0, 2.0, 3.0]), 0.9, 1.0, 5.0 + seq, life, bool(veto_reason), veto_reason,
                  hold_reason, holds)  # fmt: skip


def state(seq: int, q: np.ndarray) -> RobotState:
    return RobotState(seq * 0.002, seq, q, np.zeros(len(q)), np.array([0.1, 0.2, 0.3, 0, 0, 0]), np.zeros(6),
                      np.array([1.0, -2.0, 3.0, 0.1, 0.2, 0.3]))  # fmt: skip


def events(calls) -> list[tuple[int, str, str]]:
    return [(c.tick, *c.values) for c in calls if c.kind == "event"]


def test_telemetry_gives_every_per_axis_series_with_the_fields_values_at_its_tick():
    t = telemetry(42)
    calls, seen = log_calls(t, Seen(), SCENE)
    got = {c.entity: c for c in calls}
    assert set(got) == set(mapping.TELEMETRY_SERIES) and seen.tick == 42
    for entity, name in mapping.TELEMETRY_SERIES.items():
        assert got[entity].tick == 42 and got[entity].kind == "scalars"
        assert got[entity].values == tuple(getattr(t, name))  # every axis, exactly
    assert got["gamma/gamma_star"].values == (0.4, 0.8, 0.9)


def test_limits_give_p_plus_and_the_tank_and_an_event_only_when_the_lifecycle_changes():
    calls, seen = log_calls(limits(7, Lifecycle.RUNNING), Seen(lifecycle="RUNNING"), SCENE)
    assert {c.entity: c.values for c in calls} == {"power/p_plus": (1.0, 2.0, 3.0), "tank/energy_j": (12.0,)}
    assert events(calls) == []  # unchanged
    sequence = [limits(8, Lifecycle.HOLD, 1, "state"), limits(60, Lifecycle.ARMED, 1),
                limits(61, Lifecycle.RUNNING, 1), limits(90, Lifecycle.RUNNING, 2),
                limits(99, Lifecycle.STOPPED, 2, veto_reason="kill")]  # fmt: skip
    got = []
    for lim in sequence:
        calls, seen = log_calls(lim, seen, SCENE)
        got += events(calls)
    assert got == [
        (8, "WARN", "lifecycle RUNNING -> HOLD (state stale)"),
        (60, "INFO", "lifecycle HOLD -> ARMED"),
        (61, "INFO", "lifecycle ARMED -> RUNNING"),
        (90, "WARN", "holds 1 -> 2"),  # a whole hold between two samples still shows
        (99, "ERROR", "lifecycle RUNNING -> STOPPED (kill)"),
    ]
    assert seen == Seen(99, "STOPPED", 2)


def test_the_ur10e_is_drawn_through_its_joints_to_the_tcp_a_point_robot_only_as_its_tcp():
    kin = Ur10eKinematics()
    q = np.asarray(HOME_Q, dtype=float) + 0.1
    scene = Scene(0.1, mapping.ur10e_link_points())
    calls, _ = log_calls(state(5, q), Seen(), scene)
    got = {c.entity: c for c in calls}
    assert got["force/sensor"].values == (1.0, -2.0, 3.0)
    assert np.array_equal(got["world/tcp"].values, [[0.1, 0.2, 0.3]])
    arm = got["world/arm"].values
    assert arm.shape == (8, 3) and np.array_equal(arm[0], np.zeros(3))  # base, six joints, TCP
    np.testing.assert_allclose(arm[-1], kin.forward(q).p, atol=1e-12)
    assert len(set(map(tuple, arm.round(6)))) >= 6  # the joints are apart, not one point
    point, _ = log_calls(state(5, np.array([0.1, 0.2, 0.3])), Seen(), scene)
    assert {c.entity for c in point} == {"force/sensor", "world/tcp"}


def test_the_box_veto_kill_and_reset_and_what_is_not_shown():
    (box,), _ = log_calls(Truth(3, np.array([0.5, 0.6, 0.1])), Seen(), SCENE)
    assert box.entity == "world/box" and box.tick == 3
    assert np.array_equal(box.values[0], [0.5, 0.6, 0.1]) and np.array_equal(box.values[1], [0.1] * 3)
    seen = Seen(tick=77)
    assert events(log_calls(Veto(70, "valve", 1.0), seen, SCENE)[0]) == [(70, "ERROR", "veto valve")]
    assert events(log_calls(Kill(1.0, "cli", "operator"), seen, SCENE)[0]) == [
        (77, "ERROR", "kill from cli: operator")]  # fmt: skip
    assert events(log_calls(Reset(2.0, "cli"), seen, SCENE)[0]) == [(77, "INFO", "reset from cli")]
    assert log_calls(SpeedJ(3, np.zeros(6), 1.0), seen, SCENE) == ([], seen)


def test_the_sampler_keeps_the_newest_500_hz_sample_and_every_rare_one():
    s = feed.Sampler()
    for k in range(10):
        s.put(K.telemetry, f"tel{k}")
        s.put(K.state, f"state{k}")
        s.put(K.speedj, f"speedj{k}")  # not shown: not kept
    s.put(K.veto, "veto")
    s.put(K.kill, "kill")
    assert s.take() == ["state9", "tel9", "veto", "kill"] and s.received == 32
    assert s.take() == []  # taken once
    for k in range(feed.EVENTS_MAX + 5):
        s.put(K.reset, k)
    assert s.take() == list(range(5, feed.EVENTS_MAX + 5))  # a flood keeps the newest


def test_the_sampler_keeps_the_first_sample_of_each_new_lifecycle_between_two_takes():
    s = feed.Sampler(lambda key, item: item[1] if key == K.limits else None)
    for k, life in enumerate(["INIT", "ARMED", "RUNNING", "RUNNING", "RUNNING"]):
        s.put(K.limits, (k, life))  # a one-tick ARMED between two takes
    assert s.take() == [(0, "INIT"), (1, "ARMED"), (2, "RUNNING"), (4, "RUNNING")]  # changes, then the newest
    s.put(K.limits, (5, "RUNNING"))
    assert s.take() == [(5, "RUNNING")]  # control: no change, the newest only
    assert feed.Sampler().take() == []


class ListSink:
    def __init__(self) -> None:
        self.calls: list = []

    def apply(self, calls) -> None:
        self.calls += calls


class EndlessRing:
    """A subscriber's ring that refills as fast as it is read: a 500 Hz key read by a thread that waits
    for the GIL between reads. It runs dry only after `limit` reads."""

    def __init__(self, raw: bytes, limit: int = 10_000) -> None:
        self.sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: raw))
        self.limit, self.reads = limit, 0

    def try_recv(self) -> SimpleNamespace | None:
        self.reads += 1
        return None if self.reads > self.limit else self.sample

    def undeclare(self) -> None:
        pass


class RingSession:
    def __init__(self) -> None:
        self.rings: dict[str, EndlessRing] = {}

    def declare_subscriber(self, key, handler):
        msg = (
            Limits(7, np.full(3, 10.0), 1.0, 1.0, 5.0, Lifecycle.RUNNING)
            if key == K.limits
            else Truth(7, np.zeros(3))
        )
        self.rings[key] = EndlessRing(codec.encode(msg))
        return self.rings[key]


def test_a_live_pull_reads_each_ring_at_most_its_capacity_so_a_refilling_key_never_holds_the_view():
    """CI: under load the view's thread read a 500 Hz ring that refilled between two reads, never got to
    the end of it, and showed 3 telemetry samples in a whole run."""
    session = RingSession()
    live = feed.LiveFeed(session, "r0", ListSink(), SCENE)
    live.declare()
    live.pull()
    reads = {key.split("/", 2)[2]: ring.reads for key, ring in session.rings.items()}
    assert reads == {
        "robot/state": 1, "robot/truth": 1, "controller/telemetry": 1, "supervisor/limits": feed.PULL_MAX,
        **{tail: feed.PULL_MAX for tail in feed.EVENTS},
    }  # fmt: skip  # a live pull: at most PULL_MAX of a ring (CI: 2048 limits reads took 2.8 s)
    assert live.stats.received == 3 + (1 + len(feed.EVENTS)) * feed.PULL_MAX
    live.close()  # the last pull reads all each ring holds
    assert session.rings[K.limits].reads == feed.PULL_MAX + feed.LIMITS_KEPT
    assert all(session.rings[K.key(t)].reads == feed.PULL_MAX + feed.EVENTS_MAX for t in feed.EVENTS)
    control = EndlessRing(b"")
    while control.try_recv() is not None:  # read until empty, as the first version did
        pass
    assert control.reads == control.limit + 1  # it would have held the view this long


def test_a_recording_is_fed_at_the_view_rate_and_bad_messages_are_counted(tmp_path):
    from upaa.services.recording.recorder import McapRecorder

    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    for k in range(100):  # 2 ms apart: 0.2 s of log time
        rec._write(k * 2_000_000, K.telemetry, codec.encode(telemetry(k)))
    rec._write(100 * 2_000_000, K.veto, codec.encode(Veto(99, "valve", 1.0)))
    rec.close()
    sink = ListSink()
    stats = feed.feed_recording(path, sink, SCENE, rate_hz=50.0)
    ticks = sorted({c.tick for c in sink.calls if c.entity == "eps"})
    assert ticks == list(range(0, 100, 10)) + [99]  # every 20 ms, then the newest at the end
    assert events(sink.calls) == [(99, "ERROR", "veto valve")]
    assert stats.received == 101 and stats.shown == len(ticks) + 1
    every = ListSink()
    assert feed.feed_recording(path, every, SCENE, rate_hz=0).shown == 101
    bad = feed.Feeder(ListSink(), SCENE, codec.decode_any)
    bad.feed([b"\x00junk", codec.encode(telemetry(1))])
    assert (bad.stats.undecodable, bad.stats.shown) == (1, 1)


def test_the_core_install_does_not_pull_rerun_and_upaa_view_without_it_says_how_exit_2():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert not any("rerun" in d for d in project["dependencies"])
    assert any(d.startswith("rerun-sdk") for d in project["optional-dependencies"]["view"])
    code = (
        "import sys; sys.modules['rerun'] = None\nfrom upaa.services import cli\nsys.exit(cli.main(['view']))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert 'pip install "upaa[view]"' in out.stderr


def test_the_viewer_is_served_on_loopback_only():
    pytest.importorskip("rerun")
    from upaa.services.view import sink

    assert sink.BIND == "127.0.0.1"
    assert (
        sink.viewer_url(9090, 9876)
        == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    )


def test_upaa_view_refuses_options_that_would_show_nothing(capsys):
    pytest.importorskip("rerun")
    from upaa.services import cli

    assert cli.main(["view", "--rate-hz", "0"]) == 2  # live needs a rate; a recording may take 0
    assert "--rate-hz must be in (0, 500]" in capsys.readouterr().err
    assert cli.main(["view", "--no-serve"]) == 2
    assert "--no-serve needs --save" in capsys.readouterr().err


def test_the_rerun_cli_runs_with_its_usage_analytics_off(tmp_path):
    """Rerun's analytics are on by default (the control: a fresh configuration is not opted out); serve()
    starts its CLI opted out, from a configuration of its own, the user's untouched."""
    pytest.importorskip("rerun_cli")
    from upaa.services.view import sink

    def config(env: dict[str, str]) -> str:
        return subprocess.run([str(sink._cli()), "analytics", "config"], capture_output=True, text=True,
                              env=env, timeout=60).stdout  # fmt: skip

    fresh = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "fresh"), "XDG_DATA_HOME": str(tmp_path / "d")}
    assert '"analytics_enabled": false' not in config(fresh)
    child = sink.serve(free_port(), free_port(), tmp_path)
    try:
        environ = dict(
            v.split("=", 1) for v in Path(f"/proc/{child.proc.pid}/environ").read_text().split("\0") if v
        )
        assert environ["XDG_CONFIG_HOME"] == str(tmp_path / "config")
        assert json.loads(config(environ))["analytics_enabled"] is False
    finally:
        child.stop()
