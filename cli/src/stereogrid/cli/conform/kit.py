"""What every contract's kit shares: the report, raw capture of what a service publishes, status
and liveliness probes, bad payloads, and the process an implementation runs in.

The kit is a black box's peer: it speaks only the bus (keys, encodings, protobuf), never a node's
Python objects, so a service in any language can be checked by it.
"""

from __future__ import annotations

import collections
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.runtime import bus, keys
from stereogrid.v1 import status_pb2

# ---------------------------------------------------------------- the report


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class Report:
    service: str
    robot: str
    implementation: str
    checks: list[Check] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)

    def check(self, name: str, passed: bool, detail: str) -> bool:
        self.checks.append(Check(name, bool(passed), detail))
        return bool(passed)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[str]:
        return [f"{c.name}: {c.detail}" for c in self.checks if not c.passed]

    def table(self) -> str:
        width = max([len(c.name) for c in self.checks] + [5])
        lines = [
            f"conform {self.service} ({self.implementation}, robot {self.robot})",
            f"{'check':{width}}  result  detail",
        ]
        for c in self.checks:
            lines.append(f"{c.name:{width}}  {'pass' if c.passed else 'FAIL':6}  {c.detail}")
        verdict = "PASSED" if self.passed else "FAILED"
        n_fail = sum(not c.passed for c in self.checks)
        lines.append(f"{verdict}: {len(self.checks) - n_fail} of {len(self.checks)} checks pass")
        return "\n".join(lines)

    def summary(self) -> dict:
        return {"passed": self.passed, "checks": len(self.checks), "failed": self.failed}


class ConformError(RuntimeError):
    """The run cannot go on (the service never came up, or died): the report says why."""


# ---------------------------------------------------------------- capture


@dataclass
class Sample:
    key: str
    mime: str
    schema: str | None
    payload: bytes
    t: float  # time.monotonic() at arrival


