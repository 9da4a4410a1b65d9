"""The part of a contract every swappable service shares (proto/contracts/README.md): a
liveliness token, a latched and periodic NodeStatus that counts and times its work, bad input
rejected and counted while the service keeps running, a clean stop on SIGTERM."""

from __future__ import annotations

import time
from typing import ClassVar

from stereogrid.runtime import keys
from stereogrid.v1 import status_pb2

from . import kit
from .kit import Capture, ConformError, Report


class Contract:
    service = ""
    # name -> command of the implementations the kit knows (--start NAME)
    implementations: ClassVar[dict[str, list[str]]] = {}

    def __init__(self, session, robot: str, report: Report, proc: kit.Process | None = None,
                 startup_s: float = 120.0, step_s: float = 60.0):  # fmt: skip
        self.session = session
        self.robot = robot
        self.report = report
        self.proc = proc
        self.startup_s = startup_s
        self.step_s = step_s
        self.check = report.check

    def key(self, service: str, output: str) -> str:
        return keys.topic(self.robot, service, output)

    def procedure(self, name: str) -> str:
        return keys.procedure(self.robot, self.service, name)

    def status(self) -> status_pb2.NodeStatus | None:
        return kit.latest_status(self.session, self.robot, self.service)

    # ------------------------------------------------------------ the run
    def run(self) -> Report:
        status_cap = Capture(self.session, self.key(self.service, "status"))
        try:
            self._run(status_cap)
        except ConformError as exc:
            self.check("run", False, str(exc))
        finally:
            status_cap.close()
            self.close()
        return self.report

    def _run(self, status_cap: Capture) -> None:
        t0 = time.monotonic()
        found = kit.wait_alive(self.session, self.robot, self.service, self.startup_s, self.proc)
        if not self.check(
            "liveliness",
            bool(found),
            f"token {found[0]} after {time.monotonic() - t0:.1f} s"
            if found
            else f"no token on {keys.PREFIX}/{self.robot}/{self.service}/@alive/* within "
            f"{self.startup_s:g} s",
        ):
            raise ConformError("the service never announced itself; nothing else was checked")
        self.report.figures["startup_s"] = time.monotonic() - t0
        node_id = keys.parse(found[0]).name
        s, last = kit.wait_status(
            self.session, self.robot, self.service,
            lambda m: m.state == status_pb2.NODE_STATE_RUNNING, timeout=10,
        )  # fmt: skip
        why = self._status_problem(s or last, node_id)
        self.check("status latched", s is not None and not why,
                   why or f"NodeStatus of {s.node_id}, running, from {s.header.source}")  # fmt: skip
        self.prepare()
        self.drive()
        self.latency_check()
        self.bad_input()
        self.still_running()
        n = len(status_cap)
        decoded = [kit.decode_sample(x, status_pb2.NodeStatus) for x in status_cap.since(0)]
        bad = [why for m, why in decoded if m is None]
        self.check(
            "status periodic", n >= 2 and not bad,
            f"{n} NodeStatus on {self.key(self.service, 'status')} during the run"
            + (f"; undecodable: {bad[0]}" if bad else ""),
        )  # fmt: skip

    def _status_problem(self, s, node_id: str) -> str:
        if s is None:
            return f"no latched NodeStatus answers on {self.key(self.service, 'status')}"
        if s.service != self.service:
            return f"status.service is {s.service!r}, expected {self.service!r}"
        if s.node_id != node_id:
            return f"status.node_id {s.node_id!r} differs from the liveliness token's {node_id!r}"
        if s.state != status_pb2.NODE_STATE_RUNNING:
            return f"state {status_pb2.NodeState.Name(s.state)}, expected NODE_STATE_RUNNING"
        if not s.header.source or s.header.stamp_ns <= 0:
            return "status header has no source or no stamp"
        return ""

    # ------------------------------------------------------------ hooks
    def close(self) -> None:
        """Undeclare what prepare() declared."""

    def prepare(self) -> None:
        """Latch what the service needs before its inputs (a calibration, a map)."""

    def drive(self) -> None:
        """Send the recorded inputs and check the outputs."""

    def expected_processed(self) -> int:
        return 1

    def malformed(self):
        """(what, a message of the input type whose content is wrong)."""
        raise NotImplementedError

    def bad_key(self) -> tuple[str, type]:
        """(key, message type) the bad inputs go to."""
        raise NotImplementedError

    def good_again(self) -> tuple[bool, str]:
        """After the bad inputs: one good input still gets its output."""
        raise NotImplementedError

    # ------------------------------------------------------------ shared checks
    def latency_check(self) -> None:
        want = self.expected_processed()
        s, last = kit.wait_status(
            self.session, self.robot, self.service,
            lambda m: m.processed >= want and m.latency_ms_p50 > 0, timeout=5,
        )  # fmt: skip
        m = s or last
        if m is not None:
            self.report.figures["latency_ms_p50"] = m.latency_ms_p50
        self.check(
            "latency reported",
            s is not None,
            f"processed {m.processed}, latency p50 {m.latency_ms_p50:.1f} ms, max "
            f"{m.latency_ms_max:.1f} ms"
            if s is not None
            else "status never showed "
            f"processed >= {want} with latency_ms_p50 > 0"
            + (f" (last: processed {m.processed}, p50 {m.latency_ms_p50})" if m else ""),
        )

    def bad_input(self) -> None:
        before = self.status()
        if before is None:
            self.check("rejects bad input", False, "no status to count rejections in")
            return
        key, cls = self.bad_key()
        bad = kit.bad_payloads(cls, self.malformed())
        for _, payload, schema in bad:
            kit.put_raw(self.session, key, payload, schema)
            time.sleep(0.05)
        want = before.rejected + len(bad)
        s, last = kit.wait_status(
            self.session, self.robot, self.service, lambda m: m.rejected >= want, timeout=10
        )
        what = ", ".join(w for w, _, _ in bad)
        self.check(
            "rejects bad input",
            s is not None and bool(s.last_error),
            f"{len(bad)} bad inputs ({what}) counted: rejected {before.rejected} -> {s.rejected}; "
            f"last error: {s.last_error[:90]!r}"
            if s is not None
            else f"sent {len(bad)} bad inputs ({what}) on {key}; status.rejected went "
            f"{before.rejected} -> {last.rejected if last else '?'} (expected >= {want})",
        )

    def still_running(self) -> None:
        found = kit.alive(self.session, self.robot, self.service)
        exited = self.proc is not None and self.proc.exited()
        ok, detail = (False, "") if exited or not found else self.good_again()
        if exited:
            detail = f"the process exited with code {self.proc.returncode}{self.proc.tail(4)}"
        elif not found:
            detail = "its liveliness token is gone"
        self.check("keeps running", ok, detail)
