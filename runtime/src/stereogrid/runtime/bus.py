"""The zenoh bus: sessions, typed publishers and subscribers, procedures, latched values.

Payloads are protobuf with encoding `application/protobuf;{full message name}`. Subscribers decode
and validate; a message that fails is rejected with its reason and counted, and the node goes on.
"""

from __future__ import annotations

import collections
import datetime
import errno
import json
import logging
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

import json5
import zenoh
import zenoh.ext
from google.protobuf.message import Message

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import status_pb2

log = logging.getLogger("stereogrid.bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

PROTOBUF = "application/protobuf"


# ---------------------------------------------------------------- sessions


@dataclass
class BusConfig:
    """How to open the zenoh session. A json5 file gives the base; the fields here override it."""

    config_file: str | None = None
    mode: str | None = None  # "peer", "client" or "router"
    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast_scouting: bool | None = False
    # Extra zenoh settings as {"path/to/key": json value}.
    extra: dict[str, object] = field(default_factory=dict)


class BusError(RuntimeError):
    """A zenoh session that cannot open: a port another process holds, an endpoint nothing answers
    on, a malformed endpoint or setting. The message names the endpoint and what to do."""


_ENDPOINT_FORM = "expected PROTOCOL/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447"


def _zenoh_reason(exc: Exception) -> str:
    # zenoh's messages end with " at /path/to/source.rs:LINE." (sometimes more than once)
    return str(exc).split(" at /")[0].strip()


def _endpoint_in(text: str, candidates: list[str]) -> str:
    return next((e for e in candidates if e in text), candidates[0] if candidates else "")


def _in_use(endpoint: str) -> BusError:
    return BusError(
        f"{endpoint} is already in use: another `stereogrid run` (or a node or router started by "
        "hand) may hold it; stop that one (`stereogrid status` lists the graphs running here) or "
        "listen on another port"
    )


def check_session_config(bus: BusConfig) -> None:
    """What opening a session with `bus` would refuse, found now (a node calls this before its
    warm-up, which may compile for a minute): a malformed endpoint or zenoh file, and a tcp
    listen port that another process holds. BusError names it and what to do."""
    zenoh_config(bus)
    for endpoint in bus.listen or []:
        match = re.fullmatch(r"tcp/\[?([^\]]+?)\]?:(\d+)", endpoint.split("#")[0].split("?")[0])
        if match is None or match.group(2) == "0":
            continue
        host, port = match.group(1), int(match.group(2))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            # as zenoh's listener does: a port with only closing connections on it is free
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, port))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise _in_use(endpoint) from None
                # another trouble (an address not on this machine): zenoh's own error says it


def bus_error(exc: Exception, bus: BusConfig) -> BusError:
    """What went wrong opening a session with `bus`, in one sentence with what to do."""
    reason = _zenoh_reason(exc)
    listen, connect = list(bus.listen or []), list(bus.connect or [])
    if "Address already in use" in reason or "os error 98" in reason:
        return _in_use(_endpoint_in(reason, listen) or "its listen endpoint")
    if "Unable to connect to any of" in reason:
        where = ", ".join(connect) or "its connect endpoints"
        return BusError(
            f"nothing answers at {where}: start the router or graph there first "
            "(`stereogrid run GRAPH`), or check the address and port"
        )
    if "Endpoints must be of the form" in reason or "endpoint" in reason.lower():
        bad = reason.rsplit(": ", 1)[-1].split(" ")[0] if ": " in reason else reason
        return BusError(f"bad endpoint {bad!r}: {_ENDPOINT_FORM}")
    if "Can not create a new" in reason and "listener" in reason:
        where = _endpoint_in(reason, listen) or "its listen endpoint"
        return BusError(
            f"cannot listen on {where} ({reason}); listen on an address of this machine "
            "(e.g. tcp/127.0.0.1:0 for any free port)"
        )
    return BusError(
        f"the zenoh session does not open ({reason}); check --zenoh, --mode, --listen and --connect"
    )


def zenoh_config(bus: BusConfig) -> zenoh.Config:
    try:
        return _zenoh_config(bus)
    except zenoh.ZError as exc:
        raise bus_error(exc, bus) from None


