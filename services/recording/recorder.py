"""The recorder: every sample of upaa/<id>/** written to MCAP in Zenoh's callback, with the config hash."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from upaa.common.wire import codec
from upaa.common.wire.keys import SERVICES, Keys
from upaa.common.wire.messages import Status
from upaa.services.recording.mcap_file import (
    CHUNK_SIZE,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCHEMA_ENCODING,
    dumps,
    upaa_version,
)
from upaa.services.runs.progress import ProgressLine

STATUS_POLL_S = 0.2
STATUS_TIMEOUT_S = 0.5


@dataclass
class RecordStats:
    path: str
    messages: int = 0
    channels: int = 0
    undecodable: int = 0  # samples on upaa/<id>/** that are no valid upaa message (not written)
    config_hash: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)


class McapRecorder:
    """Writes every decodable sample of upaa/<robot_id>/** to an MCAP file, in Zenoh's callback.

    Writing in the callback (about 20 us a message) keeps nothing queued in this process: a lockstep
    system, whose publishers block, runs at the pace of its slowest subscriber, and a realtime one,
    whose publishers drop, never waits for it (a slow recorder gets samples late or not at all).
    So close() has nothing left to drain.
    A poller thread asks each service for its status until all have answered, then writes the
    metadata record (at close at the latest, with whatever answered).
    """

    def __init__(self, path: str | Path, robot_id: str = "r0", endpoint: str = "") -> None:
        from mcap.writer import Writer

        self.keys = Keys(robot_id)
        self.endpoint = endpoint
        self.stats = RecordStats(str(path))
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE)
        self._writer.start(profile="", library=f"upaa {upaa_version()}")
        self._lock = threading.Lock()  # the writer: callbacks, the poller's metadata and close()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._hashes: dict[str, str] = {}
        self._closing = threading.Event()
        self._closed = False
        self._metadata_written = False
        self._t0_wall, self._t0_mono = time.time_ns(), time.monotonic_ns()
        self._session: Any = None
        self._handles: list[Any] = []
        self._poller: threading.Thread | None = None

    def attach(self, session: Any) -> None:
        """Subscribe on session (a zenoh.Session); status queries go through it too."""
        self._session = session
        self._handles.append(session.declare_subscriber(self.keys.all, self._on_sample))
        self._poller = threading.Thread(target=self._poll, name="mcap-status", daemon=True)
        self._poller.start()

    def _on_sample(self, sample: Any) -> None:
        t = self._t0_wall + (time.monotonic_ns() - self._t0_mono)  # wall clock, never stepping back
        payload = sample.payload.to_bytes()
        with self._lock:
            if not self._closed:
                self._write(t, str(sample.key_expr), payload)

    def _poll(self) -> None:
        while not self._closing.is_set():
            self._poll_status()
            if set(SERVICES) <= set(self._hashes):
                with self._lock:
                    if not self._closed:
                        self._write_metadata()
                return
            self._closing.wait(STATUS_POLL_S)

    def _write(self, log_time: int, key: str, payload: bytes) -> None:
        try:
            msg = codec.decode_any(payload)
        except codec.DecodeError:
            self.stats.undecodable += 1
            return
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channel(key, type(msg))
        seq = self._seq[channel] = self._seq.get(channel, -1) + 1
        self._writer.add_message(channel, log_time, dumps(codec.as_dict(msg)), log_time, seq)
        self.stats.messages += 1
        self.stats.per_topic[key] = self.stats.per_topic.get(key, 0) + 1

    def _channel(self, key: str, cls: type) -> int:
        name = codec.schema_of(cls)
        schema = self._schemas.get(name)
        if schema is None:
            data = dumps(codec.json_schema(cls))
            schema = self._schemas[name] = self._writer.register_schema(f"upaa.{name}", SCHEMA_ENCODING, data)
        channel = self._writer.register_channel(key, MESSAGE_ENCODING, schema, {"upaa_schema": name})
        self._channels[key] = channel
        self.stats.channels = len(self._channels)
        return channel

    def _poll_status(self) -> None:
        for service in set(SERVICES) - set(self._hashes):  # one query each: a wildcard get may not reach all
            with contextlib.suppress(Exception):  # a router going away mid-query is not the recording's fault
                for reply in self._session.get(self.keys.status(service), timeout=STATUS_TIMEOUT_S):
                    if reply.ok is None:
                        continue
                    with contextlib.suppress(codec.DecodeError):
                        st = codec.decode(Status, reply.ok.payload)
                        self._hashes[st.service] = st.config_hash

    def _write_metadata(self) -> None:
        hashes = sorted(set(self._hashes.values()))  # the poller has finished or stopped writing to it
        self.stats.config_hash = hashes[0] if len(hashes) == 1 else ("mixed" if hashes else "")
        meta = {
            "upaa_version": upaa_version(),
            "robot_id": self.keys.robot_id,
            "config_hash": self.stats.config_hash,
            "services": ",".join(sorted(self._hashes)),
            "router": self.endpoint,
            "started_utc_ns": str(self._t0_wall),
        }
        meta |= {f"config_hash.{s}": h for s, h in sorted(self._hashes.items())}
        self._writer.add_metadata(METADATA_NAME, meta)
        self._metadata_written = True

    def close(self) -> RecordStats:
        """Stop listening, write the metadata if it is not yet written, finish the file."""
        for handle in self._handles:
            with contextlib.suppress(Exception):
                handle.undeclare()
        self._handles.clear()
        self._closing.set()
        if self._poller is not None:
            self._poller.join()
        with self._lock:
            self._closed = True  # a callback already under way has finished; later ones write nothing
            if not self._metadata_written:
                if self._session is not None and not set(SERVICES) <= set(self._hashes):
                    self._poll_status()
                self._write_metadata()
            self._writer.finish()
            self._file.close()
        return self.stats


def record(path: str | Path, endpoint: str, robot_id: str = "r0", duration_s: float | None = None,
           stop: threading.Event | None = None, on_start: Callable[[], None] | None = None,
           progress: Callable[[RecordStats, float], None] | None = None, auth: Any = None,
           ) -> RecordStats:  # fmt: skip
    """Record until duration_s has passed or stop is set (Ctrl-C in the CLI).

    progress, if given, gets the running stats and the seconds recorded, about once a second.
    auth: Credentials for a secure router (the observer may subscribe to everything).
    """
    from upaa.services.shell import zenoh_config

    stop = stop or threading.Event()
    usrpwd = auth.usrpwd() if auth is not None else None
    with zenoh_config.session(zenoh_config.build("client", connect=[endpoint], usrpwd=usrpwd)) as session:
        rec = McapRecorder(path, robot_id, endpoint)
        try:
            rec.attach(session)
            if on_start is not None:
                on_start()
            t0 = time.monotonic()
            end = math.inf if duration_s is None else t0 + duration_s
            while not stop.wait(min(1.0, max(0.0, end - time.monotonic()))) and time.monotonic() < end:
                if progress is not None:
                    progress(rec.stats, time.monotonic() - t0)
        finally:
            stats = rec.close()
    return stats


class RecordProgress:
    """`upaa record`'s live line on stderr: rewritten in place on a terminal, else one every 10 s."""

    def __init__(self) -> None:
        self.line = ProgressLine("upaa record")
        self.next_s = 10.0
        self.done = self.line.done

    def __call__(self, stats: RecordStats, elapsed_s: float) -> None:
        if not self.line.tty and elapsed_s < self.next_s:
            return
        self.next_s = elapsed_s + 10.0
        self.line.show(f"{stats.messages} messages on {stats.channels} keys", elapsed_s)
