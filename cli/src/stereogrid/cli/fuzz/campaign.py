"""What every service's fuzz campaign shares: cases, the raw bus actions, the probes of the
service's health (its process, its NodeStatus counters, a digest of its state), the report.

A case is one hostile input (or a short burst of them): puts of raw payloads on the service's
input keys and/or one call of a procedure with a raw request. After each case the service must
still run, must have counted the rejection where the case is one it must reject (its NodeStatus
`rejected` went up, a procedure answered an error reply other than `internal`), and its state
digest must equal the digest before the case.
"""

from __future__ import annotations

import hashlib
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import zenoh
from google.protobuf.message import Message

from stereogrid.cli.conform import kit
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.runtime import bus, keys
from stereogrid.v1 import status_pb2

PROTOBUF = zenoh.Encoding.APPLICATION_PROTOBUF


@dataclass
class Put:
    key: str
    payload: bytes
    schema: str | None  # None: the encoding names no schema
    mime: str = "application/protobuf"

    def encoding(self) -> zenoh.Encoding:
        if self.mime != "application/protobuf":
            return zenoh.Encoding(self.mime)
        return PROTOBUF.with_schema(self.schema) if self.schema else PROTOBUF


@dataclass
class Call:
    key: str
    payload: bytes
    schema: str | None
    reply_cls: type[Message]


@dataclass
class Case:
    """kind: what the case is (its row in the table); reject: the service must count a
    rejection (at least `rejects` of them); otherwise it must merely survive it unchanged."""

    kind: str
    puts: list[Put] = field(default_factory=list)
    call: Call | None = None
    reject: bool = True
    rejects: int = 1
    rate_hz: float = 0.0  # pacing of the puts (0: back to back)


def put_msg(key: str, msg: Message) -> Put:
    return Put(key, codec.encode(msg), codec.schema_name(msg))


def call_msg(key: str, msg: Message, reply_cls: type[Message]) -> Call:
    return Call(key, codec.encode(msg), codec.schema_name(msg), reply_cls)


def copy(msg: Message) -> Message:
    m = type(msg)()
    m.CopyFrom(msg)
    return m


def mutate(msg: Message, fn: Callable[[Message], object]) -> Message:
    m = copy(msg)
    fn(m)
    return m


# ---------------------------------------------------------------- generic hostile payloads

OTHER = status_pb2.NodeStatus(service="not_this", node_id="fuzz", last_error="x" * 64)


