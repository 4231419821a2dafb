"""What the view is fed, down-sampled off the 500 Hz path: a running system's Zenoh samples or a recording."""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from upaa.common.wire import codec
from upaa.common.wire.keys import Keys
from upaa.common.wire.messages import Message
from upaa.services.view.mapping import Scene, Seen, log_calls

DATA = ("robot/state", "robot/truth", "controller/telemetry", "supervisor/limits")  # 500 Hz: latest wins
EVENTS = ("supervisor/veto", "supervisor/kill", "supervisor/reset", "robot/stop")  # rare: every one
EVENTS_MAX = 1024  # rare messages kept between two flushes; a flood past it drops the oldest
LIMITS_KEPT = 2048  # limits samples kept between two pulls: 4 s at 500 Hz, for a view thread held up
PULL_MAX = 128  # most samples a live pull reads from one ring: each read can wait for the GIL (1.4 ms
# under load), and a pull that drained 2048 limits took 2.8 s, so telemetry was shown every 3 s
RATE_HZ = 50.0  # default view rate: every 10th tick of the 500 Hz loop


def _kind(key: str) -> str:
    """ "data", "event" or "" (not shown) for a key upaa/<id>/<service>/<name>."""
    tail = "/".join(key.split("/")[-2:])
    return "data" if tail in DATA else "event" if tail in EVENTS else ""


class Sampler:
    """Latest-wins slots for the 500 Hz keys, a bounded queue for the rare ones.

    put() and take() run in one thread: a live view's (what Zenoh's rings held since the last pull, so
    the view never holds a publisher back: a lockstep system's publishers block on slow subscribers,
    docs/architecture.md) or a recording's reader. take() gives the first sample of each new lifecycle
    (a one-tick ARMED falls between two takes), then the newest sample of each key since the last take,
    then every rare one. lifecycle_of(key, item): the lifecycle a limits sample carries, None for other keys.
    """

    def __init__(self, lifecycle_of: Callable[[str, Any], int | None] = lambda key, item: None) -> None:
        self._latest: dict[str, Any] = {}
        self._events: deque[Any] = deque(maxlen=EVENTS_MAX)
        self._changes: deque[Any] = deque(maxlen=EVENTS_MAX)
        self._lifecycle_of, self._lifecycle = lifecycle_of, None
        self.received = 0

    def put(self, key: str, item: Any) -> None:
        self.received += 1
        kind = _kind(key)
        if kind == "data":
            self._latest[key] = item
            life = self._lifecycle_of(key, item)
            if life is not None and life != self._lifecycle:
                self._lifecycle = life
                self._changes.append(item)
        elif kind == "event":
            self._events.append(item)

    def take(self) -> list[Any]:
        latest, self._latest = self._latest, {}
        changes = [self._changes.popleft() for _ in range(len(self._changes))]
        events = [self._events.popleft() for _ in range(len(self._events))]
        return changes + [latest[k] for k in sorted(latest, key=_order)] + events


def _order(key: str) -> int:
    return DATA.index("/".join(key.split("/")[-2:]))


@dataclass
class FeedStats:
    received: int = 0  # samples taken from the rings (not those a ring dropped), or recorded messages
    shown: int = 0  # messages mapped to log calls
    undecodable: int = 0
    calls: int = 0


class Feeder:
    """Decodes what a Sampler hands over, maps it (mapping.log_calls) and applies it to a sink."""

    def __init__(self, sink: Any, scene: Scene, decode: Callable[[Any], Message]) -> None:
        self.sink, self.scene, self.decode = sink, scene, decode
        self.seen = Seen()
        self.stats = FeedStats()

    def feed(self, items: list[Any]) -> None:
        for item in items:
            try:
                msg = self.decode(item)
            except codec.DecodeError:
                self.stats.undecodable += 1
                continue
            calls, self.seen = log_calls(msg, self.seen, self.scene)
            self.sink.apply(calls)
            self.stats.shown += 1
            self.stats.calls += len(calls)


def _limits_lifecycle(key: str, payload: Any) -> int | None:
    """The lifecycle of a supervisor/limits sample (decoded in the view's own thread)."""
    if not key.endswith("/supervisor/limits"):
        return None
    with contextlib.suppress(codec.DecodeError):
        return codec.decode_any(payload.to_bytes()).lifecycle
    return None


