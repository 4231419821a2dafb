"""A client of a running system: status, topics, echo, hz, kill and reset through its router."""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import zenoh

from upaa.common.wire import codec
from upaa.common.wire.codec import DecodeError
from upaa.common.wire.keys import SERVICES, Keys
from upaa.common.wire.messages import Kill, Message, Reset, Status
from upaa.services.shell import zenoh_config
from upaa.services.shell.security import Credentials

ALIVE_ANY_ROBOT = "upaa/*/@alive/*"  # every service of every robot (`--robot all`)


class TopicRow(NamedTuple):
    key: str
    count: int
    rate_hz: float


class HzResult(NamedTuple):
    key: str
    count: int
    rate_hz: float  # 1 / mean period
    mean_period_s: float
    min_period_s: float
    max_period_s: float


class StatusRow(NamedTuple):
    service: str
    alive: bool
    status: dict[str, Any] | None  # as_dict(Status) or None if the query got no valid answer
    error: str = ""


class Sent(NamedTuple):
    message: dict[str, Any]
    matched: bool  # a subscriber was known when we put


def _client(endpoint: str, auth: Credentials | None = None) -> zenoh.Config:
    """A client session's config; with auth, it logs in to a secure router (usrpwd)."""
    return zenoh_config.build("client", connect=[endpoint], usrpwd=auth.usrpwd() if auth else None)


def resolve(robot_id: str, key: str) -> str:
    """An absolute key (upaa/...) as given, else relative to upaa/<robot_id>/."""
    return key if key.startswith("upaa/") else Keys(robot_id).key(key.strip("/"))


def _collect(session: zenoh.Session, key: str) -> tuple[zenoh.Subscriber, queue.Queue]:
    q: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(key, lambda s: q.put((time.monotonic(), s)))
    return sub, q


def topics(
    endpoint: str, robot_id: str, duration_s: float = 2.0, auth: Credentials | None = None
) -> list[TopicRow]:
    """Every key seen under upaa/<robot_id>/** during duration_s, with count and rate."""
    counts: dict[str, int] = {}
    with zenoh_config.session(_client(endpoint, auth)) as s:
        s.declare_subscriber(
            Keys(robot_id).all,
            lambda x: counts.__setitem__(str(x.key_expr), counts.get(str(x.key_expr), 0) + 1),
        )
        time.sleep(duration_s)
        snapshot = dict(counts)
    return [TopicRow(k, c, c / duration_s) for k, c in sorted(snapshot.items())]


def echo(
    endpoint: str,
    robot_id: str,
    key: str,
    count: int | None = None,
    timeout_s: float | None = None,
    auth: Credentials | None = None,
) -> Iterator[dict[str, Any]]:
    """Decoded messages on key as JSON-able dicts ({"key", "s", "v", fields} or {"key", "error"})."""
    full, n = resolve(robot_id, key), 0
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    with zenoh_config.session(_client(endpoint, auth)) as s:
        _, q = _collect(s, full)
        while count is None or n < count:
            wait = None if deadline is None else deadline - time.monotonic()
            if wait is not None and wait <= 0:
                return
            try:
                _, sample = q.get(timeout=0.2 if wait is None else min(wait, 0.2))
            except queue.Empty:
                continue
            try:
                out = codec.as_dict(codec.decode_any(sample.payload))
            except DecodeError as exc:
                out = {"error": str(exc)}
            n += 1
            yield {"key": str(sample.key_expr), **out}


def echo_lines(*args: Any, **kwargs: Any) -> Iterator[str]:
    """echo() as JSON lines."""
    for d in echo(*args, **kwargs):
        yield json.dumps(d)


def hz(
    endpoint: str, robot_id: str, key: str, duration_s: float = 5.0, auth: Credentials | None = None
) -> HzResult:
    """The arrival rate on key over duration_s (periods from local receive times)."""
    full = resolve(robot_id, key)
    with zenoh_config.session(_client(endpoint, auth)) as s:
        _, q = _collect(s, full)
        time.sleep(duration_s)
        stamps = [t for t, _ in list(q.queue)]
    periods = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    if not periods:
        return HzResult(full, len(stamps), 0.0, float("nan"), float("nan"), float("nan"))
    mean = sum(periods) / len(periods)
    rate = 1.0 / mean if mean > 0 else float("inf")
    return HzResult(full, len(stamps), rate, mean, min(periods), max(periods))


