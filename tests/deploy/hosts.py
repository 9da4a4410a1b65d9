"""Two hosts of a graph on this machine, each a real `stereogrid run`, for the deployment tests."""

from __future__ import annotations

import json
import os
import re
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

    def __init__(
        self,
        graph: Path,
        name: str,
        run_dir: Path,
        env: dict[str, str] | None = None,
        tag: str = "",
    ):
        self.name = name
        self.run_dir = run_dir
        self._out = run_dir.parent / f"{name}{tag}.out"  # tag: a second run of the same host
        self.log = open(self._out, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [STEREOGRID, "run", str(graph), "--host", name, "--run-dir", str(run_dir)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )

    def supervised(self) -> dict[str, dict]:
        """pids.json: {service: {pid, restarts}} as the supervisor last wrote it."""
        path = self.run_dir / "pids.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):  # not written yet
            return {}

    def pids(self) -> dict[str, int]:
        return {k: v["pid"] for k, v in self.supervised().items()}

    def exit_codes(self) -> dict[str, str]:
        """The services' exit codes as the runner printed them at its stop ("stopped: a exit 0")."""
        found = re.findall(r"^stopped: (.*)$", self.output(), re.MULTILINE)
        return dict(re.findall(r"(\S+) exit ([^,\s]+)", found[-1])) if found else {}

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
        return self._out.read_text()

    def logs(self) -> str:
        parts = [self.output()[-1500:]]
        for p in sorted(self.run_dir.glob("*.log")):
            parts.append(f"--- {p.name}\n{p.read_text()[-1500:]}")
        return "\n".join(parts)


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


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