def _zenoh_config(bus: BusConfig) -> zenoh.Config:
    if bus.config_file:
        path = Path(bus.config_file)
        if not path.exists():
            raise FileNotFoundError(f"zenoh config {path} does not exist")
        # Parse with json5 first so a syntax error names the file rather than a zenoh internal.
        json5.loads(path.read_text())
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
    if bus.mode is not None:
        if bus.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode {bus.mode!r}: expected peer, client or router")
        conf.insert_json5("mode", json.dumps(bus.mode))
    if bus.listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    if bus.connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    if bus.multicast_scouting is not None:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(bus.multicast_scouting)))
    for key, value in bus.extra.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(bus: BusConfig) -> zenoh.Session:
    """A zenoh session; BusError (naming the endpoint and what to do) when it cannot open."""
    config = zenoh_config(bus)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise bus_error(exc, bus) from None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (for tests and local graphs)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def loopback(port: int, *, listen: bool) -> BusConfig:
    """A peer on loopback, multicast scouting off: the listener binds port, others connect to it."""
    endpoint = f"tcp/127.0.0.1:{port}"
    if listen:
        return BusConfig(mode="peer", listen=[endpoint], connect=[])
    return BusConfig(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint])


def encoding_for(message_cls: type[Message]) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(codec.schema_name(message_cls))


def split_encoding(encoding: zenoh.Encoding | str | None) -> tuple[str, str | None]:
    """('application/protobuf', 'stereogrid.v1.X') from an encoding; schema None when absent."""
    text = str(encoding) if encoding is not None else ""
    mime, _, schema = text.partition(";")
    return mime, (schema or None)


def timestamp_ns(sample_timestamp: zenoh.Timestamp | None) -> int | None:
    if sample_timestamp is None:
        return None
    return int(sample_timestamp.get_time().timestamp() * 1e9)


# ---------------------------------------------------------------- counters


