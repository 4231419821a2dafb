"""Integration fixtures: a real router process on a free loopback port, always torn down."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.integration import procs
from tests.integration.realtime import STALE_LATCH, STALE_RERUNS
from upaa.services.shell import zenoh_config


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every integration test is rerun for a latched stale_* veto named in its failure, and only for that."""
    for item in items:
        if item.get_closest_marker("integration") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=STALE_RERUNS, reruns_delay=2, only_rerun=[STALE_LATCH]))


@pytest.fixture(autouse=True, scope="session")
def _no_leftover_children() -> Iterator[None]:
    yield
    procs.stop_all()


@pytest.fixture
def router_proc() -> Iterator[tuple[procs.Child, str]]:
    """(child, endpoint) of a router started with `python -m upaa.services.shell.router`."""
    last: Exception | None = None
    for _ in range(3):  # free_port() can race with another binder
        port = zenoh_config.free_port()
        child = procs.start_module("upaa.services.shell.router", "--port", str(port))
        try:
            child.wait_for_line(r"^router listening on tcp/127\.0\.0\.1:\d+$", timeout_s=15)
        except (TimeoutError, RuntimeError) as exc:
            child.stop()
            last = exc
            continue
        try:
            yield child, zenoh_config.endpoint(port)
        finally:
            child.stop()
        return
    raise RuntimeError(f"router did not start: {last}")


@pytest.fixture
def router(router_proc: tuple[procs.Child, str]) -> str:
    """The endpoint tcp/127.0.0.1:PORT of a running router."""
    return router_proc[1]
