"""`upaa record`, `upaa replay` and `upaa plot`: a running system's upaa/<id>/** keys in an MCAP file.

The file opens in Foxglove as it is: one channel per key, message encoding "json" with a
"jsonschema" schema per message type (messages.json_schema), every decoded field present and
arrays as lists. Floats are written with Python's shortest round-trip repr, so a replay re-encodes
each message to the msgpack wire format bit for bit. The header's library names the upaa version;
a metadata record "upaa" holds the version, the robot id and the config hash from the services'
status replies. Chunks are small, so a file cut short (a crash, a full disk) loses little: replay
and plot read up to the cut, with a warning.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from common import messages
from common.keys import SERVICES, Keys
from services.cli_auth import add_auth_args, credentials_from
from services.progress import ProgressLine

MESSAGE_ENCODING = "json"  # Foxglove decodes json messages with a jsonschema schema
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "upaa"
CHUNK_SIZE = 64 * 1024  # bytes of messages per chunk: what a cut can lose at most
STATUS_POLL_S = 0.2
STATUS_TIMEOUT_S = 0.5


class RecordingError(RuntimeError):
    """A recording cannot be read (not MCAP, no upaa messages) or written."""


class TruncatedRecordingWarning(UserWarning):
    """The file ends before its footer: everything up to the cut was read."""


def upaa_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("upaa")
    except PackageNotFoundError:
        return "unknown"


def _dumps(d: dict[str, Any]) -> bytes:
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


# -- record ------------------------------------------------------------------------------------------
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
            msg = messages.decode_any(payload)
        except messages.DecodeError:
            self.stats.undecodable += 1
            return
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channel(key, type(msg))
        seq = self._seq[channel] = self._seq.get(channel, -1) + 1
        self._writer.add_message(channel, log_time, _dumps(messages.as_dict(msg)), log_time, seq)
        self.stats.messages += 1
        self.stats.per_topic[key] = self.stats.per_topic.get(key, 0) + 1

    def _channel(self, key: str, cls: type) -> int:
        name = messages.schema_of(cls)
        schema = self._schemas.get(name)
        if schema is None:
            data = _dumps(messages.json_schema(cls))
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
                    with contextlib.suppress(messages.DecodeError):
                        st = messages.decode(messages.Status, reply.ok.payload)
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
    from common import zenoh_config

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


# -- read --------------------------------------------------------------------------------------------
class Recorded(NamedTuple):
    key: str
    log_time_ns: int
    schema: str  # the upaa schema name, e.g. "state"
    data: dict[str, Any]  # as_dict(msg)


class Recording:
    """Reads an upaa MCAP file front to back; a file cut short is read up to the cut, with a warning."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording")
        self.library = ""
        self.metadata: dict[str, str] = {}
        self.truncated = ""  # why reading stopped early; "" if the file is whole
        self.count = 0

    def messages(self) -> Iterator[Recorded]:
        from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, str] = {}
        channels: dict[int, Channel] = {}
        self.count, self.truncated = 0, ""
        with open(self.path, "rb") as f:
            records = StreamReader(f).records
            try:
                first = next(records)
            except Exception as exc:
                raise RecordingError(f"{self.path}: not an MCAP file ({type(exc).__name__}: {exc})") from None
            if not isinstance(first, Header):
                raise RecordingError(f"{self.path}: an MCAP file must start with a header")
            self.library = first.library
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except Exception as exc:  # EndOfFile, a cut chunk (zstd, struct), a bad length
                    self._cut(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
                    return
                if isinstance(record, Schema):
                    schemas[record.id] = record.name.removeprefix("upaa.")
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    self.metadata = dict(record.metadata)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None or channel.message_encoding != MESSAGE_ENCODING:
                        continue
                    try:
                        data = json.loads(record.data)
                    except ValueError:
                        self._cut("a message is not JSON")
                        return
                    self.count += 1
                    yield Recorded(channel.topic, record.log_time, schemas.get(channel.schema_id, ""), data)
                elif isinstance(record, Footer):
                    return

    def _cut(self, why: str) -> None:
        self.truncated = why
        warnings.warn(
            f"{self.path} is truncated ({why}): read {self.count} messages up to the cut",
            TruncatedRecordingWarning,
            stacklevel=3,
        )


# -- replay ------------------------------------------------------------------------------------------
@dataclass
class ReplayStats:
    messages: int = 0
    skipped: int = 0  # recorded messages that no longer decode (not sent)
    truncated: str = ""
    duration_s: float = 0.0


def parse_rate(text: str) -> float | None:
    """"max" -> None (as fast as possible); otherwise a speed-up factor > 0 (1.0: the original rate)."""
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

    from common import zenoh_config

    stop = stop or threading.Event()
    rec = Recording(path)
    stats = ReplayStats()
    with zenoh_config.session(zenoh_config.build("client", connect=[endpoint])) as session:
        live = live_services(session)
        if live:
            raise RecordingError(f"upaa services are alive at {endpoint} ({', '.join(live)}): a replay would "
                                 "command them; replay into a router of its own")  # fmt: skip
        pubs: dict[str, Any] = {}
        encoding = zenoh.Encoding(messages.ENCODING)
        t_first: int | None = None
        t0 = 0.0
        for m in rec.messages():
            if stop.is_set():
                break
            try:
                payload = messages.encode(messages.from_dict(m.data))
            except (messages.DecodeError, ValueError, TypeError):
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


# -- plot --------------------------------------------------------------------------------------------
def load_series(path: str | Path, axis: int | None = None) -> tuple[dict[str, Any], int, Recording]:
    """The Series columns common.plotting.fig3 needs, rebuilt from the recorded telemetry, limits,
    state and truth (as services.up.build_result does). Returns (data, axis, recording).

    A tick needs its telemetry and state; its limits are those the telemetry names (the first
    recorded limits stand in for the initial limits(-1)); without truth (a real robot) the box is NaN.
    axis: None infers the push axis as the one along which x_d moved most.
    """
    import numpy as np

    from common.series import Series
    from common.types import Limits, RobotState, Telemetry

    rec = Recording(path)
    tel: dict[int, Telemetry] = {}
    state: dict[int, RobotState] = {}
    limits: dict[int, Limits] = {}
    box: dict[int, Any] = {}
    stores = {"telemetry": tel, "state": state, "limits": limits}
    for m in rec.messages():
        if m.schema not in ("telemetry", "state", "limits", "truth"):
            continue
        try:
            msg = messages.from_dict(m.data)
        except messages.DecodeError:
            continue
        if m.schema == "truth":
            box[msg.seq] = msg.box_pos
        else:
            stores[m.schema][msg.seq] = msg
    ticks = [k for k in sorted(tel) if k in state]
    if not ticks or not limits:
        raise RecordingError(f"{path}: no telemetry with its state and limits to plot")
    first = limits[min(limits)]
    series = Series(len(ticks))
    nan3 = np.full(3, np.nan)
    for k in ticks:
        t = tel[k]
        series.record(t, limits.get(t.limits_seq, first), state[k], box.get(k, nan3))
    data = series.data()
    if axis is None:
        run = data["running"] > 0.5
        x_d = data["x_d"][run] if run.any() else data["x_d"]
        axis = int(np.argmax(np.ptp(x_d, axis=0)))
    return data, axis, rec


def plot(path: str | Path, out_dir: str | Path | None = None, axis: int | None = None) -> Path:
    """Fig. 3 (pose, requested power with p_plus, valve gain) of a recording, as <stem>.fig3.png."""
    from common.plotting import fig3

    path = Path(path)
    data, axis, _ = load_series(path, axis)
    out = Path(out_dir) if out_dir else path.parent
    out.mkdir(parents=True, exist_ok=True)
    return fig3({path.stem: data}, axis, out / f"{path.stem}.fig3.png")


# -- the command line --------------------------------------------------------------------------------
def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _warn_to_stderr(command: str) -> None:
    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        print(f"upaa {command}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def _zenoh_errors(command: str, endpoint: str, run: Callable[[], int]) -> int:
    import zenoh

    try:
        return run()
    except zenoh.ZError as exc:
        from common.zenoh_config import join_error

        print(f"upaa {command}: {join_error(endpoint, exc)}", file=sys.stderr)
        return 1
    except (RecordingError, OSError) as exc:
        print(f"upaa {command}: {exc}", file=sys.stderr)
        return 1


def cmd_record(args: argparse.Namespace) -> int:
    stop = _stop_on_signals()

    def started() -> None:
        key = Keys(args.robot).all
        print(f"upaa record: recording {key} from {args.router} to {args.out}", file=sys.stderr, flush=True)

    def run() -> int:
        from common.config import Config
        from services.realtime import tune_process

        tune_process(Config(), "recorder")  # SCHED_FIFO 10 where permitted: keeps up beside the services
        progress, auth = RecordProgress(), credentials_from(args, "observer")
        stats = record(args.out, args.router, args.robot, args.duration, stop, started, progress, auth)
        progress.done()
        print(json.dumps({"path": stats.path, "messages": stats.messages, "channels": stats.channels,
                          "undecodable": stats.undecodable, "config_hash": stats.config_hash}))  # fmt: skip
        return 0

    return _zenoh_errors("record", args.router, run)


def cmd_replay(args: argparse.Namespace) -> int:
    _warn_to_stderr("replay")
    stop = _stop_on_signals()

    def run() -> int:
        stats = replay(args.recording, args.router, args.rate, stop=stop)
        print(json.dumps(stats.__dict__))
        return 0

    return _zenoh_errors("replay", args.router, run)


def cmd_plot(args: argparse.Namespace) -> int:
    _warn_to_stderr("plot")
    try:
        print(plot(args.recording, args.out, args.axis))
    except (RecordingError, OSError) as exc:
        print(f"upaa plot: {exc}", file=sys.stderr)
        return 1
    return 0


def add_parsers(sub: Any, default_router: str = "tcp/127.0.0.1:7447") -> None:
    """`upaa record`, `upaa replay` and `upaa plot` (sub: the CLI's subparsers)."""
    p = sub.add_parser("record", help="record every upaa/<robot>/** key of a running system to MCAP")
    add_auth_args(p, "observer")
    p.add_argument("out", metavar="OUT.mcap")
    p.add_argument("--router", default=default_router, help="router endpoint")
    p.add_argument("--robot", default="r0", help="robot id (namespace upaa/<robot>/...)")
    p.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    p.set_defaults(handler=cmd_record)

    p = sub.add_parser("replay", help="republish a recording on Zenoh (into a router with no live system)")
    p.add_argument("recording", metavar="IN.mcap")
    p.add_argument("--router", default=default_router, help="router endpoint")
    p.add_argument("--rate", type=parse_rate, default=1.0, metavar="1.0|N|max",
                   help="1.0: the recorded timing; N: N times faster; max: as fast as possible")  # fmt: skip
    p.set_defaults(handler=cmd_replay)

    p = sub.add_parser("plot", help="the paper's Fig. 3 panels from a recording")
    p.add_argument("recording", metavar="RECORDING.mcap")
    p.add_argument("--out", metavar="DIR", help="output folder (default: next to the recording)")
    p.add_argument("--axis", type=int, choices=[0, 1, 2], help="push axis (default: where x_d moved most)")
    p.set_defaults(handler=cmd_plot)
