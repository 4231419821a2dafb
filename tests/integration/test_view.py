"""`upaa view` against a real system: what it logs equals the Zenoh messages, and a browser shows it."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.integration import chromium
from upaa.common.config import load_config
from upaa.common.wire.messages import Lifecycle
from upaa.services.runs.distributed import System
from upaa.services.shell import client, zenoh_config
from upaa.services.view import mapping

pytestmark = pytest.mark.integration
rr = pytest.importorskip("rerun", reason="upaa[view] (rerun-sdk) is not installed")
RATE_HZ = 50.0
RUNNING_TICKS = 1500  # of the lockstep run before the kill: 3 s of robot time
VIEWER_LOAD_S = 180.0  # the viewer's wasm loads in about 25 s on 2 busy cores
DRAW_S = 150.0  # then it connects, receives and draws
# The plots fill the right three fifths of the window with lines, legends and axes: about 2500 colours
# there. Rerun's welcome page (no data yet) has about 460, its loading page about 320.
PLOT_COLOURS = 1500
SIZE = (1280, 800)  # the browser window [px]
# The page draws every sample it gets; with software WebGL on 2 busy cores, 50 a second keep its main
# thread so busy that a screenshot waits minutes. 10 a second still show the run moving.
BROWSER_RATE_HZ = 10.0
# The application runs: its wasm has been fetched, and the loading text (shown while it compiles) is
# hidden again. (The page starts with that text hidden: the fetch tells the two apart.)
APP_STARTED = (
    "performance.getEntriesByType('resource').some(e => e.name.includes('.wasm'))"
    " && document.getElementById('center_text').classList.contains('hidden')"
)


def rrd_rows(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """entity -> [(tick, {component: value})] of every temporal row in a Rerun file, in tick order."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for chunk in RrdReader(path).stream():
        if "tick" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        cols = [n for n in batch.schema.names if ":" in n]  # Archetype:component
        ticks = batch.column("tick").cast("int64").to_pylist()
        values = {n: batch.column(n).to_pylist() for n in cols}
        out = rows.setdefault(chunk.entity_path.lstrip("/"), [])
        out += [(t, {n: values[n][i] for n in cols}) for i, t in enumerate(ticks)]
    return {e: sorted(r, key=lambda x: x[0]) for e, r in rows.items()}


class Viewed:
    def __init__(self, rows, state, telemetry, limits, box, stats, wall_s, veto_seq) -> None:
        self.rows, self.state, self.telemetry, self.limits, self.box = rows, state, telemetry, limits, box
        self.stats, self.wall_s, self.veto_seq = stats, wall_s, veto_seq


@pytest.fixture(scope="module")
def viewed(tmp_path_factory) -> Iterator[Viewed]:
    """A lockstep point-mass push with a view attached through its own client session (as `upaa view`
    joins) once the router is up and before the services start (a hook on the distributed runner's
    spawn), saving to an .rrd file; killed after RUNNING_TICKS running ticks, so a veto is in it."""
    from upaa.services.runs import distributed as up
    from upaa.services.view.viewer import View

    rrd = tmp_path_factory.mktemp("view") / "view.rrd"
    cfg = load_config(overrides=['robot.env="pointmass"', "task.distance=5.0"])  # 50 s: the kill ends it
    sessions: list[Any] = []
    spawn = up.spawn
    system = System(cfg, "lockstep")
    with View(cfg, serve=False, save=rrd, rate_hz=RATE_HZ) as view:

        def spawn_after_view(name, args, workdir, **kwargs):
            if name != "router" and not sessions:
                endpoint = args[args.index("--connect") + 1]
                sessions.append(zenoh_config.open_session(zenoh_config.build("client", connect=[endpoint])))
                view.attach(sessions[0], cfg.robot.id)
            return spawn(name, args, workdir, **kwargs)

        try:
            t0 = time.monotonic()
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(up, "spawn", spawn_after_view)
                system.start()
            col, deadline = system.collector, time.monotonic() + 300
            while sum(1 for k in list(col.telemetry) if col.telemetry[k][0].running) < RUNNING_TICKS:
                assert time.monotonic() < deadline, "the run did not reach its running ticks"
                system.check_alive()
                time.sleep(0.1)
            sent = client.kill(system.endpoint, cfg.robot.id, reason="view-test", wait_s=10.0)
            assert sent.matched, "the supervisor's kill subscriber was not found"
            end = system.wait_for_end(timeout_s=120)
            time.sleep(0.5)  # a few samples past the veto
            system.close()  # publishers first: then the collector holds every message the view got
            stats = view.close()
            wall_s = time.monotonic() - t0
            veto = col.veto()
            assert veto is not None and veto.veto_reason == "kill" and veto.seq <= end, (veto, end)
            data = (col.state.copy(), {k: t for k, (t, _) in col.telemetry.copy().items()}, col.limits.copy(),
                    col.box.copy())  # fmt: skip
        finally:
            system.close()
            for session in sessions:
                session.close()
    yield Viewed(rrd_rows(rrd), *data, stats, wall_s, veto.seq if veto else -1)


def scalars(row: dict[str, Any]) -> tuple[float, ...]:
    return tuple(row["Scalars:scalars"])