def status(
    endpoint: str, robot_id: str, timeout_s: float = 1.0, auth: Credentials | None = None
) -> list[StatusRow]:
    """Liveliness of each service and its answer on upaa/<id>/<service>/status."""
    keys = Keys(robot_id)
    with zenoh_config.session(_client(endpoint, auth)) as s:
        alive = {
            keys.service_of_alive(str(r.ok.key_expr))
            for r in s.liveliness().get(keys.all_alive, timeout=timeout_s)
            if r.ok is not None
        }
        answers: dict[str, Status] = {}
        errors: dict[str, str] = {}
        for r in s.get(keys.all_status, timeout=timeout_s):
            if r.ok is None:
                continue
            service = str(r.ok.key_expr).split("/")[-2]
            try:
                answers[service] = codec.decode(Status, r.ok.payload)
            except DecodeError as exc:
                errors[service] = str(exc)
    names = sorted(set(SERVICES) | alive | set(answers) | set(errors), key=_service_order)
    return [
        StatusRow(
            n,
            n in alive,
            codec.as_dict(answers[n]) if n in answers else None,
            errors.get(n, ""),
        )
        for n in names
    ]


def robots(endpoint: str, timeout_s: float = 1.0, auth: Credentials | None = None) -> list[str]:
    """The robot ids that have a live service on this network (a liveliness token), sorted."""
    with zenoh_config.session(_client(endpoint, auth)) as s:
        replies = s.liveliness().get(ALIVE_ANY_ROBOT, timeout=timeout_s)
        return sorted({str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None})


def _service_order(name: str) -> tuple[int, str]:
    return (SERVICES.index(name) if name in SERVICES else len(SERVICES), name)


def _put(endpoint: str, key: str, make: Callable[[], Message], wait_s: float,
         auth: Credentials | None = None) -> Sent:  # fmt: skip
    """A denied put (secure mode, a wrong identity) fails silently: Sent.matched is then False."""
    with zenoh_config.session(_client(endpoint, auth)) as s:
        pub = s.declare_publisher(
            key,
            encoding=zenoh.Encoding(codec.ENCODING),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        deadline = time.monotonic() + wait_s
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = pub.matching_status.matching
        msg = make()  # stamp time.monotonic() as late as possible
        pub.put(codec.encode(msg))
        pub.undeclare()
    return Sent(codec.as_dict(msg), matched)


def kill(
    endpoint: str,
    robot_id: str,
    reason: str = "operator",
    source: str = "cli",
    wait_s: float = 1.0,
    auth: Credentials | None = None,
) -> Sent:
    """Put a Kill (stamped with this process's time.monotonic()) on upaa/<id>/supervisor/kill."""
    return _put(endpoint, Keys(robot_id).kill, lambda: Kill(time.monotonic(), source, reason), wait_s, auth)


def reset(endpoint: str, robot_id: str, source: str = "cli", wait_s: float = 1.0,
          auth: Credentials | None = None) -> Sent:  # fmt: skip
    """Put a Reset on upaa/<id>/supervisor/reset."""
    return _put(endpoint, Keys(robot_id).reset, lambda: Reset(time.monotonic(), source), wait_s, auth)


MAX_REPLY = 64 * 1024  # bytes of a command's JSON reply read at most


def ask(endpoint: str, key: str, request: dict[str, Any] | None = None, timeout_s: float = 10.0,
        auth: Credentials | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """The JSON replies to a command query (tare, param) on key, one per service that answered. A denied
    query (secure mode, a wrong identity) gets no reply: an empty list."""
    payload = json.dumps(request).encode() if request is not None else None
    out = []
    with zenoh_config.session(_client(endpoint, auth)) as s:
        for reply in s.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is None:
                continue
            raw = reply.ok.payload.to_bytes()
            try:
                doc = json.loads(raw) if len(raw) <= MAX_REPLY else None
            except ValueError:
                doc = None
            if isinstance(doc, dict):
                out.append(doc)
    return out


def tare(
    endpoint: str, robot_id: str, timeout_s: float = 10.0, auth: Credentials | None = None
) -> list[dict]:
    """Ask the controller to re-tare its F/T sensor; its reply says at which tick, or why not."""
    return ask(endpoint, Keys(robot_id).tare, {}, timeout_s, auth)


def param_list(endpoint: str, robot_id: str, timeout_s: float = 5.0,
               auth: Credentials | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Every live parameter of every service that answered: key, value, range, kind, owners, service."""
    replies = ask(endpoint, Keys(robot_id).all_params, None, timeout_s, auth)
    return sorted((p for r in replies for p in r.get("params", [])), key=lambda p: (p["key"], p["service"]))


def param_set(endpoint: str, robot_id: str, key: str, value: str, ramp_s: float | None = None,
              timeout_s: float = 10.0, auth: Credentials | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Change a live parameter in each service that owns it (common/params.py); each reply names the
    tick it took effect at, or why it was refused. ConfigError for a key that cannot change live."""
    from upaa.common.params import owners

    request = {"key": key, "value": value, "ramp_s": ramp_s}
    keys = Keys(robot_id)
    return [
        doc
        for service in owners(key)
        for doc in ask(endpoint, keys.param_set(service), request, timeout_s, auth)
    ]
