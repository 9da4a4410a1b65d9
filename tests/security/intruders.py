"""A secured robot + base deployment on loopback, and the intruders that test it.

Two routers, as on the real hosts: `base` listens on `tls/127.0.0.1:P` (mutual TLS, access control
for role "base") and on tcp loopback for its own services; `robot` listens on tcp loopback for its
services and connects to the base over TLS with the robot's certificate. One peer session stands in
for each host's services.

The service sessions do not listen: on the real hosts they listen on 127.0.0.1, which no other host
can reach. Here every process shares one loopback, so an intruder told their locators by a router's
gossip (zenoh gossips them, and access control does not filter gossip) could connect to them
directly; measured: with listening services a peer intruder with an unlisted name got every write
through. Not listening models the real hosts' isolation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from stereogrid.runtime import keys, security
from stereogrid.runtime.bus import BusConfig, free_port, open_session
from stereogrid.runtime.intrusion import IntruderReport, probe_intruder

ROBOT = "robot1"  # the robot's name in the key space
ROBOT_HOST, BASE_HOST = "robot", "base"  # the hosts, and their certificates' common names
ROBOT_SERVICES = ["camera", "calibrate", "stereo"]
BASE_SERVICES = ["grid", "localize", "planner", "recorder"]
EVIDENCE = keys.topic(ROBOT, "stereo", "evidence")
FRAMES = keys.topic(ROBOT, "camera", "frames")
BASE_PROCEDURE = keys.procedure(ROBOT, "planner", "check_path")
ALIVE = keys.liveliness_all()
NO_GOSSIP = {"scouting/gossip/enabled": False}


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout:g} s")
        time.sleep(0.02)
    return value


@dataclass
class Deployment:
    certs_dir: Path
    link: str  # the base's TLS endpoint, where intruders knock
    base_router: zenoh.Session
    robot_router: zenoh.Session
    base: zenoh.Session  # the base host's services
    robot: zenoh.Session  # the robot host's services
    base_local: str  # the base router's tcp loopback endpoint, for its own services
    robot_local: str
    usrpwd: dict[str, tuple[str, str]] = field(default_factory=dict)

    def close(self) -> None:
        for session in (self.robot, self.base, self.robot_router, self.base_router):
            session.close()


def start_deployment(certs_dir: Path, *, dictionary: Path | None = None) -> Deployment:
    """Start both routers and a service session on each; with `dictionary`, user/password
    authentication too (every session connecting to a router then needs credentials)."""
    link_port, base_port, robot_port = free_port(), free_port(), free_port()
    link = f"tls/127.0.0.1:{link_port}"
    credentials = {
        "robot": ("robot", "robot-secret"),
        "base_services": ("base_services", "base-secret"),
        "robot_services": ("robot_services", "robot-services-secret"),
    }

    def router(host, role, peer, local, remote, listen, connect, login=None):
        extra = security.tls_settings(security.load_certs(certs_dir, host))
        extra |= security.acl_settings(
            robot=ROBOT, peer_cn=peer, local_services=local, peer_services=remote, role=role
        )
        if dictionary is not None:
            extra |= security.usrpwd_settings(*credentials[login], dictionary_file=dictionary)
        return open_session(BusConfig(mode="router", listen=listen, connect=connect, extra=extra))

    def services(port, login):
        extra = dict(NO_GOSSIP)
        if dictionary is not None:
            extra |= security.usrpwd_settings(*credentials[login])
        return open_session(
            BusConfig(mode="peer", listen=[], connect=[f"tcp/127.0.0.1:{port}"], extra=extra)
        )

    base_router = router(
        BASE_HOST, "base", ROBOT_HOST, BASE_SERVICES, ROBOT_SERVICES,
        [link, f"tcp/127.0.0.1:{base_port}"], [], "base_services",
    )  # fmt: skip
    robot_router = router(
        ROBOT_HOST, "robot", BASE_HOST, ROBOT_SERVICES, BASE_SERVICES,
        [f"tcp/127.0.0.1:{robot_port}"], [link], "robot",
    )  # fmt: skip
    deployment = Deployment(
        certs_dir,
        link,
        base_router,
        robot_router,
        services(base_port, "base_services"),
        services(robot_port, "robot_services"),
        f"tcp/127.0.0.1:{base_port}",
        f"tcp/127.0.0.1:{robot_port}",
        credentials if dictionary is not None else {},
    )
    wait_for(
        lambda: list(robot_router.info.routers_zid()), 10, "the robot's router reached the base's"
    )
    return deployment


def write_dictionary(path: Path) -> Path:
    path.write_text(
        "robot:robot-secret\nbase_services:base-secret\nrobot_services:robot-services-secret\n"
    )
    return path


def intruder_report(deployment: Deployment, name: str, intruder: BusConfig) -> IntruderReport:
    """What `intruder` gets through the base's link endpoint: it tries to publish evidence that the
    base's services subscribe to, to read the camera's frames published on the robot, to call a
    base procedure and to list the live services. The robot's services write evidence and the
    base's read frames in the same window, as controls."""
    return probe_intruder(
        name,
        intruder,
        write_key=EVIDENCE,
        write_observer=deployment.base,
        write_control=deployment.robot,
        read_key=FRAMES,
        read_source=deployment.robot,
        read_control=deployment.base,
        query_key=BASE_PROCEDURE,
        alive_key_expr=ALIVE,
    )
