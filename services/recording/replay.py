"""Replay: a recording republished on Zenoh, re-encoded to the wire format, at its rate or faster."""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from upaa.common.wire import codec
from upaa.services.recording.mcap_file import Recording, RecordingError


@dataclass
class ReplayStats:
    messages: int = 0
    skipped: int = 0  # recorded messages that no longer decode (not sent)
    truncated: str = ""
    duration_s: float = 0.0


def parse_rate(text: str) -> float | None:
    """ "max" -> None (as fast as possible); otherwise a speed-up factor > 0 (1.0: the original rate)."""
    if text.strip().lower() == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"rate must be a number > 0 or 'max', got {text!r}") from None
    if not rate > 0 or rate == float("inf"):
        raise argparse.ArgumentTypeError(f"rate must be a number > 0 or 'max', got {text!r}")
    return rate


def live_services(session: Any) -> list[str]:
    """Liveliness tokens of any upaa service reachable through the session."""
    replies = session.liveliness().get("upaa/*/@alive/*", timeout=1.0)
    return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)


def replay(path: str | Path, endpoint: str, rate: float | None = 1.0, wait_s: float = 2.0,
           stop: threading.Event | None = None) -> ReplayStats:  # fmt: skip
    """Republish a recording on Zenoh, re-encoded to the msgpack wire format, keys as recorded.

    rate: 1.0 keeps the recorded timing, N is N times faster, None is as fast as possible. It
    refuses to run into a router where upaa services are alive: a replayed speedj, stop, kill or
    reset would reach them. wait_s: how long to wait for a subscriber before the first message.
    """
    import zenoh

    from upaa.services.shell import zenoh_config

    stop = stop or threading.Event()
    rec = Recording(path)
    stats = ReplayStats()
    with zenoh_config.session(zenoh_config.build("client", connect=[endpoint])) as session:
        live = live_services(session)
        if live:
            raise RecordingError(f"upaa services are alive at {endpoint} ({', '.join(live)}): a replay would "
                                 "command them; replay into a router of its own")  # fmt: skip
        pubs: dict[str, Any] = {}
        encoding = zenoh.Encoding(codec.ENCODING)
        t_first: int | None = None
        t0 = 0.0
        for m in rec.messages():
            if stop.is_set():
                break
            try:
                payload = codec.encode(codec.from_dict(m.data))
            except (codec.DecodeError, ValueError, TypeError):
                stats.skipped += 1
                continue
            pub = pubs.get(m.key)
            if pub is None:
                pub = pubs[m.key] = session.declare_publisher(
                    m.key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.REAL_TIME, express=True,
                )  # fmt: skip
                if t_first is None:
                    deadline = time.monotonic() + wait_s
                    while not pub.matching_status.matching and time.monotonic() < deadline:
                        time.sleep(0.01)
            if t_first is None:
                t_first, t0 = m.log_time_ns, time.monotonic()
            if rate is not None:
                ahead = t0 + (m.log_time_ns - t_first) * 1e-9 / rate - time.monotonic()
                if ahead > 0 and stop.wait(ahead):
                    break
            pub.put(payload)
            stats.messages += 1
        stats.duration_s = time.monotonic() - t0 if t_first is not None else 0.0
        for pub in pubs.values():
            pub.undeclare()
    stats.truncated = rec.truncated
    return stats
