"""`stereogrid conform SERVICE`: a black-box kit that drives a process claiming a service's
contract (proto/contracts/SERVICE.md) from the synthetic office and checks what it publishes.

    from stereogrid.cli import conform
    report = conform.run("stereo", session, robot="robot1")          # a service already running
    report = conform.run("stereo", start="sgbm")                     # started by the kit first
    print(report.table()); report.summary()  # {"passed": bool, "checks": n, "failed": [...]}

Started by the kit, an implementation is told where the bus is with SG_CONNECT (endpoints,
comma-separated) and its robot name with SG_ROBOT; it must stop cleanly on SIGTERM.
"""

from __future__ import annotations

import time

from stereogrid.runtime import bus

from .kit import Check, ConformError, Process, Report

__all__ = ["CONTRACTS", "Check", "ConformError", "Report", "contract", "run"]


def _contracts() -> dict:
    from .grid import GridContract
    from .localize import LocalizeContract
    from .planner import PlannerContract
    from .stereo import StereoContract

    return {c.service: c for c in (StereoContract, GridContract, LocalizeContract, PlannerContract)}


CONTRACTS = ("stereo", "grid", "localize", "planner")


def contract(service: str):
    found = _contracts()
    if service not in found:
        raise ValueError(f"no contract for {service!r}: expected one of {', '.join(CONTRACTS)}")
    return found[service]


def run(service: str, session=None, *, robot: str = "robot1", start: str | None = None,
        bus_config: bus.BusConfig | None = None, startup_s: float = 120.0, step_s: float = 60.0,
        cwd: str | None = None) -> Report:  # fmt: skip
    """Check the service on `robot` against its contract. start: an implementation to start
    first (a name the contract knows, e.g. "ours", "sgbm", or a command line); it joins the
    kit's own session, which then listens on a free loopback port (multicast scouting off).
    Otherwise the kit uses `session`, or opens one from bus_config."""
    cls = contract(service)
    impl = start or "(running)"
    report = Report(service, robot, impl)
    own = None
    proc = None
    if session is None:
        if start is not None:
            port = bus.free_port()
            bus_config = bus.loopback(port, listen=True)
        own = session = bus.open_session(bus_config or bus.BusConfig())
    try:
        if start is not None:
            from . import kit

            endpoint = next(
                (e for e in (bus_config.listen or []) if not e.endswith(":0")), None
            ) if bus_config else None  # fmt: skip
            if endpoint is None:
                raise ValueError("--start needs the kit's own session (it listens for the service)")
            command = kit.command_for(start, cls.implementations)
            report.implementation = (
                f"{start}: {' '.join(command)}" if start in cls.implementations else start
            )
            proc = Process(command, connect=endpoint, robot=robot, cwd=cwd)
        t0 = time.monotonic()
        cls(session, robot, report, proc, startup_s=startup_s, step_s=step_s).run()
        report.figures["run_s"] = time.monotonic() - t0
        if proc is not None:
            code, took = proc.stop()
            report.check(
                "stops on SIGTERM", code == 0,
                f"exit code 0 after {took:.1f} s" if code == 0 else
                ("it had to be killed" if code is None else f"exit code {code}") + proc.tail(6),
            )  # fmt: skip
    finally:
        if proc is not None and not proc.exited():
            proc.stop(grace=2)
        if own is not None:
            own.close()
    return report
