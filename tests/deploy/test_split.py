"""The deployment's graph files: the split between robot and base holds together, what crosses the
link is listed, each host's router is configured from the graph, and a broken split is refused
with a sentence that names it."""

from __future__ import annotations

import json
import subprocess

import pytest

from stereogrid.runtime import graph, routers, security
from tests.conftest import REPO
from tests.deploy.hosts import STEREOGRID

ROBOT_BASE = REPO / "deploy" / "robot_base.json5"
ONBOARD = REPO / "deploy" / "robot_base_onboard.json5"


@pytest.mark.parametrize("path", [ROBOT_BASE, ONBOARD], ids=["robot_base", "onboard"])
def test_the_shipped_splits_validate_and_list_what_crosses(path):
    result = subprocess.run([STEREOGRID, "validate", str(path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    robot = {"camera", "stereo", "calibrate"} | (
        set() if path == ROBOT_BASE else {"grid", "planner"}
    )
    line = next(x for x in out.splitlines() if x.startswith("host robot: "))
    assert set(line.split(": ", 1)[1].split(" (")[0].split(", ")) == robot, line
    assert "crossing the link (mutual TLS, access control):" in out
    assert "robot -> base  sg/@v1/robot1/stereo/evidence  StereoEvidence" in out
    assert "sg/@v1/robot1/camera/frames  StereoFrame  for recorder, at most 1 Hz" in out
    if path == ONBOARD:  # the grid is on the robot: localize's poses cross back to it
        assert "base -> robot  sg/@v1/robot1/localize/pose  PoseEstimate  for grid" in out


def test_the_deployment_closes_the_loop_with_forgetting_on():
    g = graph.load(ROBOT_BASE)
    by_id = {s.id: s for s in g.services}
    assert {s.id for s in g.for_host("robot")} == {"camera", "calibrate", "stereo"}
    assert {s.id for s in g.for_host("base")} == {
        "grid", "localize", "planner", "navigator", "recorder"
    }  # fmt: skip
    grid = by_id["grid"].config
    assert grid["use_localized_poses"] is True and grid["forgetting"]["enabled"] is True
    assert "localize/pose" in by_id["grid"].inputs
    assert by_id["navigator"].config["goals"]
    crossing = {(c.producer, c.output) for c in graph.crossings(g)}
    assert ("stereo", "evidence") in crossing and ("camera", "frames") in crossing


def test_each_router_is_configured_from_the_graph(tmp_path):
    security.init_certs(tmp_path / "certs", ["robot", "base"])
    data = {
        "base": str(ROBOT_BASE),
        "link": {"certs": str(tmp_path / "certs")},
        "services": [],
    }
    path = tmp_path / "g.json5"
    path.write_text(json.dumps(data))
    g = graph.load(path)
    base = routers.router_config(g, "base")
    robot = routers.router_config(g, "robot")
    assert base.mode == robot.mode == "router"
    assert base.listen == ["tcp/127.0.0.1:7457", "tls/127.0.0.1:7448"] and base.connect == []
    assert robot.connect == ["tls/127.0.0.1:7448"]
    assert robot.extra["transport/link/tx/lease"] == 3000
    assert robot.extra["connect/retry"]["period_max_ms"] == 2000
    assert robot.extra["transport/shared_memory/enabled"] is False
    (down,) = robot.extra["downsampling"]
    assert down["link_protocols"] == ["tls"] and down["flows"] == ["egress"]
    assert down["rules"] == [{"key_expr": "sg/@v1/robot1/camera/frames", "freq": 1.0}]
    acl = robot.extra["access_control"]
    assert acl["default_permission"] == "deny"
    assert {"id": "robot_peer", "cert_common_names": ["base"], "link_protocols": ["tls"]} in acl[
        "subjects"
    ]
    assert robot.extra["transport/link/tls/enable_mtls"] is True
    # every setting is one zenoh takes
    from stereogrid.runtime.bus import zenoh_config

    zenoh_config(base), zenoh_config(robot)


def test_missing_certificates_are_named_before_a_router_starts(tmp_path):
    path = tmp_path / "g.json5"
    path.write_text(
        json.dumps(
            {"base": str(ROBOT_BASE), "link": {"certs": str(tmp_path / "no")}, "services": []}
        )
    )
    with pytest.raises(security.SecurityError, match="stereogrid certs init"):
        routers.router_config(graph.load(path), "robot")


def _split(tmp_path, hosts, link=None, host_of=None) -> list[str]:
    services = [
        {"id": "camera", "command": ["x"], "host": "robot", "outputs": {"frames": "StereoFrame"}},
        {
            "id": "stereo",
            "command": ["x"],
            "host": (host_of or {}).get("stereo", "base"),
            "inputs": {"camera/frames": "StereoFrame"},
        },
    ]
    path = tmp_path / "g.json5"
    path.write_text(json.dumps({"hosts": hosts, "link": link or {}, "services": services}))
    return graph.validate(graph.load(path))


def test_a_broken_split_is_refused_naming_what_is_wrong(tmp_path):
    linked = {
        "robot": {"router": "tcp/127.0.0.1:1", "connect": "base"},
        "base": {"router": "tcp/127.0.0.1:2", "listen": "tcp/127.0.0.1:3"},
    }
    assert _split(tmp_path, linked) == []
    assert any(
        "host 'lab' is not among the graph's hosts" in p
        for p in _split(tmp_path, linked, host_of={"stereo": "lab"})
    )
    no_listen = {**linked, "base": {"router": "tcp/127.0.0.1:2"}}
    assert any("listens on no link endpoint" in p for p in _split(tmp_path, no_listen))
    apart = {"robot": {"router": "tcp/127.0.0.1:1"}, "base": linked["base"]}
    assert any("no link joins it" in p for p in _split(tmp_path, apart))
    assert any(
        "needs link.certs" in p for p in _split(tmp_path, linked, link={"access_control": True})
    )
    with pytest.raises(graph.GraphError, match="unknown setting 'lease'"):
        _split(tmp_path, linked, link={"lease": 3})
    with pytest.raises(graph.GraphError, match="'router' must be one endpoint"):
        _split(tmp_path, {"robot": {"listen": "tcp/127.0.0.1:1"}})