def _ring(tail: str) -> int:
    """How many samples Zenoh keeps for the view between two pulls: the newest only for the 500 Hz data,
    every one for the limits (each may start a lifecycle) and the rare events, a flood dropping the oldest."""
    return LIMITS_KEPT if tail == "supervisor/limits" else EVENTS_MAX if tail in EVENTS else 1


class LiveFeed:
    """A running system's keys, subscribed through a Zenoh session, fed to the sink at rate_hz by a thread.

    Each key has its own ring channel inside Zenoh, drained by the view's thread: no Python runs per
    sample in Zenoh's threads, and a rare event never waits behind a backlog of 500 Hz samples (with
    Python callbacks on a busy machine, the last seconds of a run, its kill and veto among them, were
    still queued when the view closed)."""

    def __init__(
        self, session: Any, robot_id: str, sink: Any, scene: Scene, rate_hz: float = RATE_HZ
    ) -> None:
        self.session, self.keys, self.period_s = session, Keys(robot_id), 1.0 / rate_hz
        self.sampler = Sampler(_limits_lifecycle)
        self.feeder = Feeder(sink, scene, lambda payload: codec.decode_any(payload.to_bytes()))
        self._stop = threading.Event()
        self._subs: list[tuple[str, int, Any]] = []  # key, ring capacity, subscriber
        self._thread = threading.Thread(target=self._run, name="upaa-view", daemon=True)

    def start(self) -> None:
        self.declare()
        self._thread.start()

    def declare(self) -> None:
        """One ring-channel subscriber per shown key (start() does this, then runs the thread)."""
        import zenoh

        for tail in (*DATA, *EVENTS):  # not speedj and p_plus: nothing shown, no copies sent here
            key = self.keys.key(tail)
            kept = _ring(tail)
            self._subs.append(
                (key, kept, self.session.declare_subscriber(key, zenoh.handlers.RingChannel(kept)))
            )

    def pull(self, most: int = PULL_MAX) -> None:
        """Up to `most` samples of each ring (what it held, never more: a 500 Hz key refills while it is
        read), into the sampler, then to the sink. A backlog of limits drains over several pulls."""
        for key, kept, sub in self._subs:
            for _ in range(min(kept, most)):
                sample = sub.try_recv()
                if sample is None:
                    break
                self.sampler.put(key, sample.payload)
        self.feeder.feed(self.sampler.take())

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.pull()

    @property
    def stats(self) -> FeedStats:
        self.feeder.stats.received = self.sampler.received
        return self.feeder.stats

    def close(self) -> FeedStats:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        with contextlib.suppress(Exception):  # a session already closed has nothing more to give
            self.pull(most=LIMITS_KEPT)  # all the rings hold: the end of the run, its events among them
        for _, _, sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        return self.stats


def feed_recording(path: str | Path, sink: Any, scene: Scene, rate_hz: float = RATE_HZ) -> FeedStats:
    """A recording (upaa record) fed as a live view would be: each key's newest message per 1/rate_hz of
    log time, every rare one. rate_hz 0: every message."""
    from upaa.services.recording.mcap_file import Recording

    def lifecycle_of(key: str, data: dict[str, Any]) -> int | None:
        return data.get("lifecycle") if key.endswith("/supervisor/limits") else None

    sampler, feeder = Sampler(lifecycle_of), Feeder(sink, scene, codec.from_dict)
    period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
    next_ns: int | None = None
    for m in Recording(path).messages():
        sampler.put(m.key, m.data)
        next_ns = m.log_time_ns if next_ns is None else next_ns
        if m.log_time_ns >= next_ns:
            feeder.feed(sampler.take())
            next_ns = m.log_time_ns + period_ns
    feeder.feed(sampler.take())
    feeder.stats.received = sampler.received
    return feeder.stats


def wait(stop: threading.Event, duration_s: float | None) -> None:
    """Until stop is set or duration_s has passed."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set():
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            return
        stop.wait(0.5 if left is None else min(left, 0.5))
