"""Shared fixtures: a real zenoh bus on loopback (random free port, multicast scouting off)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from stereogrid.runtime import bus

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
os.environ.setdefault("RERUN_ANALYTICS", "0")


def require_pyoctomap() -> None:
    """The SGBM + OctoMap baseline needs OctoMap; without it a test fails and says how to get it."""
    try:
        import pyoctomap  # noqa: F401
    except ImportError:
        pytest.fail(
            "pyoctomap is missing: `make setup` installs it with the workspace's bench group"
        )


@pytest.fixture
def bus_port() -> int:
    return bus.free_port()


@pytest.fixture
def session_pair(bus_port):
    """Two sessions: `a` listens on the port, `b` connects to it."""
    a = bus.open_session(bus.loopback(bus_port, listen=True))
    b = bus.open_session(bus.loopback(bus_port, listen=False))
    wait_connected(b)
    yield a, b
    b.close()
    a.close()


def wait_connected(session, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not list(session.info.peers_zid()):
        if time.monotonic() > deadline:
            raise TimeoutError("zenoh sessions did not connect on loopback")
        time.sleep(0.01)
    time.sleep(0.05)


def wait_until(predicate, timeout: float = 5.0, interval: float = 0.01):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met in time")
        time.sleep(interval)
