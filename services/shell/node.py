"""The thin Zenoh shell every service shares: session, typed subscriptions, token, status, signals."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, NamedTuple

import zenoh

from upaa.common.config import Config
from upaa.common.wire import codec
from upaa.common.wire.keys import SERVICES, Keys
from upaa.common.wire.messages import Lifecycle, Message, Status
from upaa.services.shell import procstat, zenoh_config
from upaa.services.shell.health import HealthFile
from upaa.services.shell.realtime import tune_process
from upaa.services.shell.rejects import RateLimitedLog, try_decode
from upaa.services.shell.security import Credentials

log = logging.getLogger("upaa")
MODES = ("realtime", "lockstep")


DEADLOCK_S = 10.0  # lockstep: a message this late (wall clock) aborts the run; it is never a veto
PEERS_WAIT_S = 60.0  # how long a service waits for its peers to be READY
ROUTER_WAIT_S = 10.0  # how long a peer may go without a router before it gives up
JSON = zenoh.Encoding("application/json")  # the replies to command queries: documents for a person
MAX_QUERY = 4096  # bytes of a command query's payload (param set, tare) read at most


class DeadlockError(RuntimeError):
    """Lockstep waited longer than its wall-clock deadlock timeout for a message."""


class PeersNotReady(TimeoutError):
    """A peer is missing after the timeout (or the router isolates this node: wrong or no login)."""


class Arrival(NamedTuple):
    msg: Any
    t: float  # time.monotonic() at arrival [s]
    zid: str  # the sender's Zenoh id, from the attachment ("" if none)


class Mailbox:
    """The newest message, and the recent ones by seq, for realtime and lockstep readers."""

    def __init__(self, keep: int = 256) -> None:
        self.keep = keep
        self._by_seq: OrderedDict[int, Arrival] = OrderedDict()
        self._newest: Arrival | None = None
        self._count = 0
        self._cv = threading.Condition()

    def put(self, seq: int, arrival: Arrival) -> None:
        with self._cv:
            self._by_seq[seq] = arrival
            while len(self._by_seq) > self.keep:
                self._by_seq.popitem(last=False)
            self._newest = arrival
            self._count += 1
            self._cv.notify_all()

    def newest(self) -> Arrival | None:
        return self._newest

    @property
    def count(self) -> int:
        return self._count

    def get(self, seq: int) -> Arrival | None:
        with self._cv:
            return self._by_seq.get(seq)

    def wait_seq(self, seq: int, stop: threading.Event, timeout_s: float = DEADLOCK_S) -> Arrival:
        """Block until the message with this seq has arrived; DeadlockError after timeout_s, and
        InterruptedError once stop is set (a clean stop, which run_service answers with 0, not 3)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while seq not in self._by_seq:
                if stop.is_set():
                    raise InterruptedError(f"stopped while waiting for seq {seq}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DeadlockError(f"no message with seq {seq} after {timeout_s:.1f} s")
                self._cv.wait(min(left, 0.05))
            return self._by_seq[seq]


class Node:
    """One service's session: it publishes with the project's QoS and decodes strictly.

    A bad payload is dropped, counted and logged at a limited rate; it never raises here.
    """

    def __init__(self, service: str, cfg: Config, endpoint: str, mode: str, lowlatency: bool = False,
                 auth: Credentials | None = None) -> None:  # fmt: skip
        """auth given: secure mode, a client of the router (no listening socket, so no direct links the
        router's access control would not see); otherwise a peer that listens on 127.0.0.1:0."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.service, self.cfg, self.mode, self.endpoint = service, cfg, mode, endpoint
        self.keys = Keys(cfg.robot.id)
        self.config_hash = cfg.hash()
        zmode, usrpwd = ("client", auth.usrpwd()) if auth else ("peer", None)
        cfg_z = zenoh_config.build(zmode, connect=[endpoint], lowlatency=lowlatency, usrpwd=usrpwd)
        self.session = zenoh.open(cfg_z)
        self.zid = str(self.session.zid())
        self.stop = threading.Event()
        self._lifecycle = Lifecycle.INIT
        self.holds = 0  # times this service saw the system go into HOLD
        self._cpu_since = (time.monotonic(), time.process_time())  # reset when real time begins
        self.ticks = 0
        self.deadline_misses = 0
        self.last_error = ""
        self.metrics: dict[str, float] = {}
        self.metrics_fn: Callable[[], dict[str, float]] | None = None  # computed when status is asked
        self.bad: dict[str, RateLimitedLog] = {}
        self._handles: list[Any] = []
        self.closers: list[Callable[[], None]] = []  # e.g. CAN buses, closed before the session
        self._encoding = zenoh.Encoding(codec.ENCODING)
        self._attachment = self.zid.encode()
        block = mode == "lockstep"  # lockstep never drops; realtime prefers the newest data
        self._cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP

    # -- wiring -------------------------------------------------------------------------------
    def publisher(self, key: str) -> Callable[[Message], None]:
        pub = self.session.declare_publisher(
            key, encoding=self._encoding, congestion_control=self._cc, priority=zenoh.Priority.REAL_TIME,
            express=True,
        )  # fmt: skip
        self._handles.append(pub)
        attachment = self._attachment

        def put(msg: Message) -> None:
            pub.put(codec.encode(msg), attachment=attachment)

        put.matching = lambda: pub.matching_status.matching  # type: ignore[attr-defined]
        return put

    def subscribe(self, key: str, cls: type, box: Mailbox, seq_of: Callable[[Any], int] | None = None,
                  on_arrival: Callable[[Arrival], None] | None = None, **dims: int) -> None:  # fmt: skip
        """Decode every sample on key as cls into box (by seq); reject the rest with a count.

        on_arrival, if given, then runs in Zenoh's callback thread: the realtime hot path uses it
        to answer without a hand-off to another thread.
        """
        file = self._filer(key, cls, box, seq_of, **dims)

        def on_sample(sample: zenoh.Sample) -> None:
            arrival = file(sample, time.monotonic())
            if arrival is not None and on_arrival is not None:
                on_arrival(arrival)

        self._handles.append(self.session.declare_subscriber(key, on_sample))

    def poll(self, key: str, cls: type, box: Mailbox, **dims: int) -> Callable[[float], Arrival | None]:
        """A subscription that its reader samples on its own clock: take(since) files the newest sample
        that arrived since the last take into box, as subscribe() does, and returns its Arrival (None:
        nothing new, or the newest was bad, which is counted).

        Zenoh keeps only the newest sample (a ring channel of one): the older ones are superseded and
        never decoded, so after a stall the reader does not work off a backlog, and no Python thread
        wakes and takes the GIL per sample (docs/performance.md, "CPU at 500 Hz"). The sample is dated
        `since`, the reader's previous take: it arrived after that, so its age errs towards stale, by
        at most one of the reader's periods.
        """
        file = self._filer(key, cls, box, None, **dims)
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self._handles.append(sub)
        try_recv = sub.try_recv

        def take(since: float) -> Arrival | None:
            sample = try_recv()
            return None if sample is None else file(sample, since)

        return take

    def _filer(self, key: str, cls: type, box: Mailbox, seq_of: Callable[[Any], int] | None,
               **dims: int) -> Callable[[zenoh.Sample, float], Arrival | None]:  # fmt: skip
        """sample, arrival time -> its Arrival, filed into box by seq; a bad payload is counted, None."""
        bad = self.bad.setdefault(key, RateLimitedLog(f"{self.service} {key}", log))
        seq_of = seq_of or (lambda msg: msg.seq)

        def file(sample: zenoh.Sample, t: float) -> Arrival | None:
            msg = try_decode(cls, sample.payload, bad, **dims)
            if msg is None:
                return None
            att = sample.attachment
            arrival = Arrival(msg, t, att.to_bytes().decode(errors="replace") if att else "")
            box.put(seq_of(msg), arrival)
            return arrival

        return file

    def announce(self) -> None:
        """Declare the liveliness token and answer status queries (after the subscribers exist)."""
        self._handles.append(self.session.liveliness().declare_token(self.keys.alive(self.service)))
        self._handles.append(self.session.declare_queryable(self.keys.status(self.service), self._on_status))

    def answer(self, key: str, handler: Callable[[bytes], dict[str, Any]], exact: bool = False) -> None:
        """Answer queries on key with handler(payload) as a JSON document, from a thread of this service:
        never in Zenoh's callback threads, which carry the hot path (a handler may wait for a tick).

        exact (the operator's commands): a query on a wildcard that merely matches key (one the access
        control let through for another key it intersects, such as upaa/r0/*/status) gets no answer."""
        queryable = self.session.declare_queryable(key)
        self._handles.append(queryable)

        def loop() -> None:
            while not self.stop.is_set():
                try:
                    query = queryable.try_recv()
                except Exception:  # undeclared: the service is closing
                    return
                if query is None:
                    self.stop.wait(0.02)
                    continue
                if exact and str(query.key_expr) != key:
                    query.drop()
                    continue
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    reply = handler(payload[:MAX_QUERY])
                except Exception as exc:  # a bad request never ends the service
                    log.warning("%s: query on %s failed: %s", self.service, key, exc)
                    reply = {"service": self.service, "accepted": False, "reason": f"failed: {exc}"}
                query.reply(key, json.dumps(reply).encode(), encoding=JSON)  # on its own key, as status
                query.drop()

        threading.Thread(target=loop, name=f"{self.service}-{key.rsplit('/', 1)[-1]}", daemon=True).start()

    def _on_status(self, query: zenoh.Query) -> None:
        # reply on our own key: on the query's key (upaa/r0/*/status) it would hide who answered
        query.reply(self.keys.status(self.service), codec.encode(self.status()), encoding=self._encoding)

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    @lifecycle.setter
    def lifecycle(self, value: Lifecycle) -> None:
        self.holds += value == Lifecycle.HOLD and self._lifecycle != Lifecycle.HOLD
        self._lifecycle = value

    def process_metrics(self) -> dict[str, float]:
        """pid, CPU percent of one core since the peers were READY, and resident memory [MB]."""
        t0, cpu0 = self._cpu_since
        wall = time.monotonic() - t0
        cpu = 100.0 * (time.process_time() - cpu0) / wall if wall > 0 else 0.0
        return {"pid": float(os.getpid()), "cpu_percent": cpu, "rss_mb": procstat.rss_mb(),
                "holds": float(self.holds)}  # fmt: skip

    def status(self) -> Status:
        metrics = {**self.process_metrics(), **self.metrics, **(self.metrics_fn() if self.metrics_fn else {})}
        return Status(
            service=self.service, lifecycle=self.lifecycle, ticks=self.ticks, rejected=self.rejected,
            deadline_misses=self.deadline_misses, last_error=self.last_error[: codec.MAX_STR],
            config_hash=self.config_hash, zid=self.zid, metrics=metrics,
        )  # fmt: skip

    @property
    def rejected(self) -> int:
        return sum(b.count for b in self.bad.values()) + self.extra_rejected

    extra_rejected = 0
    health_file: str | None = None  # `--health-file`: touched while this service's token is seen
    _health: HealthFile | None = None

    # -- peers --------------------------------------------------------------------------------
    def alive(self) -> set[str]:
        """The services whose liveliness tokens are present now."""
        replies = self.session.liveliness().get(self.keys.all_alive, timeout=1.0)
        found = set()
        for reply in replies:
            if reply.ok is not None:
                found.add(self.keys.service_of_alive(str(reply.ok.key_expr)))
        return found

    def peer_hashes(self, services: tuple[str, ...]) -> dict[str, str]:
        """Each peer's config hash, from its status query."""
        hashes = {}
        for service in services:
            for reply in self.session.get(self.keys.status(service), timeout=1.0):
                if reply.ok is not None:
                    with contextlib.suppress(codec.DecodeError):
                        hashes[service] = codec.decode(Status, reply.ok.payload).config_hash
        return hashes

    def join(self) -> None:
        """Announce this service, wait until its peers are READY, then take the real-time settings."""
        self.announce()
        self.wait_for_peers()
        tune_process(self.service, self.mode == "realtime")  # links up: real-time from here
        self._cpu_since = (time.monotonic(), time.process_time())
        if self.health_file:  # joined: healthy while the router still shows this service's token
            self._health = HealthFile(self.health_file, lambda: self.service in self.alive()).start()

    def wait_for_peers(self, timeout_s: float = PEERS_WAIT_S) -> None:
        """READY: every other service is alive and runs the same configuration as this one."""
        services = tuple(s for s in SERVICES if s != self.service)
        t0 = time.monotonic()
        deadline, linked = t0 + timeout_s, False
        while not self.stop.is_set():
            if not linked and time.monotonic() > t0 + ROUTER_WAIT_S:
                self.require_router()
                linked = True
            missing = set(services) - self.alive()
            if not missing:
                hashes = self.peer_hashes(services)
                wrong = {s: h for s, h in hashes.items() if h != self.config_hash}
                if wrong:
                    self.last_error = f"config hash mismatch: {wrong} != {self.config_hash}"
                    raise RuntimeError(self.last_error)
                if len(hashes) == len(services):
                    self.lifecycle = max(self.lifecycle, Lifecycle.READY)
                    return
            if time.monotonic() > deadline:
                raise PeersNotReady(
                    f"{self.service}: peers not ready after {timeout_s:.0f} s: {sorted(missing)}"
                )
            time.sleep(0.05)
        raise InterruptedError("stopped while waiting for peers")

    def require_router(self) -> None:
        """A peer opens even when no router takes its link (none is there, or a secure one refused a
        peer without credentials); it would then wait the whole peer timeout in isolation."""
        if list(self.session.info.routers_zid()):
            return
        self.last_error = (
            f"{self.service}: no router at {self.endpoint} took this peer's link in {ROUTER_WAIT_S:.0f} s"
            " (none runs there, or it is secure: add --secure)"
        )
        raise PeersNotReady(self.last_error)

    # -- lifetime -----------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        signalled = []

        def on_signal(signum: int, frame: Any) -> None:
            # Event.set takes a lock: a second signal arriving inside the first handler's set()
            # would deadlock on it, so only the first signal touches the Event.
            if not signalled:
                signalled.append(signum)
                self.stop.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)

    def close(self) -> None:
        if self._health is not None:
            self._health.close()
        for closer in reversed(self.closers):
            with contextlib.suppress(Exception):
                closer()
        for handle in reversed(self._handles):
            with contextlib.suppress(Exception):  # already gone with the session
                handle.undeclare()
        self.session.close()


