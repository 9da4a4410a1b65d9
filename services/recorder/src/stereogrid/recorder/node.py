"""recorder: every message on the bus into an MCAP file, and an MCAP file back onto the bus."""

from __future__ import annotations

import collections
import errno
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from stereogrid.messages.codec import MessageError
from stereogrid.recorder import foxglove
from stereogrid.recorder.config import RecorderConfig
from stereogrid.runtime import bus
from stereogrid.runtime.mcap_log import BusLogWriter, EndedEarly, read_bus_log
from stereogrid.runtime.node import Node, NodeConfig

log = logging.getLogger("stereogrid.recorder")


class RecorderNode(Node):
    service = "recorder"

    def __init__(self, config: NodeConfig, recorder: RecorderConfig):
        super().__init__(config, recorder)
        self.recorder = recorder
        self._pending: collections.deque[tuple[str, str, bytes, int, int]] = collections.deque()
        self._lock = threading.Lock()
        self._writer: BusLogWriter | None = None
        self._subscriber: bus.RawSubscriber | None = None
        self._next_flush = 0.0
        self._last_recorded: dict[str, int] = {}  # key -> log time of its last recorded message
        # why recording stopped (a write failed: a full disk, a removed device); the node stays up
        # and says so in its status, and what comes afterwards is counted as dropped
        self.failed = ""

    def start(self) -> None:
        self._writer = BusLogWriter(
            self.recorder.output,
            chunk_size=self.recorder.chunk_size,
            compression=self.recorder.compression,
        )
        self._subscriber = bus.RawSubscriber(self.session, self.recorder.key_expr, self._on_sample)
        self._next_flush = time.monotonic() + self.recorder.flush_period_s
        self.metrics.update(recording=1.0, messages_written=0.0)
        log.info("recording %s to %s", self.recorder.key_expr, self.recorder.output)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Only queue here: compression and file writes happen on the node's own thread.
        log_ns = time.time_ns()
        if sample.kind != zenoh.SampleKind.PUT:
            return
        _, schema = bus.split_encoding(sample.encoding)
        publish_ns = bus.timestamp_ns(sample.timestamp) or log_ns
        if self.failed:
            self.counters.add(received=1, dropped=1)
            return
        key = str(sample.key_expr)
        if self._throttled(key, log_ns):
            self.counters.add(received=1)
            self.metrics["throttled"] = self.metrics.get("throttled", 0.0) + 1
            return
        item = (key, schema or "", sample.payload.to_bytes(), log_ns, publish_ns)
        with self._lock:
            self._pending.append(item)
        self.counters.add(received=1)

    def _throttled(self, key: str, log_ns: int) -> bool:
        """A key under min_period_s whose last recorded message is more recent than its period."""
        if not self.recorder.min_period_s:
            return False
        period = self.recorder.min_period_s.get("/".join(key.rsplit("/", 2)[-2:]))
        if period is None:
            return False
        last = self._last_recorded.get(key)
        if last is not None and log_ns - last < period * 1e9:
            return True
        self._last_recorded[key] = log_ns
        return False

    def _drain(self) -> int:
        with self._lock:
            items = list(self._pending)
            self._pending.clear()
        if self.failed:
            self.counters.add(dropped=len(items))
            return 0
        done = 0
        try:
            for key, schema, payload, log_ns, publish_ns in items:
                self._writer.write(key, schema, payload, log_ns, publish_ns)
                if self.recorder.foxglove:
                    self._write_views(key, schema, payload, log_ns, publish_ns)
                done += 1
        except OSError as exc:
            self._fail(exc)
            self.counters.add(processed=done, dropped=len(items) - done)
            return done
        self.counters.add(processed=done)
        return done

    def _flush(self) -> None:
        try:
            self._writer.flush()
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """A write failed: stop recording, keep what the file holds, say why in the status."""
        why = "no space left on its device" if exc.errno == errno.ENOSPC else str(exc)
        self.failed = (
            f"recording stopped: writing {self.recorder.output} failed ({why}) after "
            f"{self._writer.messages} messages; the file holds those up to its last whole chunk "
            "(`stereogrid replay` reads them); free space or record elsewhere, then restart it"
        )
        self._writer.abandon()
        self.metrics.update(recording=0.0, messages_written=float(self._writer.messages))
        self.counters.error(self.failed)

    def _write_views(self, key, schema, payload, log_ns, publish_ns) -> None:
        try:
            views = foxglove.views(key, schema, payload, occupied=self.recorder.foxglove_occupied)
        except (MessageError, ValueError) as exc:  # recorded as it came; only its view is missing
            skipped = self.metrics.get("views_skipped", 0.0)
            self.metrics["views_skipped"] = skipped + 1
            if not skipped:  # said once; the count goes on in the status
                self.counters.error(f"no Foxglove view of a {schema} on {key}: {exc}"[:200])
            return
        for topic, view in views:
            self._writer.write_view(topic, view, log_ns, publish_ns, view=foxglove.VIEW)
        if views:
            self.metrics["views_written"] = self.metrics.get("views_written", 0.0) + len(views)

    def step(self) -> bool:
        written = self._drain()
        now = time.monotonic()
        if now >= self._next_flush and not self.failed:
            self._flush()
            self._next_flush = now + self.recorder.flush_period_s
            self.metrics["messages_written"] = float(self._writer.messages)
        return written > 0

    def stop(self) -> None:
        if self._subscriber is not None:
            self._subscriber.close()
        if self._writer is None:
            return
        self._drain()
        if self.failed:
            log.error("%s", self.failed)
            return
        try:
            self._writer.close()
        except OSError as exc:  # the summary at the end did not fit
            self._fail(exc)
            log.error("%s", self.failed)
            return
        log.info("wrote %d messages to %s", self._writer.messages, self.recorder.output)


