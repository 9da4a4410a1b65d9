"""Bus logs as MCAP: one channel per key, protobuf schemas as FileDescriptorSets.

The writer is chunked and indexed; `flush()` closes the chunk in progress so that a process killed
afterwards leaves a readable prefix. The reader reads such truncated files up to the last whole record.
"""

from __future__ import annotations

import contextlib
import logging
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from stereogrid.messages import codec

log = logging.getLogger("stereogrid.mcap")

PROFILE = "stereogrid"
# Channel metadata of a view: another schema's rendering of our messages (e.g. Foxglove's), which
# replay and scoring skip: read_bus_log yields our messages only unless asked.
VIEW = "view"


@dataclass
class LoggedMessage:
    key: str
    schema: str  # full protobuf message name, "" when the sender gave none
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


class BusLogWriter:
    """Writes bus messages to an MCAP file, registering each key's channel and schema on first use."""

    def __init__(
        self, path: str | Path, chunk_size: int = 4 * 1024 * 1024, compression: str = "zstd"
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        kind = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in kind:
            raise ValueError(f"mcap compression {compression!r}: expected zstd, lz4 or none")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kind[compression])
        self._writer.start(profile=PROFILE, library="stereogrid-recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self.messages = 0
        self._closed = False

    def _schema_id(self, schema: str) -> int:
        if schema not in self._schemas:
            if schema in codec.MESSAGE_TYPES:
                data = build_file_descriptor_set(codec.MESSAGE_TYPES[schema]).SerializeToString()
                self._schemas[schema] = self._writer.register_schema(schema, "protobuf", data)
            else:
                self._schemas[schema] = 0  # no schema: the payload is recorded as opaque bytes
        return self._schemas[schema]

    def write(
        self,
        key: str,
        schema: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        *,
        view: str = "",
    ) -> None:
        channel_key = (key, schema)
        if channel_key not in self._channels:
            schema_id = self._schema_id(schema)
            metadata = {"schema": schema} if schema else {}
            if view:
                metadata[VIEW] = view
            self._channels[channel_key] = self._writer.register_channel(
                topic=key,
                message_encoding="protobuf" if schema_id else "",
                schema_id=schema_id,
                metadata=metadata,
            )
        channel_id = self._channels[channel_key]
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=int(log_time_ns),
            publish_time=int(publish_time_ns),
            data=payload,
            sequence=seq,
        )
        self.messages += 1

    def write_view(
        self, topic: str, message, log_time_ns: int, publish_time_ns: int, *, view: str
    ) -> None:
        """A message of another schema family (e.g. foxglove.PointCloud) on a view channel."""
        schema = message.DESCRIPTOR.full_name
        if schema not in self._schemas:
            data = build_file_descriptor_set(type(message)).SerializeToString()
            self._schemas[schema] = self._writer.register_schema(schema, "protobuf", data)
        self.write(topic, schema, message.SerializeToString(), log_time_ns, publish_time_ns,
                   view=view)  # fmt: skip

    def flush(self) -> None:
        """Close the chunk in progress and push it to the file (survives a SIGKILL afterwards)."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._writer.finish()
            self._file.flush()
        except OSError:
            self.abandon()  # the file without its summary, readable up to its last whole chunk
            raise
        self._closed = True
        self._file.close()

    def abandon(self) -> None:
        """Stop writing after a write failed (a full disk): the file keeps its whole chunks, with
        no summary, as a killed recorder's would; what the failed write left half done is lost."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):
            self._file.close()  # its buffer's flush fails again; the descriptor is closed anyway

    def __enter__(self) -> BusLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class EndedEarly:
    """Where a bus log stops short of its end (a recorder killed, or its disk full): the messages
    before `offset` (the end of the last whole record) were read; the rest is lost."""

    path: str
    offset: int  # bytes read as whole records
    size: int  # the file's size
    messages: int  # messages read before the damage
    last_log_time_ns: int  # the last one's log time (0: none)
    reason: str

    def describe(self) -> str:
        last = f", the last logged at {self.last_log_time_ns} ns" if self.messages else ""
        return (
            f"{self.path} ends early at byte {self.offset} of {self.size} ({self.reason}): "
            f"{self.messages} messages before it{last}; what came after is not in the file"
        )


def read_bus_log(
    path: str | Path,
    *,
    allow_truncated: bool = True,
    on_ended_early: Callable[[EndedEarly], None] | None = None,
    include_views: bool = False,
) -> Iterator[LoggedMessage]:
    """Messages in file order. A truncated file (a killed recorder, a full disk) yields its
    readable prefix and reports where it stopped to `on_ended_early` (and the log); a file that is
    not an MCAP file at all is refused with ValueError. Views (channels marked VIEW) are skipped
    unless include_views."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    if path.is_dir():
        raise IsADirectoryError(0, "a folder, not an MCAP file", str(path))
    size = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[: len(head)] or (len(head) < len(MCAP_MAGIC) and size > len(head)):
            raise ValueError(
                f"{path} is not an MCAP file (it does not begin with MCAP's magic bytes); give a "
                "bus log that `stereogrid record` wrote"
            )
        f.seek(0)
        reader = StreamReader(f, skip_magic=False)
        messages = 0
        last_ns = 0
        whole = 0  # the end of the last whole record
        try:
            for record in reader.records:
                whole = f.tell()
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None or (VIEW in channel.metadata and not include_views):
                        continue
                    schema = schemas.get(channel.schema_id)
                    messages += 1
                    last_ns = record.log_time
                    yield LoggedMessage(
                        key=channel.topic,
                        schema=schema.name if schema else channel.metadata.get("schema", ""),
                        payload=record.data,
                        log_time_ns=record.log_time,
                        publish_time_ns=record.publish_time,
                        sequence=record.sequence,
                    )
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            if not allow_truncated:
                raise
            reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            ended = EndedEarly(str(path), whole, size, messages, last_ns, reason)
            log.warning("%s", ended.describe())
            if on_ended_early is not None:
                on_ended_early(ended)