class Replies:
    """The last few answers by seq, sent again when their input comes again (lockstep re-sends)."""

    def __init__(self, put: Callable[[Any], None], keep: int = 8) -> None:
        self.put, self.keep = put, keep
        self._sent: dict[int, Any] = {}

    def remember(self, seq: int, answer: Any) -> None:
        self._sent[seq] = answer
        if len(self._sent) > self.keep:  # the oldest one: realtime seqs may skip, so not seq - keep
            del self._sent[next(iter(self._sent))]

    def send(self, seq: int, answer: Any) -> None:
        self.remember(seq, answer)
        self.put(answer)

    def resend(self, seq: int) -> None:
        if seq in self._sent:
            self.put(self._sent[seq])


class Server:
    """Lockstep: each new message of inbox handled in seq order, in the subscriber's callback thread as
    it arrives, with no hand-off to the service's own thread; a repeated seq gets resend(seq).

    Every subscription has its own callback thread, so a handler that waits for another key's message
    (limits(k-1), state(k), p_plus(k-1)) never holds up that message. The service's thread starts it,
    takes what arrived before it was ready, and watches for a failure or a deadlock: silence longer
    than deadlock_s after the first message is a DeadlockError.
    """

    def __init__(self, node: Node, inbox: Mailbox, handle: Callable[[Any], None],
                 resend: Callable[[int], None], deadlock_s: float = DEADLOCK_S) -> None:  # fmt: skip
        self.node, self.inbox, self.handle, self.resend = node, inbox, handle, resend
        self.deadlock_s = deadlock_s
        self._lock = threading.Lock()
        self._ready = False
        self._last, self._seen = -1, 0
        self._since = time.monotonic()  # when the newest message was taken
        self._failed: list[BaseException] = []

    def offer(self, arrival: Arrival | None = None, wait: bool = True) -> None:
        """Handle whatever is new (the on_arrival callback); nothing before run() or once stopping."""
        if not self._ready or self.node.stop.is_set() or not self._lock.acquire(blocking=wait):
            return
        try:
            self._pump()
        except BaseException as exc:  # re-raised by run(), in the service's thread
            self._failed.append(exc)
            self.node.stop.set()
        finally:
            self._lock.release()

    def _pump(self) -> None:
        count = self.inbox.count
        if count == self._seen:
            return
        self._seen, self._since = count, time.monotonic()
        newest = self.inbox.newest().msg.seq
        if newest <= self._last:
            self.resend(newest)
            return
        for seq in range(self._last + 1, newest + 1):
            arrival = self.inbox.get(seq)
            if arrival is not None:
                self.handle(arrival.msg)
        self._last = newest

    def run(self) -> None:
        self._ready = True
        self.offer()
        while not self.node.stop.wait(0.1):
            self.offer(wait=False)  # what came before it was ready; a handler in flight is left alone
            if self._last >= 0 and time.monotonic() - self._since > self.deadlock_s:
                raise DeadlockError(
                    f"{self.node.service}: nothing after seq {self._last} for {self.deadlock_s:.0f} s"
                )
        with self._lock:  # a tick in flight finishes before the session closes
            pass
        if self._failed:
            raise self._failed[0]


def run_service(node: Node, body: Callable[[], None]) -> int:
    """Run a service body with signals handled and the session always closed; 0 on a clean stop."""
    node.install_signal_handlers()
    try:
        body()
        return 0
    except DeadlockError as exc:
        log.error("%s: lockstep deadlock: %s", node.service, exc)
        return 3
    except PeersNotReady as exc:
        log.error("%s", exc)
        return 1
    except InterruptedError:
        return 0
    finally:
        node.close()
