"""`upaa record` of a running `upaa up`-style system to MCAP, then replay, echo, plot, and a cut file."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.integration import procs
from upaa.common.config import load_config
from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.services import cli
from upaa.services.recording import mcap_file, plot, recorder, replay
from upaa.services.recording.mcap_file import Recording, TruncatedRecordingWarning
from upaa.services.runs import distributed as up
from upaa.services.runs.distributed import System
from upaa.services.shell import zenoh_config

pytestmark = pytest.mark.integration

KEYS = Keys("r0")
# The replay-timing test: the recording's first WINDOW_S of log time, replayed at 1x and 4x. Long
# enough that 4x (0.5 s) and 1x (2 s) stay apart by more than the slack.
WINDOW_S = 2.0
PACING_SLACK_S = 0.2  # one late wake-up of the replaying thread on a loaded 2-core machine
TOPICS = {KEYS.state, KEYS.speedj, KEYS.truth, KEYS.telemetry, KEYS.limits, KEYS.p_plus}


class Recorded:
    def __init__(self, path: Path, states: dict, config_hash: str) -> None:
        self.path, self.states, self.config_hash = path, states, config_hash


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Iterator[Recorded]:
    """A short lockstep pointmass run of `upaa up` recorded by the `upaa record` CLI in a child process.

    The recorder starts once the router is up and before the services (a hook on the distributed
    runner's spawn), so that it holds every message from state(0) on. UPAA_RT_FIFO=realtime, as
    docs/recording.md advises: lockstep services under SCHED_FIFO, flat out on 2 cores, starve this
    process's status query and the recorder.
    """
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    cfg = load_config(overrides=['robot.env="pointmass"', "task.distance=0.1"])
    children: list[procs.Child] = []
    spawn = up.spawn

    def spawn_after_recorder(name, args, workdir, **kwargs):
        if name != "router" and not children:
            endpoint = args[args.index("--connect") + 1]
            children.append(procs.start_module("upaa", "record", str(path), "--router", endpoint,
                                               "--duration", "120"))  # fmt: skip
            children[0].wait_for_line(r"^upaa record: recording upaa/r0/\*\* ", timeout_s=30)
        return spawn(name, args, workdir, **kwargs)

    system = System(cfg, "lockstep")
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(up, "spawn", spawn_after_recorder)
            mp.setenv("UPAA_RT_FIFO", "realtime")
            system.start()
        (child,) = children
        try:
            end = system.wait_for_end(timeout_s=120)
            time.sleep(0.5)  # a few ticks past the end
            hash_ = system.status("robot").config_hash
        finally:
            code = child.stop(timeout_s=30)  # SIGTERM: the recorder finishes the file
        assert code == 0, child.output()
        states = {k: v for k, v in system.collector.state.copy().items() if k <= end}  # the run proper
    finally:
        system.close()
        for c in children:
            c.stop()
    summary = json.loads(child.output().splitlines()[-1])
    assert summary["messages"] > 1000 and summary["channels"] == len(TOPICS), summary
    yield Recorded(path, states, hash_)


def read_all(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        meta = [m for m in reader.iter_metadata()]
        msgs = [(schema, chan, json.loads(msg.data), msg) for schema, chan, msg in reader.iter_messages()]
    return header, summary, meta, msgs


def test_the_mcap_library_reads_channels_schemas_messages_and_the_header(recorded) -> None:
    header, summary, meta, msgs = read_all(recorded.path)
    assert header.library == f"upaa {mcap_file.upaa_version()}"
    (m,) = [m for m in meta if m.name == "upaa"]
    assert m.metadata["config_hash"] == recorded.config_hash and m.metadata["upaa_version"] == "0.1.0"
    assert m.metadata["services"] == "controller,estimator,robot,supervisor"
    assert {c.topic for c in summary.channels.values()} == TOPICS
    for c in summary.channels.values():
        schema = summary.schemas[c.schema_id]
        assert c.message_encoding == "json" and schema.encoding == "jsonschema"
        js = json.loads(schema.data)
        assert js["type"] == "object" and schema.name == js["title"] == f"upaa.{c.metadata['upaa_schema']}"
    state_schema = json.loads(next(s for s in summary.schemas.values() if s.name == "upaa.state").data)
    assert state_schema["properties"]["actual_TCP_force"] == {
        "type": "array", "items": {"type": "number"}, "minItems": 6, "maxItems": 6}  # fmt: skip
    # every message is the decoded message, every field present, arrays as lists
    by_topic: dict[str, list] = {}
    for schema, channel, data, msg in msgs:
        js = json.loads(schema.data)
        assert set(data) == set(js["required"]) and data["s"] == js["properties"]["s"]["const"]
        by_topic.setdefault(channel.topic, []).append((data, msg))
    states = by_topic[KEYS.state]
    seqs = [d["seq"] for d, _ in states]
    # lockstep: every tick from state(0), once each; state(0) itself the robot sends again every 0.1 s
    # until speedj(0) answers it (services/robot/service.py: a peer may still be subscribing)
    resent = seqs.index(1) - 1 if 1 in seqs else 0
    assert seqs == [0] * resent + list(range(len(seqs) - resent)) and len(seqs) > 300, f"{resent} re-sends"
    assert resent < 50, f"state(0) sent {resent + 1} times: the controller took over 5 s to answer"
    for d, _ in states[: len(recorded.states)]:  # exactly what the system's own recorder decoded
        assert d == codec.as_dict(recorded.states[d["seq"]])
    assert [m.sequence for _, m in states] == list(range(len(states)))
    times = [m.log_time for *_, m in msgs]
    assert times == sorted(times) and summary.statistics.message_count == len(msgs)


def subscribe_all(endpoint: str):
    """A client session collecting (key, payload bytes) of upaa/r0/** in arrival order."""
    got: list[tuple[str, bytes]] = []
    session = zenoh_config.open_session(zenoh_config.build("client", connect=[endpoint]))
    session.declare_subscriber(KEYS.all, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    return session, got


def wait_for(pred, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.02)


def test_replay_republishes_every_message_in_order_in_the_wire_format(recorded, router) -> None:
    expected = [(m.key, m.data) for m in Recording(recorded.path).messages()]
    session, got = subscribe_all(router)
    try:
        stats = replay.replay(recorded.path, router, rate=None)
        wait_for(lambda: len(got) >= len(expected), 10.0)
    finally:
        session.close()
    assert stats.messages == len(expected) and stats.truncated == "" and stats.skipped == 0
    assert len(got) == len(expected)
    assert [k for k, _ in got] == [k for k, _ in expected]
    for (_, payload), (_, data) in zip(got, expected, strict=True):
        assert codec.as_dict(codec.decode_any(payload)) == data
    # bit for bit the msgpack a service sent: the recorded state equals the system's own
    first_state = next(p for k, p in got if k == KEYS.state)
    seq = codec.decode_any(first_state).seq
    assert first_state == codec.encode(recorded.states[seq])


def test_replay_keeps_the_recorded_timing_or_goes_faster(recorded, router) -> None:
    msgs = list(Recording(recorded.path).messages())
    window = [m for m in msgs if m.log_time_ns - msgs[0].log_time_ns <= WINDOW_S * 1e9]
    cut = recorded.path.parent / "first-window.mcap"
    _rewrite(recorded.path, cut, len(window))
    span = (window[-1].log_time_ns - window[0].log_time_ns) * 1e-9
    flat_out = replay.replay(cut, router, rate=None)  # what the messages cost without pacing
    slow = replay.replay(cut, router, rate=1.0)
    fast = replay.replay(cut, router, rate=4.0)
    print(
        f"replay of {len(window)} messages over {span:.3f} s: flat out {flat_out.duration_s:.3f} s, "
        f"1x {slow.duration_s:.3f} s, 4x {fast.duration_s:.3f} s"
    )
    assert flat_out.messages == slow.messages == fast.messages == len(window)
    assert span > 0.8 * WINDOW_S  # the recording covers the window (a lockstep run of several seconds)
    # Paced on the recorded log times from the first message, absolutely (a late wake-up is caught up,
    # never accumulated): never early, and late by at most the un-paced cost of the messages plus one
    # wake-up on a loaded machine (PACING_SLACK_S).
    for rate, run in ((1.0, slow), (4.0, fast)):
        late_s = run.duration_s - span / rate
        assert 0.0 <= late_s <= flat_out.duration_s + PACING_SLACK_S, (rate, run)
    assert fast.duration_s < 0.5 * slow.duration_s  # 4x is not 1x: the bounds above leave no doubt


def _rewrite(src: Path, dst: Path, n: int) -> None:
    """The first n messages of src as a whole file of its own (a test helper, via the recorder's writer)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(out)
        w.start(library=reader.get_header().library)
        ids = {}
        for sid, s in summary.schemas.items():
            ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        chans = {cid: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id], c.metadata)
                 for cid, c in summary.channels.items()}  # fmt: skip
        for i, (_, channel, msg) in enumerate(reader.iter_messages()):
            if i >= n:
                break
            w.add_message(chans[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()


def test_upaa_echo_decodes_the_replayed_messages(recorded, router) -> None:
    states = [m.data for m in Recording(recorded.path).messages() if m.key == KEYS.state][:3]
    echo = procs.start_module("upaa", "echo", "robot/state", "--router", router, "--count", "3")
    try:
        probe = zenoh_config.open_session(zenoh_config.build("client", connect=[router]))
        try:  # echo's subscriber is known to the router once a publisher on its key matches
            pub = probe.declare_publisher(KEYS.state)
            wait_for(lambda: pub.matching_status.matching, 20.0)
            assert pub.matching_status.matching, echo.output()
        finally:
            probe.close()
        replay.replay(recorded.path, router, rate=None)
        echo.popen.wait(20)
    finally:
        echo.stop()
    lines = [json.loads(line) for line in echo.output().splitlines() if line.startswith("{")]
    assert [{k: v for k, v in d.items() if k != "key"} for d in lines] == states
    assert all(d["key"] == KEYS.state for d in lines)


def test_a_truncated_recording_replays_up_to_the_cut_with_a_warning(recorded, router, tmp_path) -> None:
    full = [(m.key, m.data) for m in Recording(recorded.path).messages()]
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(recorded.path, cut)
    with open(cut, "r+b") as f:
        f.truncate(cut.stat().st_size * 6 // 10)
    rec = Recording(cut)
    with pytest.warns(TruncatedRecordingWarning, match="truncated"):
        part = [(m.key, m.data) for m in rec.messages()]
    assert 0 < len(part) < len(full) and part == full[: len(part)] and rec.truncated
    session, got = subscribe_all(router)
    try:
        with pytest.warns(TruncatedRecordingWarning):
            stats = replay.replay(cut, router, rate=None)
        wait_for(lambda: len(got) >= len(part), 10.0)
    finally:
        session.close()
    assert stats.messages == len(part) == len(got) and stats.truncated
    # the CLI says so on stderr, and still succeeds
    child = procs.start_module("upaa", "replay", str(cut), "--router", router, "--rate", "max")
    try:
        child.popen.wait(60)
    finally:
        code = child.stop()
    assert code == 0, child.output()
    assert any(line.startswith("upaa replay: warning: ") and "truncated" in line
               for line in child.output().splitlines()), child.output()  # fmt: skip


def test_replay_refuses_a_router_with_a_live_system(recorded) -> None:
    cfg = load_config(overrides=['robot.env="pointmass"', "task.distance=0.1"])
    with System(cfg, "lockstep") as system:
        s = zenoh_config.open_session(zenoh_config.build("client", connect=[system.endpoint]))
        try:
            procs.wait_for_token(s, KEYS.alive("robot"), timeout_s=60)
        finally:
            s.close()
        with pytest.raises(mcap_file.RecordingError, match="alive"):
            replay.replay(recorded.path, system.endpoint, rate=None)


def test_plot_draws_fig3_from_the_recording(recorded, tmp_path, monkeypatch) -> None:
    from upaa.services.runs import plotting

    seen: list[list[tuple[str, str, str]]] = []
    close = plotting.plt.close

    def spy(fig):
        seen.append([(ax.get_title(), ax.get_ylabel(), ax.get_xlabel()) for ax in fig.axes])
        close(fig)

    monkeypatch.setattr(plotting.plt, "close", spy)
    assert cli.main(["plot", str(recorded.path), "--out", str(tmp_path)]) == 0
    png = tmp_path / "run.fig3.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    (axes,) = seen
    assert [a[0] for a in axes] == ["run: pose along Y", "run: requested power", "run: valve gain"]
    assert [a[1] for a in axes] == ["position [m]", "power [W]", r"$\gamma$ [-]"]
    assert axes[2][2] == "task time [s]"
    data, axis, _ = plot.load_series(recorded.path)
    assert axis == 1 and data["running"].any()
    assert np.isfinite(data["box"]).all() and np.all(np.diff(data["t"]) > 0)
    assert len(data["t"]) >= len(recorded.states)  # every recorded tick, the run and past its end


def test_record_and_replay_cli_errors_are_one_line() -> None:
    port = zenoh_config.free_port()
    child = procs.start_module("upaa", "replay", "/nonexistent.mcap", "--router",
                               zenoh_config.endpoint(port))  # fmt: skip
    try:
        child.popen.wait(60)
    finally:
        code = child.stop()
    assert code == 1 and child.output().startswith("upaa replay: ")


@pytest.fixture(autouse=True)
def _no_threads_left() -> Iterator[None]:
    before = {t.ident for t in threading.enumerate()}
    yield
    time.sleep(0.1)
    left = [t for t in threading.enumerate() if t.ident not in before and t.name.startswith("mcap")]
    assert not left, left


def test_record_stops_after_its_duration_and_reports_progress_every_second(router, tmp_path) -> None:
    seen: list[tuple[int, float]] = []
    t0 = time.monotonic()
    stats = recorder.record(tmp_path / "idle.mcap", router, duration_s=2.5,
                             progress=lambda st, s: seen.append((st.messages, s)))  # fmt: skip
    took = time.monotonic() - t0
    assert 2.5 <= took < 2.5 + 5.0  # the upper bound only catches a hang (status polls at close)
    assert [round(s) for _, s in seen] == [1, 2] and stats.messages == 0
    idle = Recording(tmp_path / "idle.mcap")
    assert list(idle.messages()) == [] and idle.truncated == ""  # a whole, empty file


def test_the_progress_line_off_a_terminal_comes_every_10_s(capsys) -> None:
    progress = recorder.RecordProgress()
    stats = recorder.RecordStats("x.mcap", messages=42, channels=3)
    for s in (1.0, 5.0, 9.9, 10.0, 15.0, 20.1):
        progress(stats, s)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["upaa record: 42 messages on 3 keys (10 s)", "upaa record: 42 messages on 3 keys (20 s)"]


def test_the_upaa_up_cli_recorded_by_upaa_record_opens_replays_and_plots(router, tmp_path) -> None:
    """The user's path, every step a CLI process: `upaa up` (realtime), `upaa record` beside it, then
    the file through the mcap library, `upaa replay` into another router, and `upaa plot`."""
    out = tmp_path / "up.mcap"
    rec, ended = record_upaa_up(out)
    assert rec.returncode == 0 and not ended, (rec.stderr, ended)
    summary = json.loads(rec.stdout.strip().splitlines()[-1])
    # 2 s at 500 Hz on every key
    assert summary["messages"] > 1000 and summary["channels"] >= len(TOPICS), summary
    header, _, meta, msgs = read_all(out)
    assert header.library.startswith("upaa ") and len(msgs) == summary["messages"]
    assert {chan.topic for _, chan, _, _ in msgs} >= TOPICS
    (m,) = [m for m in meta if m.name == "upaa"]
    assert m.metadata["config_hash"] == summary["config_hash"] != ""
    replayed = upaa_cli("replay", str(out), "--router", router, "--rate", "max")
    assert replayed.returncode == 0, replayed.stderr
    assert json.loads(replayed.stdout.strip().splitlines()[-1])["messages"] == summary["messages"]
    plotted = upaa_cli("plot", str(out))
    assert plotted.returncode == 0, plotted.stderr
    assert (tmp_path / "up.fig3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def upaa_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "upaa", *args], cwd=procs.REPO, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def record_upaa_up(out: Path) -> tuple[subprocess.CompletedProcess, str]:
    """`upaa record` for 2 s of a realtime `upaa up`; with the output of `upaa up` if it ended first."""
    port = zenoh_config.free_port()
    system = procs.start_module("upaa", "up", "--env", "pointmass", "--port", str(port), "--exit-on-veto",
                                "--set", "task.distance=1.0")  # fmt: skip
    try:
        system.wait_for_line(r"^upaa up: router on tcp/127\.0\.0\.1:\d+$", timeout_s=120)
        rec = upaa_cli("record", str(out), "--router", zenoh_config.endpoint(port), "--duration", "2")
        ended = system.output() if system.popen.poll() is not None else ""
    finally:
        system.stop(timeout_s=30)
    return rec, ended