def test_every_entity_is_logged_down_sampled_with_the_values_of_the_zenoh_messages(viewed) -> None:
    rows = viewed.rows
    assert set(rows) == {*mapping.SERIES, *mapping.SCALAR, "world/tcp", "world/box", "events"}
    assert viewed.stats.undecodable == 0
    for entity, name in mapping.TELEMETRY_SERIES.items():
        got = rows[entity]
        assert len(got) >= 5, entity  # a loaded machine runs the view thread seldom: see the rate check
        for tick, row in got:  # exactly the float64 values the controller sent at that tick
            assert scalars(row) == tuple(getattr(viewed.telemetry[tick], name)), (entity, tick)
    for tick, row in rows["power/p_plus"]:
        assert scalars(row) == tuple(viewed.limits[tick].p_plus_w)
    for tick, row in rows["tank/energy_j"]:
        assert scalars(row) == (viewed.limits[tick].tank_energy_j,)
    for tick, row in rows["force/sensor"]:
        assert scalars(row) == tuple(viewed.state[tick].actual_TCP_force[:3])
    # Rerun keeps 3D positions as float32: equal to the message's values rounded to float32
    for tick, row in rows["world/tcp"]:
        assert row["Points3D:positions"] == [list(np.float32(viewed.state[tick].actual_TCP_pose[:3]))]
    for tick, row in rows["world/box"]:
        assert row["Boxes3D:centers"] == [list(np.float32(viewed.box[tick]))]
        assert row["Boxes3D:half_sizes"] == [[float(np.float32(0.1))] * 3]  # scenario.box_size_m / 2
    # down-sampled: at most RATE_HZ samples a second of each key (+1 for the final flush), whatever
    # rate the lockstep run went at; and the view saw the whole run, not one burst
    telemetry_ticks = [t for t, _ in rows["eps"]]
    assert len(telemetry_ticks) <= RATE_HZ * viewed.wall_s + 2
    assert len(telemetry_ticks) < len(viewed.telemetry) and telemetry_ticks == sorted(set(telemetry_ticks))
    running = sorted(k for k, t in viewed.telemetry.items() if t.running)
    assert telemetry_ticks[0] <= running[len(running) // 10] and telemetry_ticks[-1] >= running[-1]


def test_the_lifecycle_the_kill_and_the_veto_are_events_at_their_ticks(viewed) -> None:
    events = [(t, row["TextLog:level"][0], row["TextLog:text"][0]) for t, row in viewed.rows["events"]]
    texts = [text for _, _, text in events]
    assert "lifecycle ARMED -> RUNNING" in texts and "kill from cli: view-test" in texts, events
    assert (viewed.veto_seq, "ERROR", "veto kill") in events  # the supervisor's Veto message, its tick
    (run_tick,) = [t for t, _, text in events if text == "lifecycle ARMED -> RUNNING"]
    assert viewed.limits[run_tick].lifecycle == Lifecycle.RUNNING  # the first sample that said so
    stopped = [(t, level) for t, level, text in events if text == "lifecycle RUNNING -> STOPPED (kill)"]
    assert len(stopped) == 1 and stopped[0][0] >= viewed.veto_seq and stopped[0][1] == "ERROR"


@pytest.mark.skipif(
    chromium.executable() is None, reason="chromium is not installed (apt-get install chromium)"
)
def test_a_headless_chromium_opens_the_viewer_during_a_run_and_shows_the_plots(tmp_path) -> None:
    """A realtime push on the point mass (the lighter plant: SwiftShader draws on the same two cores);
    a view serving on 127.0.0.1; Chromium (WebGL on SwiftShader) opens the page while the box is
    pushed and takes a screenshot. UPAA_VIEW_SCREENSHOT=PATH keeps a copy."""
    from PIL import Image

    from upaa.services.view.viewer import View

    def colours(path: Path, left: float = 0.0) -> int:
        image = np.asarray(Image.open(path).convert("RGB"))
        return len(np.unique(image[:, int(left * image.shape[1]) :].reshape(-1, 3), axis=0))

    cfg = load_config(overrides=['robot.env="pointmass"', "task.duration_s=120", "task.back_and_forth=true",
                                 "task.distance=0.4"])  # fmt: skip
    shot = tmp_path / "view.png"
    with System(cfg, "realtime") as system, View(cfg, rate_hz=BROWSER_RATE_HZ) as view:
        session = zenoh_config.open_session(zenoh_config.build("client", connect=[system.endpoint]))
        browser = chromium.Chromium(*SIZE)
        try:
            view.attach(session, cfg.robot.id)
            tab = browser.open(view.url)
            opened = time.monotonic()
            started = browser.wait_for(tab, APP_STARTED, VIEWER_LOAD_S)
            print(f"viewer started: {started} after {time.monotonic() - opened:.0f} s", flush=True)
            counts, deadline = [], time.monotonic() + DRAW_S
            while not counts or (counts[-1] <= PLOT_COLOURS and time.monotonic() < deadline):
                time.sleep(5.0)  # it connects, receives and draws: welcome page first, then the plots
                counts.append(colours(browser.capture(tab, shot), left=0.4))
                print(f"viewer screenshot: {counts[-1]} colours in the plots' part", flush=True)
            ticks = max(system.collector.telemetry)
            requests = browser.requests()
        finally:
            browser.close()
            view.close()
            session.close()
    if os.environ.get("UPAA_VIEW_SCREENSHOT"):
        shutil.copyfile(shot, os.environ["UPAA_VIEW_SCREENSHOT"])
    assert ticks > 2000  # the run went on while the page was open
    assert any(u.startswith(f"http://127.0.0.1:{view.grpc_port}/") for u in requests), requests  # the data
    assert started, "the viewer's application did not start"
    assert np.asarray(Image.open(shot)).shape[:2] == SIZE[::-1] and shot.stat().st_size < 1_000_000
    assert counts[-1] > PLOT_COLOURS, counts
