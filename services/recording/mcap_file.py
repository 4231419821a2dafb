"""What an upaa MCAP file holds (encodings, the metadata record, the version) and reading one back."""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

MESSAGE_ENCODING = "json"  # Foxglove decodes json messages with a jsonschema schema
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "upaa"
CHUNK_SIZE = 64 * 1024  # bytes of messages per chunk: what a cut can lose at most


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


def dumps(d: dict[str, Any]) -> bytes:
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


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
