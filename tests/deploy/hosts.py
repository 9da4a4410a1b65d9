"""Two hosts of a graph on this machine, each a real `stereogrid run`, for the deployment tests."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from stereogrid.runtime import bus, keys
from stereogrid.runtime.config import read_json5
from stereogrid.v1 import status_pb2
from tests.conftest import REPO

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def local_services() -> dict[str, dict]:
    """deploy/local.json5's services by id (the settings every graph here starts from)."""
    return {s["id"]: s for s in read_json5(REPO / "deploy" / "local.json5")["services"]}


def write(path: Path, graph: dict) -> Path:
    path.write_text(json.dumps(graph, indent=1))
    return path


class Host:
    """`stereogrid run GRAPH --host NAME` as a child process."""

    def __init__(self, graph: Path, name: str, run_dir: Path):
        self.name = name
        self.run_dir = run_dir
        self.log = open(run_dir.parent / f"{name}.out", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [STEREOGRID, "run", str(graph), "--host", name, "--run-dir", str(run_dir)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )

    def pids(self) -> dict[str, int]:
        path = self.run_dir / "pids.json"
        if not path.exists():
            return {}
        return {k: v["pid"] for k, v in json.loads(path.read_text()).items()}

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode

    def output(self) -> str:
        return (self.run_dir.parent / f"{self.name}.out").read_text()

    def logs(self) -> str:
        parts = [self.output()[-1500:]]
        for p in sorted(self.run_dir.glob("*.log")):
            parts.append(f"--- {p.name}\n{p.read_text()[-1500:]}")
        return "\n".join(parts)


def client(endpoint: str, timeout: float = 20.0):
    """A client session on a host's router, once that router is up."""
    config = bus.BusConfig(mode="client", connect=[endpoint], listen=[], multicast_scouting=False)
    deadline = time.monotonic() + timeout
    while True:
        try:
            return bus.open_session(config)
        except Exception:  # zenoh.ZError: nobody listens there yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def status(session, robot: str, service: str, node: str | None = None):
    """The latest NodeStatus of a service (of one node of it), or None."""
    found = bus.fetch_all(
        session, keys.topic(robot, service, "status"), status_pb2.NodeStatus, timeout=0.5
    )
    for _, s in found:
        if node is None or s.node_id == node:
            return s
    return None
