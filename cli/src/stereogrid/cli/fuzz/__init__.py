"""`stereogrid fuzz SERVICE`: hostile inputs for a running service, case by case.

    from stereogrid.cli import fuzz
    report = fuzz.run("grid", cases=100, seed=1)   # starts our grid on a loopback bus
    print(report.table()); report.summary()        # {"service", "cases", "kinds", "crashes", ...}

The campaign starts the service as a subprocess (as `stereogrid conform --start` does: SG_CONNECT,
SG_ROBOT, a free loopback port, multicast scouting off; SG_STATUS_PERIOD_S short, so that each
case's count is read at once), brings it into a state worth keeping with the conform kit's
inputs, then throws its cases at it: empty, truncated and random payloads, other message types,
fields at their extremes, shapes that disagree with their data, dtypes a field never carries,
robots it does not serve, timestamps running backwards, duplicates, a 10x flood. After each case
the process must be alive, its NodeStatus must count the rejection (with a reason), and its state
(the grid's evidence, the localizer's track, the planner's map, the stereo node's calibration)
must be what it was before.
"""

from __future__ import annotations

import os
import random
import time

from stereogrid.cli.conform.kit import Process, wait_alive
from stereogrid.runtime import bus
from stereogrid.v1 import status_pb2

from .campaign import Case, FuzzError, FuzzReport, Result

__all__ = ["SERVICES", "Case", "FuzzError", "FuzzReport", "run"]

SERVICES = ("stereo", "grid", "localize", "planner")
STATUS_PERIOD_S = 0.05


def cases_for(campaign, n: int, seed: int) -> list[Case]:
    """n cases: every kind once (in a seeded order), then seeded picks again, varied by rng."""
    rng = random.Random(seed)
    kinds = campaign.kinds()
    names = [k for k, _ in kinds]
    order = list(range(len(kinds)))
    rng.shuffle(order)
    # the kinds that found a defect go first, so that a short campaign keeps them checked
    first = [names.index(k) for k in campaign.regressions if k in names]
    order = first + [i for i in order if i not in first]
    picks = order[:n] + [rng.randrange(len(kinds)) for _ in range(max(0, n - len(kinds)))]
    return [kinds[i][1](random.Random(rng.getrandbits(64))) for i in picks]


def run(service: str, *, cases: int = 100, seed: int = 0, robot: str = "fuzz",
        startup_s: float = 180.0, step_s: float = 10.0, cwd: str | None = None,
        command: list[str] | None = None) -> FuzzReport:  # fmt: skip
    from .services import CAMPAIGNS

    if service not in CAMPAIGNS:
        raise ValueError(f"no campaign for {service!r}: expected one of {', '.join(SERVICES)}")
    if cases < 1:
        raise ValueError(f"--cases {cases}: at least 1")
    cls = CAMPAIGNS[service]
    report = FuzzReport(service, seed)
    port = bus.free_port()
    session = bus.open_session(bus.loopback(port, listen=True))
    saved = os.environ.get("SG_STATUS_PERIOD_S")
    os.environ["SG_STATUS_PERIOD_S"] = str(STATUS_PERIOD_S)  # handed down to the service
    try:
        proc = Process(
            command or cls.command, connect=f"tcp/127.0.0.1:{port}", robot=robot, cwd=cwd
        )
    finally:
        if saved is None:
            os.environ.pop("SG_STATUS_PERIOD_S")
        else:
            os.environ["SG_STATUS_PERIOD_S"] = saved
    campaign = cls(session, robot, proc, step_s=step_s)
    try:
        t0 = time.monotonic()
        if not wait_alive(session, robot, service, startup_s, proc):
            raise FuzzError(f"{service} never announced itself within {startup_s:g} s{proc.tail()}")
        deadline = time.monotonic() + 30
        while True:
            s = campaign.status()
            if s is not None and s.state == status_pb2.NODE_STATE_RUNNING:
                break
            if time.monotonic() > deadline:
                raise FuzzError("no running NodeStatus within 30 s")
            time.sleep(0.05)
        campaign.prepare()
        report.notes.append(f"service up and prepared in {time.monotonic() - t0:.1f} s")
        t1 = time.monotonic()
        for case in cases_for(campaign, cases, seed):
            campaign.run_case(case, report)
        report.notes.append(f"{len(report.results)} cases in {time.monotonic() - t1:.1f} s")
        ok, detail = campaign.after()
        if not ok:
            report.results.append(Result("after the campaign: good input", False, -1.0, detail))
        else:
            report.notes.append(detail)
    except FuzzError as exc:
        if proc.exited():
            report.crashes = max(report.crashes, 1)
        report.results.append(Result("campaign", False, -1.0, str(exc)))
    finally:
        campaign.close()
        code, _ = proc.stop(grace=10)
        if code not in (0, None):
            report.notes.append(f"exit code {code} on SIGTERM")
        session.close()
    return report