class Capture:
    """Every sample on a key expression, undecoded, with its encoding and arrival time."""

    def __init__(self, session: zenoh.Session, key_expr: str):
        self.key_expr = key_expr
        self._cond = threading.Condition()
        self.samples: list[Sample] = []
        self._sub = session.declare_subscriber(key_expr, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        mime, schema = bus.split_encoding(s.encoding)
        item = Sample(str(s.key_expr), mime, schema, s.payload.to_bytes(), time.monotonic())
        with self._cond:
            self.samples.append(item)
            self._cond.notify_all()

    def wait(self, predicate, timeout: float) -> bool:
        """Wait until predicate(samples) is true; False at the timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self.samples):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.1))
            return True

    def first_with_stamp(self, message_cls, stamp: int, start: int, timeout: float):
        """The first message_cls from sample `start` on whose header carries `stamp`, waiting up
        to timeout; None if none came."""
        found = {}

        def has(samples):
            for s in samples[start:]:
                m, _ = decode_sample(s, message_cls)
                if m is not None and m.header.stamp_ns == stamp:
                    found["m"] = m
                    return True
            return False

        return found.get("m") if self.wait(has, timeout) else None

    def since(self, n: int) -> list[Sample]:
        with self._cond:
            return list(self.samples[n:])

    def __len__(self) -> int:
        with self._cond:
            return len(self.samples)

    def close(self) -> None:
        self._sub.undeclare()


def decode_sample(sample: Sample, message_cls):
    """(message, None) or (None, why): the encoding must be protobuf with this schema."""
    expected = codec.schema_name(message_cls)
    if sample.mime != bus.PROTOBUF:
        return None, f"encoding {sample.mime or '(none)'!r}, expected {bus.PROTOBUF}"
    if sample.schema != expected:
        return None, f"schema {sample.schema or '(none)'!r}, expected {expected!r}"
    try:
        return codec.decode(message_cls, sample.payload, sample.schema), None
    except MessageError as exc:
        return None, str(exc)


# ---------------------------------------------------------------- probes


def alive(session: zenoh.Session, robot: str, service: str, timeout: float = 1.0) -> list[str]:
    return bus.alive_keys(session, f"{keys.PREFIX}/{robot}/{service}/@alive/*", timeout=timeout)


def wait_alive(session, robot: str, service: str, timeout: float, proc=None) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        found = alive(session, robot, service, timeout=0.5)
        if found:
            return found
        if proc is not None and proc.exited():
            raise ConformError(f"the implementation exited with code {proc.returncode} before "
                               f"announcing itself{proc.tail()}")  # fmt: skip
        if time.monotonic() > deadline:
            return []
        time.sleep(0.1)


def latest_status(session, robot: str, service: str) -> status_pb2.NodeStatus | None:
    """The latched NodeStatus of the service (the newest by header stamp when several answer)."""
    found = bus.fetch_all(
        session, keys.topic(robot, service, "status"), status_pb2.NodeStatus, timeout=1.0
    )
    if not found:
        return None
    return max((m for _, m in found), key=lambda m: m.header.stamp_ns)


def wait_status(session, robot, service, predicate, timeout: float):
    """The first latched status that satisfies predicate, or (None, the last one seen)."""
    deadline = time.monotonic() + timeout
    last = None
    while True:
        s = latest_status(session, robot, service)
        if s is not None:
            last = s
            if predicate(s):
                return s, s
        if time.monotonic() > deadline:
            return None, last
        time.sleep(0.2)


def put_raw(session, key: str, payload: bytes, schema: str) -> None:
    session.put(
        key,
        payload,
        encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema),
        timestamp=session.new_timestamp(),
    )


GARBAGE = b"\xff\xff\xff\xff not a protobuf message \x00\x01"


def bad_payloads(message_cls, malformed) -> list[tuple[str, bytes, str]]:
    """(what, payload, schema): bytes that do not decode, a message under the wrong schema, and
    `malformed`, a message of the right type whose content is wrong."""
    right = codec.schema_name(message_cls)
    wrong = status_pb2.NodeStatus(service="not_this", node_id="conform")
    return [
        ("bytes that do not decode", GARBAGE, right),
        ("a NodeStatus under another schema", codec.encode(wrong), codec.schema_name(wrong)),
        (malformed[0], codec.encode(malformed[1]), right),
    ]


def call_raw(session, key: str, request, reply_cls, timeout: float = 10.0):
    """('ok', reply) | ('err', ErrorReply or text) | ('timeout', None) | ('bad', why)."""
    replies = session.get(
        key,
        payload=codec.encode(request),
        encoding=bus.encoding_for(type(request)),
        timeout=timeout,
    )
    for r in replies:
        if r.ok is not None:
            mime, schema = bus.split_encoding(r.ok.encoding)
            s = Sample(str(r.ok.key_expr), mime, schema, r.ok.payload.to_bytes(), time.monotonic())
            msg, why = decode_sample(s, reply_cls)
            return ("ok", msg) if msg is not None else ("bad", why)
        raw = r.err.payload.to_bytes()
        mime, schema = bus.split_encoding(r.err.encoding)
        try:
            return "err", codec.decode(status_pb2.ErrorReply, raw, schema)
        except MessageError:
            return "err", raw.decode(errors="replace")
    return "timeout", None


# ---------------------------------------------------------------- the implementation's process


class Process:
    """An implementation started by the kit: told where the bus is through SG_CONNECT (one or
    more endpoints, comma-separated) and SG_ROBOT, its output kept in a log file."""

    def __init__(self, command: list[str], *, connect: str, robot: str, cwd: str | None = None):
        self.command = command
        self.log = Path(tempfile.mkstemp(prefix="conform_", suffix=".log")[1])
        env = dict(os.environ, SG_CONNECT=connect, SG_ROBOT=robot, PYTHONUNBUFFERED="1")
        env.pop("SG_SUPERVISOR_PID", None)
        self._out = self.log.open("wb")
        self.popen = subprocess.Popen(
            command, env=env, cwd=cwd, stdout=self._out, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        self.returncode: int | None = None

    def exited(self) -> bool:
        self.returncode = self.popen.poll()
        return self.returncode is not None

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            return ""
        return ("; its last output:\n    " + "\n    ".join(text)) if text else ""

    def stop(self, grace: float = 10.0) -> tuple[int | None, float]:
        """SIGTERM, then SIGKILL after grace seconds: (exit code, seconds it took)."""
        t0 = time.monotonic()
        if not self.exited():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.returncode = self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.returncode = self.popen.wait(5)
                self.returncode = None  # it had to be killed
        self._out.close()
        return self.returncode, time.monotonic() - t0


def command_for(impl: str, known: dict[str, list[str]]) -> list[str]:
    """A known implementation's command, else `impl` as a command line."""
    if impl in known:
        return list(known[impl])
    words = shlex.split(impl)
    if not words:
        raise ValueError("--start: an empty command")
    if words[0].endswith(".py"):
        words = [sys.executable, *words]
    elif len(words) == 1 and shutil.which(words[0]) is None:
        raise ValueError(
            f"--start {impl!r}: neither an implementation the kit knows ({', '.join(known)}) "
            "nor a program on PATH"
        )
    return words


class Recent:
    """The last few texts of something (for error details)."""

    def __init__(self, n: int = 3):
        self._d: collections.deque[str] = collections.deque(maxlen=n)

    def add(self, text: str) -> None:
        self._d.append(text)

    def __str__(self) -> str:
        return "; ".join(self._d)
