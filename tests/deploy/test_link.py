"""A robot and a base, each a real `stereogrid run` with its own router, linked over mutual TLS with
access control (the shipped link's settings) through a relay the test controls: the link is cut mid-run and restored; nothing restarts, the robot's host reports the
link down meanwhile, and the evidence sensed during the cut still reaches the base's grid, whose
map then classifies the cells as a grid beside the stereo node (never cut) does."""

from __future__ import annotations

import time

from stereogrid.cli.demo import _grid_from_snapshot
from stereogrid.runtime import bus, keys, security
from stereogrid.runtime.relay import LinkRelay
from stereogrid.v1 import grid_pb2
from tests.conftest import wait_until
from tests.deploy.hosts import Host, client, local_services, status, write

FRAMES = 14
CUT_AFTER = 3  # pairs in the base's grid before the cut
CUT_S = 8.0


def _graphs(tmp_path, relay: LinkRelay, ports: dict[str, int]):
    svc = local_services()
    camera, stereo, grid = svc["camera"], svc["stereo"], svc["grid"]
    camera["config"].update(count=FRAMES, rate_hz=2.0)
    camera["host"] = stereo["host"] = "robot"
    grid["host"] = "base"
    # the same grid on the robot, on the stereo node's side of the link: the uncut reference
    reference = {
        **grid,
        "id": "grid_ref",
        "host": "robot",
        "command": ["stereogrid", "grid", "--robot", "refbot"],
        "config": {**grid["config"], "evidence_topic": keys.topic("robot1", "stereo", "evidence")},
    }
    hosts = {
        "robot": {"router": f"tcp/127.0.0.1:{ports['robot']}", "connect": "base"},
        "base": {
            "router": f"tcp/127.0.0.1:{ports['base']}",
            "listen": f"tls/127.0.0.1:{ports['link']}",
        },
    }
    security.init_certs(tmp_path / "certs", ["robot", "base"])
    graph = {
        "name": "cut",
        "robot": "robot1",
        "hosts": hosts,
        "link": {
            "certs": str(tmp_path / "certs"),
            "access_control": True,
            "lease_ms": 2000,
            "retry_init_ms": 250,
            "retry_max_ms": 1000,
        },
        "services": [camera, stereo, reference, grid],
    }
    base = write(tmp_path / "base.json5", graph)
    # the robot dials the relay, which forwards to the base's link endpoint
    seen_from_robot = {**hosts, "base": {**hosts["base"], "listen": relay.endpoint("tls")}}
    robot = write(tmp_path / "robot.json5", {**graph, "hosts": seen_from_robot})
    return robot, base


def _snapshot(session, robot: str):
    key = keys.procedure(robot, "grid", "snapshot")
    msg = bus.call(session, key, grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot, timeout=10)
    return _grid_from_snapshot(msg)


def test_a_cut_link_loses_no_evidence_and_restarts_nothing(tmp_path):
    ports = {name: bus.free_port() for name in ("robot", "base", "link")}
    relay = LinkRelay(("127.0.0.1", ports["link"]))
    robot_graph, base_graph = _graphs(tmp_path, relay, ports)
    base = Host(base_graph, "base", tmp_path / "base")
    robot = at_robot = at_base = None
    try:
        at_base = client(f"tcp/127.0.0.1:{ports['base']}")
        # the base is up before the robot comes online (so the cut falls while the camera runs)
        wait_until(lambda: status(at_base, "robot1", "grid"), timeout=90, interval=0.2)
        robot = Host(robot_graph, "robot", tmp_path / "robot")
        at_robot = client(f"tcp/127.0.0.1:{ports['robot']}")

        def folded(session, robot_name):
            s = status(session, robot_name, "grid")
            return s.processed if s is not None else 0

        wait_until(lambda: folded(at_base, "robot1") >= CUT_AFTER, timeout=90, interval=0.1)
        pids = {**robot.pids(), **base.pids()}
        relay.cut()
        t_cut = time.monotonic()
        # the robot goes on sensing; its host reports the link down within the lease
        wait_until(
            lambda: (h := status(at_robot, "robot1", "host")) and h.metrics["link_up"] == 0,
            timeout=10,
            interval=0.2,
        )
        during = folded(at_base, "robot1")  # the base's session is on its side of the cut
        time.sleep(max(0.0, CUT_S - (time.monotonic() - t_cut)))
        sensed_during_cut = folded(at_robot, "refbot") - during
        relay.restore()
        t_back = time.monotonic()
        wait_until(
            lambda: (h := status(at_robot, "robot1", "host")) and h.metrics["link_up"] == 1,
            timeout=10,
            interval=0.1,
        )
        link_back_s = time.monotonic() - t_back
        wait_until(lambda: folded(at_robot, "refbot") >= FRAMES, timeout=60, interval=0.2)
        wait_until(lambda: folded(at_base, "robot1") >= FRAMES, timeout=30, interval=0.2)
        caught_up_s = time.monotonic() - t_back

        assert sensed_during_cut >= 3, "the cut came too late: few pairs were sensed during it"
        assert link_back_s < 2.0 + 1.0 + 2.0, f"the link took {link_back_s:.1f} s to come back"
        assert {**robot.pids(), **base.pids()} == pids, "a process was restarted"
        robot_host = status(at_robot, "robot1", "host")
        assert robot_host.metrics["restarts"] == 0 and robot_host.metrics["link_changes"] >= 3
        assert robot_host.metrics["link_down_s"] >= CUT_S - 2.5
        base_grid = status(at_base, "robot1", "grid")
        assert base_grid.metrics.get("pairs_incomplete", 0) == 0 and base_grid.dropped == 0

        a = _snapshot(at_base, "robot1")
        b = _snapshot(at_robot, "refbot")
        assert a.updates == b.updates == FRAMES
        ca, cb = a.classify(0.51, 0.3), b.classify(0.51, 0.3)
        agree = float((ca == cb).mean())
        assert (cb == 1).sum() > 1000
        assert agree >= 0.999, f"cut and uncut maps agree on {agree:.5f} of the cells"
        print(
            f"cut {CUT_S:.0f} s, {sensed_during_cut} pairs sensed during it; link back "
            f"{link_back_s:.2f} s after, base caught up {caught_up_s:.2f} s after; cells agree "
            f"{agree:.5f}; relay up {relay.bytes_up / 1e6:.2f} MB, down {relay.bytes_down / 1e3:.1f} kB"
        )
    finally:
        for s in (at_robot, at_base):
            if s is not None:
                s.close()
        codes = (robot.stop() if robot else None), base.stop()
        relay.close()
    assert codes == (0, 0), robot.logs() + base.logs()