@dataclass
class ReplayResult:
    messages: int
    seconds: float
    keys: int
    # where a truncated file stopped (its messages before that point were replayed); None: whole
    ended_early: EndedEarly | None = None


def replay(
    session: zenoh.Session,
    path: str | Path,
    *,
    rate: float = 1.0,
    fast: bool = False,
    loop: bool = False,
    key_expr: str | None = None,
    stop: threading.Event | None = None,
    on_message: Callable[[int], None] | None = None,
) -> ReplayResult:
    """Publish an MCAP bus log back on its keys, with the recorded spacing scaled by 1/rate. A
    truncated file replays what it holds; the result says where it stopped."""
    if rate <= 0:
        raise ValueError(f"replay rate must be positive, got {rate}")
    ended: list[EndedEarly] = []
    logged = read_bus_log(path, on_ended_early=ended.append)
    messages = sorted(logged, key=lambda m: (m.log_time_ns, m.sequence))
    if key_expr is not None:
        selector = zenoh.KeyExpr(key_expr)
        messages = [m for m in messages if selector.intersects(zenoh.KeyExpr(m.key))]
    publishers: dict[tuple[str, str], zenoh.Publisher] = {}
    for m in messages:
        if (m.key, m.schema) not in publishers:
            encoding = (
                zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(m.schema)
                if m.schema
                else zenoh.Encoding.APPLICATION_OCTET_STREAM
            )
            publishers[(m.key, m.schema)] = session.declare_publisher(
                m.key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK
            )
    stop = stop or threading.Event()
    sent = 0
    t0 = time.monotonic()
    while True:
        if not messages:
            break
        start_wall = time.monotonic()
        first_log = messages[0].log_time_ns
        for m in messages:
            if stop.is_set():
                break
            if not fast:
                due = start_wall + (m.log_time_ns - first_log) * 1e-9 / rate
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            publishers[(m.key, m.schema)].put(m.payload, timestamp=session.new_timestamp())
            sent += 1
            if on_message is not None:
                on_message(sent)
        if not loop or stop.is_set():
            break
    for p in publishers.values():
        p.undeclare()
    keys = len({k for k, _ in publishers})
    return ReplayResult(sent, time.monotonic() - t0, keys, ended[0] if ended else None)
