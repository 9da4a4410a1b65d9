"""One host of a graph, as `stereogrid run GRAPH --host NAME` runs it: its zenoh router, its
services under a Supervisor, and a status of its own.

The host publishes a NodeStatus as service `host` (node id = the host's name) every second, latched
like every node's, with its link's state and what crossed it into this host:

    link_up            1 while a router of another host is connected, else 0
    link_changes       times the link went up or down since the start
    link_down_s        seconds the link has been down in all (0 on a single-host graph)
    crossing_bytes     payload bytes of other hosts' outputs that this host's services take
    crossing_messages  ... and their count
    crossing_bytes_per_s   over the last status period
    services, restarts its services and their restarts by the supervisor
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from stereogrid.messages import codec
from stereogrid.runtime import bus, keys, routers
from stereogrid.runtime.graph import Graph, Supervisor, crossings
from stereogrid.v1 import status_pb2

log = logging.getLogger("stereogrid.host")

SERVICE = "host"


class HostRunner:
    def __init__(
        self,
        graph: Graph,
        host: str,
        *,
        run_dir: str | Path = "out/run",
        open_router: bool = True,
        recording_id: str | None = None,
        status_period_s: float = 1.0,
    ):
        self.graph = graph
        self.host = host
        self.open_router = open_router
        self.status_period_s = status_period_s
        self.supervisor = Supervisor(graph, host=host, run_dir=run_dir, recording_id=recording_id)
        self.router: zenoh.Session | None = None
        self._registry: Path | None = None
        self._status: bus.Latched | None = None
        self._token = None
        self._subs: list[bus.RawSubscriber] = []
        self._lock = threading.Lock()
        self.crossing_bytes = 0
        self.crossing_messages = 0
        self._bytes_at_last_status = 0
        self.link_up = False
        self.link_changes = 0
        self.link_down_s = 0.0
        self._link_checked = time.monotonic()
        self._seq = 0
        self._started = time.monotonic()
        self._next_status = 0.0

    @property
    def linked(self) -> bool:
        return len(self.graph.hosts) > 1

    def start(self) -> None:
        if self.open_router:
            config = routers.router_config(self.graph, self.host)
            self.router = bus.open_session(config)
            endpoint = self.graph.router_for(self.host)
            self._registry = routers.register(self.graph, self.host, endpoint)
            log.info("router of %s listening on %s", self.host, ", ".join(config.listen or []))
            session = self.router
        else:
            session = bus.open_session(
                bus.BusConfig(mode="client", connect=[self.graph.router_for(self.host)], listen=[])
            )
            self.router = session
        robot = self.graph.robot
        self._status = bus.Latched(
            session, keys.topic(robot, SERVICE, "status"), status_pb2.NodeStatus
        )
        self._token = session.liveliness().declare_token(keys.liveliness(robot, SERVICE, self.host))
        for c in crossings(self.graph):
            if c.target_host == self.host:
                self._subs.append(bus.RawSubscriber(session, c.key(robot), self._count))
        self.supervisor.start()

    def _count(self, sample) -> None:
        with self._lock:
            self.crossing_bytes += len(sample.payload)
            self.crossing_messages += 1

    def _check_link(self) -> None:
        now = time.monotonic()
        up = bool(list(self.router.info.routers_zid())) if self.linked else False
        if self.linked and not up:
            self.link_down_s += now - self._link_checked
        if up != self.link_up:
            self.link_changes += 1
            log.warning("%s: link %s", self.host, "up" if up else "down")
        self.link_up = up
        self._link_checked = now

    def status_message(self) -> status_pb2.NodeStatus:
        msg = status_pb2.NodeStatus(
            service=SERVICE,
            node_id=self.host,
            host=self.host,
            state=status_pb2.NODE_STATE_RUNNING,
            uptime_s=time.monotonic() - self._started,
        )
        msg.header.CopyFrom(codec.header(time.time_ns(), self._seq, "", f"{SERVICE}/{self.host}"))
        self._seq += 1
        with self._lock:
            sent, count = self.crossing_bytes, self.crossing_messages
        rate = (sent - self._bytes_at_last_status) / self.status_period_s
        self._bytes_at_last_status = sent
        children = self.supervisor.children
        msg.metrics.update(
            link_up=float(self.link_up),
            link_changes=float(self.link_changes),
            link_down_s=self.link_down_s,
            crossing_bytes=float(sent),
            crossing_messages=float(count),
            crossing_bytes_per_s=rate,
            services=float(len(children)),
            restarts=float(sum(c.restarts for c in children)),
        )
        msg.processed = count
        return msg

    def poll(self) -> None:
        self.supervisor.poll()
        now = time.monotonic()
        if now >= self._next_status:
            self._check_link()
            self._status.put(self.status_message())
            self._next_status = now + self.status_period_s

    def run(self, stop, duration_s: float = 0.0) -> dict[str, int | None]:
        """Supervise until stop (a signals.SignalStop or a threading.Event) is set or duration_s
        runs out; the children's exit codes."""
        deadline = time.monotonic() + duration_s if duration_s else None
        try:
            while not stop.wait(0.1):
                self.poll()
                if deadline and time.monotonic() > deadline:
                    break
        finally:
            codes = self.stop()
        return codes

    def stop(self) -> dict[str, int | None]:
        codes = self.supervisor.stop()
        for sub in self._subs:
            sub.close()
        if self._token is not None:
            self._token.undeclare()
        if self._status is not None:
            self._status.close()
        if self.router is not None:
            self.router.close()
        if self._registry is not None:
            self._registry.unlink(missing_ok=True)
        return codes