class Counters:
    """Thread-safe message counters and a latency window, reported in NodeStatus."""

    def __init__(self, latency_window: int = 256):
        self._lock = threading.Lock()
        self.received = 0
        self.processed = 0
        self.dropped = 0
        self.rejected = 0
        self.last_error = ""
        self._latencies: collections.deque[float] = collections.deque(maxlen=latency_window)

    def add(self, *, received: int = 0, processed: int = 0, dropped: int = 0) -> None:
        with self._lock:
            self.received += received
            self.processed += processed
            self.dropped += dropped

    def reject(self, reason: str) -> None:
        with self._lock:
            self.rejected += 1
            self.last_error = reason
        log.warning("rejected: %s", reason)

    def error(self, reason: str) -> None:
        with self._lock:
            self.last_error = reason
        log.error("%s", reason)

    def latency(self, ms: float) -> None:
        with self._lock:
            self._latencies.append(ms)

    def fill(self, status: status_pb2.NodeStatus) -> None:
        with self._lock:
            status.received = self.received
            status.processed = self.processed
            status.dropped = self.dropped
            status.rejected = self.rejected
            status.last_error = self.last_error
            if self._latencies:
                ordered = sorted(self._latencies)
                status.latency_ms_p50 = ordered[len(ordered) // 2]
                status.latency_ms_max = ordered[-1]


# ---------------------------------------------------------------- publish / subscribe


class Publisher(Generic[M]):
    """Publishes one message type on one key, with the protobuf schema in the encoding.

    `backlog` > 0 keeps the last that many messages for subscribers that ask (a late joiner, or
    one whose link was cut: Subscriber(recover=True) asks for what it has not seen); past the
    bound the oldest go first, and the subscriber counts them.
    `low_priority` sends below every other message (review images), so they never hold back one
    that a service acts on.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_cls: type[M],
        *,
        express: bool = False,
        block_when_congested: bool = False,
        backlog: int = 0,
        heartbeat_s: float = 0.5,
        low_priority: bool = False,
    ):
        if backlog < 0:
            raise ValueError(f"backlog must be >= 0, got {backlog}")
        self.key = key
        self.message_cls = message_cls
        self._session = session
        self._encoding = encoding_for(message_cls)
        congestion = (
            zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP
        )
        priority = zenoh.Priority.DATA_LOW if low_priority else zenoh.Priority.DATA
        self.backlog = backlog
        if backlog:
            self._publisher = zenoh.ext.declare_advanced_publisher(
                session,
                key,
                encoding=self._encoding,
                express=express,
                congestion_control=congestion,
                priority=priority,
                cache=zenoh.ext.CacheConfig(max_samples=backlog),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=heartbeat_s),
                publisher_detection=True,
            )
            # an advanced publisher reports no matching status: a plain one beside it, which
            # never puts, says whether anyone listens
            self._matcher = session.declare_publisher(key, encoding=self._encoding)
        else:
            self._publisher = session.declare_publisher(
                key,
                encoding=self._encoding,
                express=express,
                congestion_control=congestion,
                priority=priority,
            )
            self._matcher = self._publisher
        self._block = block_when_congested
        self.sent = 0

    @property
    def blocks_when_congested(self) -> bool:
        """A put that meets a congested link waits (True) or is dropped (False)."""
        return self._block

    def put(self, message: M) -> None:
        if not isinstance(message, self.message_cls):
            raise TypeError(
                f"{self.key} carries {self.message_cls.__name__}, not {type(message).__name__}"
            )
        self.put_bytes(codec.encode(message))

    def put_bytes(self, payload: bytes, attachment: bytes | None = None) -> None:
        self._publisher.put(payload, attachment=attachment, timestamp=self._session.new_timestamp())
        self.sent += 1

    @property
    def has_subscribers(self) -> bool:
        return bool(self._matcher.matching_status)

    def wait_for_subscribers(self, timeout: float = 5.0, settle: float = 0.05) -> bool:
        """Wait until a subscriber matches. zenoh reports the match slightly before its routes
        carry data (measured here: most puts right after the match were lost), hence `settle`."""
        deadline = time.monotonic() + timeout
        while not self._matcher.matching_status:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        time.sleep(settle)
        return True

    def close(self) -> None:
        self._publisher.undeclare()
        if self._matcher is not self._publisher:
            self._matcher.undeclare()


@dataclass
class Received(Generic[M]):
    key: str
    message: M
    recv_ns: int  # time.monotonic_ns() at arrival
    publish_ns: int | None  # zenoh timestamp of the publisher, wall clock
    attachment: bytes | None = None


class Subscriber(Generic[M]):
    """Decodes and validates one message type from a key expression.

    With a callback, each valid message is handed over on zenoh's thread. Otherwise messages wait in a
    bounded queue read by `get()`: policy "drop_oldest" keeps the newest (frames) and counts the
    drops; policy "block" holds the publisher back instead (evidence that must not be lost).
    `wake` (a node's Node.wake) is set on every valid message, so an idle node loop starts on it at
    once instead of at its next poll.

    `recover=True` asks publishers with a backlog (Publisher(backlog=N)) for what this subscriber
    missed: their backlog when it joins late, and, every `recover_period_s`, whatever it has not
    seen (after a cut link; measured here, the gap's heartbeat alone did not bring a cut's
    messages back once the publisher fell silent); what a backlog no longer held is counted in
    `missed` (and as dropped).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        message_cls: type[M],
        *,
        counters: Counters | None = None,
        callback: Callable[[Received[M]], None] | None = None,
        queue_size: int = 8,
        policy: str = "drop_oldest",
        validate: Callable[[M], None] | None = None,
        wake: threading.Event | None = None,
        recover: bool = False,
        recover_period_s: float = 1.0,
    ):
        if policy not in ("drop_oldest", "block"):
            raise ValueError(f"queue policy {policy!r}: expected drop_oldest or block")
        if queue_size < 1:
            raise ValueError("queue_size must be at least 1")
        self.key_expr = key_expr
        self.message_cls = message_cls
        self.counters = counters or Counters()
        self._callback = callback
        self._validate = validate
        self._wake = wake
        self._policy = policy
        self._queue: collections.deque[Received[M]] = collections.deque()
        self._queue_size = queue_size
        self._cond = threading.Condition()
        self._closed = False
        self._schema = codec.schema_name(message_cls)
        self.missed = 0
        if recover:
            self._subscriber = zenoh.ext.declare_advanced_subscriber(
                session,
                key_expr,
                self._on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(
                    periodic_queries=datetime.timedelta(seconds=recover_period_s)
                ),
                subscriber_detection=True,
            )
            self._miss_listener = self._subscriber.sample_miss_listener(self._on_miss)
        else:
            self._subscriber = session.declare_subscriber(key_expr, self._on_sample)
            self._miss_listener = None

    def _on_miss(self, miss) -> None:
        self.missed += miss.nb
        self.counters.add(dropped=miss.nb)
        log.warning("%s: %d messages of %s were gone from its backlog", self.key_expr, miss.nb,
                    miss.source)  # fmt: skip

    def _on_sample(self, sample: zenoh.Sample) -> None:
        recv_ns = time.monotonic_ns()
        self.counters.add(received=1)
        key = str(sample.key_expr)
        try:
            mime, schema = split_encoding(sample.encoding)
            if mime != PROTOBUF:
                raise MessageError(f"encoding is {mime or '(none)'!r}, expected {PROTOBUF}")
            message = codec.decode(self.message_cls, sample.payload.to_bytes(), schema or "")
            if self._validate is not None:
                self._validate(message)
        except MessageError as exc:
            self.counters.reject(f"{key}: {exc}")
            return
        except Exception as exc:  # a validator bug must not kill zenoh's thread either
            self.counters.reject(f"{key}: {type(exc).__name__}: {exc}")
            return
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        item = Received(key, message, recv_ns, timestamp_ns(sample.timestamp), attachment)
        if self._callback is not None:
            try:
                self._callback(item)
            except Exception as exc:
                self.counters.error(f"{key}: handler failed: {type(exc).__name__}: {exc}")
            if self._wake is not None:
                self._wake.set()
            return
        with self._cond:
            if self._policy == "block":
                while len(self._queue) >= self._queue_size and not self._closed:
                    self._cond.wait(0.1)
            elif len(self._queue) >= self._queue_size:
                self._queue.popleft()
                self.counters.add(dropped=1)
            self._queue.append(item)
            self._cond.notify_all()
        if self._wake is not None:
            self._wake.set()

    def get(self, timeout: float | None = None) -> Received[M] | None:
        """The oldest queued message, waiting up to timeout seconds; None when none came."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                remaining = None if deadline is None else deadline - time.monotonic()
                if self._closed or (remaining is not None and remaining <= 0):
                    return None
                self._cond.wait(remaining)
            item = self._queue.popleft()
            self._cond.notify_all()
            return item

    def pending(self) -> int:
        with self._cond:
            return len(self._queue)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._miss_listener is not None:
            self._miss_listener.undeclare()
        self._subscriber.undeclare()


class RawSubscriber:
    """Every sample on a key expression, undecoded (for the recorder)."""

    def __init__(
        self, session: zenoh.Session, key_expr: str, callback: Callable[[zenoh.Sample], None]
    ):
        self._subscriber = session.declare_subscriber(key_expr, callback)

    def close(self) -> None:
        self._subscriber.undeclare()


# ---------------------------------------------------------------- procedures


class RpcError(RuntimeError):
    """A procedure answered with an error reply, or did not answer."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class BadRequest(RpcError):
    def __init__(self, message: str):
        super().__init__("bad_request", message)


def _error_payload(code: str, message: str) -> bytes:
    return codec.encode(status_pb2.ErrorReply(code=code, message=message))


class Procedure(Generic[M, R]):
    """Serves key with handler(request) -> reply; failures become ErrorReply error replies.

    Raise RpcError (or BadRequest) in the handler to answer with that code and message.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_cls: type[M],
        reply_cls: type[R],
        handler: Callable[[M], R],
        *,
        counters: Counters | None = None,
    ):
        self.key = key
        self._request_cls = request_cls
        self._reply_cls = reply_cls
        self._handler = handler
        self._reply_encoding = encoding_for(reply_cls)
        self._error_encoding = encoding_for(status_pb2.ErrorReply)
        self.counters = counters or Counters()
        self._queryable = session.declare_queryable(key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        self.counters.add(received=1)
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            _, schema = split_encoding(query.encoding) if query.payload is not None else ("", None)
            request = codec.decode(self._request_cls, payload, schema)
            reply = self._handler(request)
            if not isinstance(reply, self._reply_cls):
                raise RpcError(
                    "internal",
                    f"handler returned {type(reply).__name__}, not {self._reply_cls.__name__}",
                )
            query.reply(self.key, codec.encode(reply), encoding=self._reply_encoding)
            self.counters.add(processed=1)
        except MessageError as exc:
            self.counters.reject(f"{self.key}: {exc}")
            query.reply_err(_error_payload("bad_request", str(exc)), encoding=self._error_encoding)
        except RpcError as exc:
            self.counters.reject(f"{self.key}: {exc}")
            query.reply_err(_error_payload(exc.code, exc.message), encoding=self._error_encoding)
        except Exception as exc:
            self.counters.error(f"{self.key}: {type(exc).__name__}: {exc}")
            query.reply_err(
                _error_payload("internal", f"{type(exc).__name__}: {exc}"),
                encoding=self._error_encoding,
            )

    def close(self) -> None:
        self._queryable.undeclare()


def call(
    session: zenoh.Session,
    key: str,
    request: Message,
    reply_cls: type[R],
    *,
    timeout: float = 5.0,
) -> R:
    """Ask a procedure; return its reply or raise RpcError (error reply, bad reply, or timeout)."""
    replies = session.get(
        key, payload=codec.encode(request), encoding=encoding_for(type(request)), timeout=timeout
    )
    for reply in replies:
        if reply.ok is not None:
            _, schema = split_encoding(reply.ok.encoding)
            try:
                return codec.decode(reply_cls, reply.ok.payload.to_bytes(), schema)
            except MessageError as exc:
                raise RpcError("bad_reply", str(exc)) from None
        try:
            err = codec.decode(status_pb2.ErrorReply, reply.err.payload.to_bytes())
        except MessageError:
            raise RpcError("error", reply.err.payload.to_bytes().decode(errors="replace")) from None
        raise RpcError(err.code or "error", err.message)
    raise RpcError("timeout", f"no reply from {key} within {timeout:g} s")


class Latched(Generic[M]):
    """A value published on key and also served there, so a late joiner can query the latest."""

    def __init__(self, session: zenoh.Session, key: str, message_cls: type[M]):
        self.key = key
        self._publisher = Publisher(session, key, message_cls)
        self._encoding = encoding_for(message_cls)
        self._lock = threading.Lock()
        self._latest: bytes | None = None
        self._queryable = session.declare_queryable(key, self._on_query)

    def put(self, message: M) -> None:
        payload = codec.encode(message)
        with self._lock:
            self._latest = payload
        self._publisher.put_bytes(payload)

    def put_again(self) -> None:
        """The latest value once more, for subscribers whose routes arrived after its put."""
        with self._lock:
            latest = self._latest
        if latest is not None:
            self._publisher.put_bytes(latest)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            latest = self._latest
        if latest is not None:
            query.reply(self.key, latest, encoding=self._encoding)

    def close(self) -> None:
        self._queryable.undeclare()
        self._publisher.close()


def fetch_all(
    session: zenoh.Session, key_expr: str, message_cls: type[M], *, timeout: float = 2.0
) -> list[tuple[str, M]]:
    """Every latched value on key_expr as (key, message); several nodes may answer on one key."""
    found: list[tuple[str, M]] = []
    replies = session.get(
        key_expr,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout,
    )
    for reply in replies:
        if reply.ok is None:
            continue
        _, schema = split_encoding(reply.ok.encoding)
        try:
            found.append(
                (
                    str(reply.ok.key_expr),
                    codec.decode(message_cls, reply.ok.payload.to_bytes(), schema),
                )
            )
        except MessageError as exc:
            log.warning("latched value on %s rejected: %s", reply.ok.key_expr, exc)
    return found


def fetch_latest(
    session: zenoh.Session, key_expr: str, message_cls: type[M], *, timeout: float = 2.0
) -> dict[str, M]:
    """The latched value on each key matching key_expr (invalid replies are skipped with a warning)."""
    return dict(fetch_all(session, key_expr, message_cls, timeout=timeout))


def alive_keys(session: zenoh.Session, key_expr: str, *, timeout: float = 1.0) -> list[str]:
    return sorted(
        str(r.ok.key_expr) for r in session.liveliness().get(key_expr, timeout=timeout) if r.ok
    )
