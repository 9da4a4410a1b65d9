"""`stereogrid export-foxglove IN.mcap OUT.mcap`: a bus log with Foxglove's views beside ours, and
the check that reads a log back through the schemas it carries."""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass, field
from pathlib import Path

from stereogrid.messages.codec import MessageError
from stereogrid.recorder import foxglove
from stereogrid.runtime.mcap_log import BusLogWriter, read_bus_log

log = logging.getLogger("stereogrid.recorder")


@dataclass
class ExportResult:
    messages_in: int = 0
    views_out: int = 0
    # our messages whose view could not be made (a record that does not validate), by reason
    skipped: collections.Counter = field(default_factory=collections.Counter)


def export_foxglove(
    src: str | Path,
    dst: str | Path,
    *,
    ours: bool = True,
    occupied: float = foxglove.OCCUPIED,
    progress=None,
) -> ExportResult:
    """Write dst: every message of src (ours=True) and each one's Foxglove views, at its times.
    Views already in src are made again, not copied."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: the output must be another file than the input")
    if not 0.0 < occupied < 1.0:
        raise ValueError(f"occupied {occupied}: a probability between 0 and 1")
    result = ExportResult()
    with BusLogWriter(dst) as writer:
        for m in read_bus_log(src):
            result.messages_in += 1
            if progress is not None:
                progress(result.messages_in)
            if ours:
                writer.write(m.key, m.schema, m.payload, m.log_time_ns, m.publish_time_ns)
            try:
                views = foxglove.views(m.key, m.schema, m.payload, occupied=occupied)
            except (MessageError, ValueError) as exc:
                result.skipped[f"{m.schema}: {str(exc)[:80]}"] += 1
                continue
            for topic, view in views:
                writer.write_view(topic, view, m.log_time_ns, m.publish_time_ns,
                                  view=foxglove.VIEW)  # fmt: skip
                result.views_out += 1
    for reason, n in result.skipped.items():
        log.warning("%d messages without a view: %s", n, reason)
    return result


@dataclass
class ChannelCheck:
    topic: str
    schema: str
    messages: int = 0
    decoded: int = 0


def check_log(path: str | Path) -> list[ChannelCheck]:
    """Every channel of an MCAP with its schema and count, each message decoded by a class built
    from the schema the file carries (mcap_protobuf's decoder), not from our own modules."""
    from google.protobuf.unknown_fields import UnknownFieldSet
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    rows: dict[int, ChannelCheck] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            row = rows.setdefault(
                channel.id, ChannelCheck(channel.topic, schema.name if schema else "")
            )
            row.messages += 1
            decode = factory.decoder_for(channel.message_encoding, schema)
            if decode is None:  # no schema: opaque bytes, which nothing can parse
                continue
            try:
                decoded = decode(message.data)
            except Exception:  # any failure to parse is what this counts
                continue
            # parsed, of the schema's type, and with no field the schema does not know
            if decoded.DESCRIPTOR.full_name == row.schema and not len(UnknownFieldSet(decoded)):
                row.decoded += 1
    return sorted(rows.values(), key=lambda r: r.topic)