def generic_puts(name: str, key: str, good: Callable[[], Message], other_key: str,
                 rate_hz: float) -> list[tuple[str, Callable[[random.Random], Case]]]:  # fmt: skip
    """(kind, make(rng) -> Case) for one input key: bytes-level damage, a message of another
    type, no protobuf encoding, another robot's key, a 10x flood."""

    def schema():
        return codec.schema_name(good())

    def truncated(rng):
        raw = codec.encode(good())
        cut = max(1, len(raw) // 2 + rng.randint(-16, 16))
        return Case(f"{name}: truncated payload", [Put(key, raw[:cut], schema())])

    def random_bytes(rng):
        n = rng.randint(1, 4096)
        return Case(f"{name}: random bytes", [Put(key, rng.randbytes(n), schema())])

    def flood(rng):
        n = max(10, round(10 * rate_hz))  # one second at 10x the rated rate
        puts = [Put(key, b"\xff" + rng.randbytes(rng.randint(8, 256)), schema()) for _ in range(n)]
        return Case(f"{name}: flood of {n} bad messages in 1 s (10x rate)", puts, rejects=n,
                    rate_hz=10 * rate_hz)  # fmt: skip

    return [
        (f"{name}: empty payload", lambda rng: Case(f"{name}: empty payload", [Put(key, b"", schema())])),
        (f"{name}: truncated payload", truncated),
        (f"{name}: random bytes", random_bytes),
        (f"{name}: another message type", lambda rng: Case(
            f"{name}: another message type", [put_msg(key, OTHER)])),
        (f"{name}: its bytes under another schema", lambda rng: Case(
            f"{name}: its bytes under another schema",
            [Put(key, codec.encode(good()), "stereogrid.v1.NodeStatus")])),
        (f"{name}: no protobuf encoding", lambda rng: Case(
            f"{name}: no protobuf encoding",
            [Put(key, codec.encode(good()), None, mime="text/plain")])),
        (f"{name}: another robot's key", lambda rng: Case(
            f"{name}: another robot's key", [put_msg(other_key, good())], reject=False)),
        (f"{name}: flood", flood),
    ]  # fmt: skip


def generic_calls(name: str, key: str, good: Callable[[], Message], reply_cls,
                  empty_is_bad: bool) -> list[tuple[str, Callable[[random.Random], Case]]]:  # fmt: skip
    def c(kind, payload, schema, reject=True):
        return Case(f"{name}: {kind}", call=Call(key, payload, schema, reply_cls), reject=reject)

    def schema():
        return codec.schema_name(good())

    out = [
        (f"{name}: random bytes", lambda rng: c("random bytes", b"\xff" + rng.randbytes(rng.randint(1, 512)), schema())),
        (f"{name}: another message type", lambda rng: c("another message type", codec.encode(OTHER), codec.schema_name(OTHER))),
        (f"{name}: truncated request", lambda rng: c("truncated request", codec.encode(good())[: len(codec.encode(good())) // 2], schema())),
    ]  # fmt: skip
    if empty_is_bad:
        out.append((f"{name}: empty request", lambda rng: c("empty request", b"", schema())))
    return out


# ---------------------------------------------------------------- the report


@dataclass
class Result:
    kind: str
    passed: bool
    ms: float
    detail: str


@dataclass
class FuzzReport:
    service: str
    seed: int
    results: list[Result] = field(default_factory=list)
    crashes: int = 0
    state_changes: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[str]:
        return [f"{r.kind}: {r.detail}" for r in self.results if not r.passed]

    @property
    def passed(self) -> bool:
        return bool(self.results) and not self.failed and not self.crashes

    def summary(self) -> dict:
        rejects = [r.ms for r in self.results if r.ms >= 0]
        return {
            "service": self.service,
            "cases": len(self.results),
            "kinds": len({r.kind for r in self.results}),
            "crashes": self.crashes,
            "state_changes": self.state_changes,
            "slowest_reject_ms": round(max(rejects), 1) if rejects else 0.0,
            "failed": self.failed,
        }

    def table(self) -> str:
        by_kind: dict[str, list[Result]] = {}
        for r in self.results:
            by_kind.setdefault(r.kind, []).append(r)
        width = max([len(k) for k in by_kind] + [4])
        lines = [f"fuzz {self.service} (seed {self.seed})",
                 f"{'kind':{width}}  cases  result  slowest  detail"]  # fmt: skip
        for kind, rs in by_kind.items():
            bad = [r for r in rs if not r.passed]
            ms = max(r.ms for r in rs)
            shown = (bad or rs)[0].detail
            lines.append(f"{kind:{width}}  {len(rs):5d}  {'FAIL' if bad else 'pass':6}  "
                         f"{ms:6.0f} ms  {shown}"[:220])  # fmt: skip
        lines += self.notes
        n_bad = len(self.failed)
        lines.append(f"{'PASSED' if self.passed else 'FAILED'}: {len(self.results) - n_bad} of "
                     f"{len(self.results)} cases pass; {self.crashes} crashes, "
                     f"{self.state_changes} state changes")  # fmt: skip
        return "\n".join(lines)


class FuzzError(RuntimeError):
    """The campaign cannot go on (the service never came up, or died while being prepared)."""


# ---------------------------------------------------------------- the campaign


def digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else repr(p).encode())
    return h.hexdigest()[:16]


class Campaign:
    """One service under fire. Subclasses: prepare() (give it state worth keeping), state() (a
    digest of that state), kinds() (the case makers)."""

    service = ""
    command: ClassVar[list[str]] = []
    # kinds that found a defect in our service (fixed since): every campaign runs them first
    regressions: tuple[str, ...] = ()

    def __init__(self, session, robot: str, proc: kit.Process | None, *, step_s: float = 10.0):
        self.session = session
        self.robot = robot
        self.proc = proc
        self.step_s = step_s
        self.other_robot = f"{robot}_not_served"

    # keys
    def key(self, service: str, output: str, robot: str | None = None) -> str:
        return keys.topic(robot or self.robot, service, output)

    def procedure(self, name: str) -> str:
        return keys.procedure(self.robot, self.service, name)

    # hooks
    def prepare(self) -> None:
        pass

    def state(self) -> str:
        raise NotImplementedError

    def kinds(self) -> list[tuple[str, Callable[[random.Random], Case]]]:
        raise NotImplementedError

    def after(self) -> tuple[bool, str]:
        """After the campaign: a good input still gets its answer."""
        return True, ""

    def close(self) -> None:
        pass

    # probes
    def status(self) -> status_pb2.NodeStatus | None:
        return kit.latest_status(self.session, self.robot, self.service)

    def fresh_status(self, after_ns: int, timeout: float = 5.0, predicate=None):
        """The first status stamped after after_ns (wall clock) that satisfies predicate."""
        deadline = time.monotonic() + timeout
        last = None
        while True:
            s = self.status()
            if s is not None and s.header.stamp_ns > after_ns:
                last = s
                if predicate is None or predicate(s):
                    return s, last
            if time.monotonic() > deadline:
                return None, last
            time.sleep(0.01)

    def alive(self) -> bool:
        return not (self.proc is not None and self.proc.exited())

    def put(self, p: Put) -> None:
        self.session.put(p.key, p.payload, encoding=p.encoding(),
                         timestamp=self.session.new_timestamp())  # fmt: skip

    def call(self, c: Call, timeout: float) -> tuple[str, object]:
        """('ok', reply) | ('err', ErrorReply or text) | ('timeout', None) | ('bad', why)."""
        enc = PROTOBUF.with_schema(c.schema) if c.schema else PROTOBUF
        replies = self.session.get(c.key, payload=c.payload, encoding=enc, timeout=timeout)
        for r in replies:
            if r.ok is not None:
                _, schema = bus.split_encoding(r.ok.encoding)
                try:
                    return "ok", codec.decode(c.reply_cls, r.ok.payload.to_bytes(), schema)
                except MessageError as exc:
                    return "bad", str(exc)
            raw = r.err.payload.to_bytes()
            try:
                return "err", codec.decode(status_pb2.ErrorReply, raw)
            except MessageError:
                return "err", raw.decode(errors="replace")
        return "timeout", None

    # the run
    def run_case(self, case: Case, report: FuzzReport) -> None:
        before = self.status()
        if before is None:
            raise FuzzError("the service's NodeStatus no longer answers")
        s0 = self.state()
        t_wall = time.time_ns()
        t0 = time.monotonic()
        gap = 1.0 / case.rate_hz if case.rate_hz > 0 else 0.0
        for i, p in enumerate(case.puts):
            if gap:
                wait = t0 + i * gap - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            self.put(p)
        t0 = time.monotonic()  # a reject's time counts from the last put
        problems = []
        ms = -1.0
        want = before.rejected + (case.rejects if case.reject else 0)
        if case.call is not None:
            kind, rep = self.call(case.call, timeout=self.step_s)
            ms = (time.monotonic() - t0) * 1e3
            code = getattr(rep, "code", "")
            if kind == "timeout":
                problems.append("no reply")
            elif kind == "err" and code == "internal":
                problems.append(f"internal error: {getattr(rep, 'message', rep)}")
            elif case.reject and kind != "err":
                problems.append(f"answered {kind}, not an error reply")
        if case.reject:
            s, last = self.fresh_status(t_wall, self.step_s, lambda m: m.rejected >= want)
            if case.call is None:
                ms = (time.monotonic() - t0) * 1e3
            if s is None:
                problems.append(f"rejected {before.rejected} -> "
                                f"{last.rejected if last else '?'}, expected >= {want}")  # fmt: skip
            elif not s.last_error:
                problems.append("no reason in last_error")
        else:
            time.sleep(0.15)  # what would arrive has arrived
            self.fresh_status(time.time_ns(), self.step_s)
        if not self.alive():
            report.crashes += 1
            report.results.append(Result(case.kind, False, ms, "the process died"
                                         + (self.proc.tail(6) if self.proc else "")))  # fmt: skip
            raise FuzzError(f"the service died on {case.kind!r}")
        s1 = self.state()
        if s1 != s0:
            report.state_changes += 1
            problems.append(f"state changed ({s0} -> {s1})")
        detail = "; ".join(problems) or (
            (f"rejected in {ms:.0f} ms" if case.call is None else f"error reply in {ms:.0f} ms")
            if case.reject else "ignored, state kept"
        )  # fmt: skip
        report.results.append(Result(case.kind, not problems, ms if case.reject else -1.0, detail))
