"""Each host's zenoh router, from its graph: endpoints, the link's TLS, access control, lease and
retry, and what crosses the link at which rate; and the registry that lets `stereogrid status` find
the routers running on this machine.

A host's router listens on its `router` endpoint (loopback, where its own services connect) and
on its `listen` endpoints (the link), and dials the link endpoints of the hosts under `connect`,
retrying for ever from `link.retry_init_ms` to `link.retry_max_ms`, so a cut link comes back by
itself. Over a TLS link, camera frames are downsampled to `link.frames_hz` (the camera publishes
them at a low priority, so they never hold evidence back); a plain-tcp link cannot be told from the
local connections, so its frames cross at the camera's rate.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from stereogrid.runtime import keys
from stereogrid.runtime.bus import BusConfig
from stereogrid.runtime.graph import Graph, GraphError

# the outputs that exist to be looked at, not acted on: downsampled on the link
REVIEW_OUTPUTS = ("frames",)


def link_endpoints(graph: Graph, host: str) -> list[str]:
    """The link endpoints host's router dials."""
    return [e for other in graph.hosts[host].connect for e in graph.hosts[other].listen]


def router_config(graph: Graph, host: str) -> BusConfig:
    """The zenoh session config of host's router."""
    if not graph.hosts:
        if not graph.router:
            raise GraphError(f"graph {graph.name!r} names no router endpoint")
        return BusConfig(
            config_file=graph.zenoh_config or None,
            mode="router",
            listen=[graph.router],
            connect=[],
            multicast_scouting=False,
        )
    if host not in graph.hosts:
        raise GraphError(
            f"graph {graph.name!r} has no host {host!r} (it has {', '.join(graph.hosts)})"
        )
    h, link = graph.hosts[host], graph.link
    extra: dict[str, object] = {
        "transport/link/tx/lease": link.lease_ms,
        "connect/retry": {
            "period_init_ms": link.retry_init_ms,
            "period_max_ms": link.retry_max_ms,
            "period_increase_factor": 2,
        },
        "listen/retry": {
            "period_init_ms": link.retry_init_ms,
            "period_max_ms": link.retry_max_ms,
            "period_increase_factor": 2,
        },
        "connect/timeout_ms": -1,  # a router dials the other host until it answers
        "connect/exit_on_failure": False,
        "listen/exit_on_failure": True,  # a port in use is a mistake to report, not to wait out
        "timestamping/enabled": True,
        # peers never learn each other's addresses through the routers: a service on one host
        # must not dial one on another past the link
        "scouting/gossip/enabled": False,
        # no shared memory between routers: two hosts on one machine (the demo, the tests) would
        # hand each other references instead of bytes, so the link would carry nothing to cut
        # or measure
        "transport/shared_memory/enabled": False,
        # the routers compress what they send each other (zenoh's LZ4 on each batch; a link is
        # compressed only where both ends ask, so a host's own services are not)
        "transport/unicast/compression/enabled": True,
    }
    rules = [
        {"key_expr": keys.topic(graph.robot, s.id, out), "freq": link.frames_hz}
        for s in graph.services
        for out in s.outputs
        if out in REVIEW_OUTPUTS
    ]
    if link.certs and rules and link.frames_hz > 0:
        extra["downsampling"] = [
            {"messages": ["put"], "flows": ["egress"], "link_protocols": ["tls"], "rules": rules}
        ]
    if link.certs:
        from stereogrid.runtime import security

        certs = security.load_certs(link.certs, host)
        extra.update(security.tls_settings(certs))
        if link.access_control:
            extra.update(_access_control(graph, host))
    return BusConfig(
        mode="router",
        listen=[h.router, *h.listen],
        connect=link_endpoints(graph, host),
        multicast_scouting=False,
        extra=extra,
    )


def _access_control(graph: Graph, host: str) -> dict[str, object]:
    from stereogrid.runtime import security

    others = [o for o in graph.hosts if o != host]
    if len(others) != 1:
        raise GraphError("access control is written for a graph of two hosts (a robot and a base)")
    peer = others[0]
    camera_side = any(s.id == "camera" for s in graph.for_host(host))
    robot = graph.robot

    def runner_keys(name: str) -> list[str]:
        # each host's runner speaks as the service "host": its status and its liveliness token
        return [keys.topic(robot, "host", "status"), keys.liveliness(robot, "host", name)]

    return security.acl_settings(
        robot=robot,
        peer_cn=peer,
        local_services=[s.id for s in graph.for_host(host)],
        peer_services=[s.id for s in graph.for_host(peer)],
        role="robot" if camera_side else "base",
        local_keys=runner_keys(host),
        peer_keys=runner_keys(peer),
    )


# ---------------------------------------------------------------- the registry


@dataclass
class RunningRouter:
    """A router a `stereogrid run` opened on this machine."""

    graph: str
    host: str
    endpoint: str  # where its services (and `stereogrid status`) connect
    pid: int
    started: float

    @property
    def alive(self) -> bool:
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def registry_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    suffix = "" if os.environ.get("XDG_RUNTIME_DIR") else f"-{os.getuid()}"
    return Path(base) / f"stereogrid{suffix}" / "routers"


def register(graph: Graph, host: str, endpoint: str) -> Path:
    """Note a running router, so `stereogrid status` without flags finds it."""
    folder = registry_dir()
    folder.mkdir(parents=True, exist_ok=True)
    entry = RunningRouter(graph.name, host, endpoint, os.getpid(), time.time())
    path = folder / f"{graph.name}.{host}.{os.getpid()}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(asdict(entry)))
    tmp.replace(path)
    return path


def running() -> list[RunningRouter]:
    """The routers whose runner is still alive (stale entries are removed)."""
    found = []
    folder = registry_dir()
    for path in sorted(folder.glob("*.json")) if folder.exists() else []:
        try:
            entry = RunningRouter(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError):
            continue
        if entry.alive:
            found.append(entry)
        else:
            path.unlink(missing_ok=True)
    return found
