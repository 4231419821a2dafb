"""One view: the Rerun viewer server, the sinks, and a live feed or a recording, closed in order."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from upaa.common.config import Config
from upaa.services.runs.children import Child
from upaa.services.shell import zenoh_config
from upaa.services.view import sink as rsink
from upaa.services.view.feed import RATE_HZ, FeedStats, LiveFeed, feed_recording
from upaa.services.view.mapping import Scene, static_calls, ur10e_link_points


def scene_of(cfg: Config) -> Scene:
    """The box (and on MuJoCo the table) from the configuration; the arm is drawn whenever a state has
    the UR10e's six joints."""
    table = None
    if cfg.robot.env == "mujoco":
        import numpy as np

        from upaa.services.robot.sim import scene

        lay, half = scene.layout(cfg), np.array(scene.TABLE_HALF)
        table = (np.array([lay.box_start[0], 0.0, lay.table_top_z - half[2]]), half)
    return Scene(cfg.scenario.box_size_m / 2.0, ur10e_link_points(), table)


class View:
    """A context manager. serve: the web viewer on 127.0.0.1 (ports 0: free ones); save: an .rrd copy."""

    def __init__(self, cfg: Config, serve: bool = True, save: str | Path | None = None, grpc_port: int = 0,
                 web_port: int = 0, rate_hz: float = RATE_HZ) -> None:  # fmt: skip
        rsink.require_rerun()
        if not (serve or save):
            raise ValueError("a view needs a viewer to serve or a file to save to")
        self.cfg, self.serve_, self.save, self.rate_hz = cfg, serve, save, rate_hz
        self.grpc_port = grpc_port or zenoh_config.free_port()
        self.web_port = web_port or zenoh_config.free_port()
        self.server: Child | None = None
        self.sink: rsink.RerunSink | None = None
        self.feed: LiveFeed | None = None
        self._tmp = tempfile.TemporaryDirectory(prefix="upaa-view-")

    @property
    def url(self) -> str:
        return rsink.viewer_url(self.web_port, self.grpc_port) if self.serve_ else ""

    def __enter__(self) -> View:
        import rerun as rr

        try:
            sinks: list[Any] = []
            if self.serve_:
                self.server = rsink.serve(self.grpc_port, self.web_port, Path(self._tmp.name))
                sinks.append(rr.GrpcSink(rsink.grpc_url(self.grpc_port)))
            if self.save:
                sinks.append(rr.FileSink(str(self.save)))
            self.sink = rsink.RerunSink(sinks)
            self.sink.apply(static_calls(scene_of(self.cfg)))
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def attach(self, session: Any, robot_id: str) -> LiveFeed:
        """Start showing a running system through session (a Zenoh session that reaches its router)."""
        self.feed = LiveFeed(session, robot_id, self.sink, scene_of(self.cfg), self.rate_hz)
        self.feed.start()
        return self.feed

    def recording(self, path: str | Path) -> FeedStats:
        """Show a recording (upaa record) the same way."""
        return feed_recording(path, self.sink, scene_of(self.cfg), self.rate_hz)

    def close(self) -> FeedStats | None:
        stats = self.feed.close() if self.feed else None
        self.feed = None
        if self.sink is not None:
            self.sink.close()
            self.sink = None
        if self.server is not None:
            self.server.stop()
            self.server = None
        self._tmp.cleanup()
        return stats
