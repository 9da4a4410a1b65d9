"""The planner node over a real zenoh session on loopback: check_path and plan against a published
GridSnapshot, error replies, rejected snapshots, and its rerun recording."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from stereogrid.geometry.path2d import Line, Path
from stereogrid.messages import codec
from stereogrid.messages.grid import msg_to_snapshot, snapshot_to_msg
from stereogrid.messages.path import path_to_msg
from stereogrid.planner import Checker, CollisionMap, PlanOptions, RobotShape
from stereogrid.planner.config import PlannerConfig
from stereogrid.planner.node import (
    PlannerNode,
    robot_to_msg,
)
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.node import NodeConfig
from stereogrid.runtime.recording import RecordingConfig
from stereogrid.v1 import geometry_pb2, grid_pb2, planner_pb2

from ..conftest import wait_connected, wait_until
from .test_astar import GOAL, SPEC, START, _wall_map

SCALE = 256.0


def snapshot_message(evidence, map_id: str = "") -> grid_pb2.GridSnapshot:
    """A snapshot of `evidence`: the whole map, or a block of it at offset 0."""
    return snapshot_to_msg(
        SPEC, evidence, evidence_scale=SCALE, header=codec.header(0), map_id=map_id
    )


def _evidence() -> np.ndarray:
    p = _wall_map().astype(np.float64)
    ev = np.zeros(SPEC.dims, dtype=np.int16)
    ev[p > 0.5] = 5 * 256
    ev[p < 0.5] = -20 * 256
    ev[:, :, 20:] = 0  # the top layers unseen
    return ev


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    port = bus.free_port()
    rrd = tmp_path_factory.mktemp("planner") / "planner.rrd"
    cfg = NodeConfig(robot="robot1", node_id="planner_test", bus=bus.loopback(port, listen=True),
                     rerun=RecordingConfig(sink="file", path=str(rrd)))  # fmt: skip
    node = PlannerNode(cfg, PlannerConfig(n_headings=32, levels=3, robot_box=(0.3, 0.3, 0.4)))
    t = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    t.start()
    client = bus.open_session(bus.loopback(port, listen=False))
    wait_connected(client, timeout=20)
    wait_until(lambda: node._procs, timeout=60)
    state = {"node": node, "client": client, "rrd": rrd, "thread": t}
    yield state
    client.close()
    node.request_stop()
    t.join(timeout=20)


def _call(client, name, req, reply_cls):
    return bus.call(client, keys.procedure("robot1", "planner", name), req, reply_cls, timeout=20)


def _query(path: Path, **kw) -> planner_pb2.PathQuery:
    return planner_pb2.PathQuery(path=path_to_msg(path), **kw)


def _publish(client, msg):
    pub = bus.Publisher(client, keys.topic("robot1", "grid", "snapshot"), grid_pb2.GridSnapshot)
    assert pub.wait_for_subscribers(10)
    pub.put(msg)
    pub.close()


THROUGH = Path((0.5, 0.4, 0.0), [Line((2.5, 0.4, 0.0))])


def test_node_serves_checks_and_plans(running):
    node, client = running["node"], running["client"]
    # before any snapshot: no_map
    with pytest.raises(bus.RpcError) as err:
        _call(client, "check_path", _query(THROUGH), planner_pb2.PathCheck)
    assert err.value.code == "no_map"
    _publish(client, snapshot_message(_evidence(), map_id="walls"))
    wait_until(lambda: node.metrics["maps"] >= 1, timeout=20)

    reply = _call(client, "check_path", _query(THROUGH, threshold=0.5), planner_pb2.PathCheck)
    assert not reply.collision_free and reply.first_conflict_index > 0
    assert len(reply.probabilities) == len(reply.poses) > 40
    # the same answer as the core on the same map
    cm = CollisionMap.from_evidence(_evidence(), SPEC, SCALE, unknown_prior=0.5)
    ch = Checker(cm, RobotShape.box(0.3, 0.3, 0.4, clearance=0.05).templates(0.05, 32, 3))
    core = ch.check_path(THROUGH, 0.5, exact=True)
    np.testing.assert_allclose(reply.probabilities, core.probabilities, rtol=1e-12)
    assert reply.first_conflict_index == core.first_conflict
    assert reply.max_probability == pytest.approx(1.0)

    low = _call(client, "plan", planner_pb2.PlanRequest(
        start=geometry_pb2.Pose2(x=START[0], y=START[1], yaw=START[2]),
        goal=geometry_pb2.Pose2(x=GOAL[0], y=GOAL[1], yaw=GOAL[2])), planner_pb2.Plan)  # fmt: skip
    assert low.found, low.reason
    ys = np.array([p.y for p in low.poses])
    assert np.all(np.abs(ys - 1.0) < 0.2)  # under the overhang
    tall_robot = robot_to_msg(RobotShape.box(0.3, 0.3, 0.8, clearance=0.05), "tall")
    tall = _call(client, "plan", planner_pb2.PlanRequest(
        start=geometry_pb2.Pose2(x=START[0], y=START[1], yaw=START[2]),
        goal=geometry_pb2.Pose2(x=GOAL[0], y=GOAL[1], yaw=GOAL[2]), robot=tall_robot,
        threshold=0.5), planner_pb2.Plan)  # fmt: skip
    assert tall.found and max(p.y for p in tall.poses) > 1.6
    assert tall.length_m > low.length_m and tall.expanded > 0

    # error replies
    def bad(name, req, reply_cls, words):
        with pytest.raises(bus.RpcError) as e:
            _call(client, name, req, reply_cls)
        assert e.value.code == "bad_request", e.value
        assert words in e.value.message, e.value.message

    bad("check_path", _query(Path((0.5, 0.4, 0.0), [Line((3.5, 0.4, 0.0))])), planner_pb2.PathCheck,
        "outside the grid")  # fmt: skip
    bad("check_path", _query(Path((math.nan, 0.4, 0.0))), planner_pb2.PathCheck, "finite")
    q = _query(THROUGH)
    q.path.segments.add()  # neither a line nor an arc
    bad("check_path", q, planner_pb2.PathCheck, "neither")
    bad("check_path", _query(THROUGH, threshold=2.0), planner_pb2.PathCheck, "threshold")
    bad("check_path", planner_pb2.PathQuery(), planner_pb2.PathCheck, "no path")
    many = _query(THROUGH)  # found by `stereogrid fuzz planner`: it held the node for seconds
    for _ in range(node.cfg.max_path_segments):
        many.path.segments.add().line.end.CopyFrom(many.path.segments[0].line.end)
    bad("check_path", many, planner_pb2.PathCheck, "segments, over the limit")
    broken = planner_pb2.RobotModel(cylinders=[planner_pb2.RobotCylinder(radius_m=-1, height_m=1)])
    bad("check_path", _query(THROUGH, robot=broken), planner_pb2.PathCheck, "radius")
    bad("plan", planner_pb2.PlanRequest(start=geometry_pb2.Pose2(x=0.5, y=1.0),
                                        goal=geometry_pb2.Pose2(x=9.0, y=1.0)),
        planner_pb2.Plan, "outside the grid")  # fmt: skip
    bad("plan", planner_pb2.PlanRequest(start=geometry_pb2.Pose2(x=0.5, y=1.0)), planner_pb2.Plan,
        "start and a goal")  # fmt: skip

    # a bad snapshot is rejected and counted; the node keeps the old map and keeps serving
    rejected = node.counters.rejected
    broken_snap = snapshot_message(_evidence())
    broken_snap.evidence.CopyFrom(codec.array_to_msg(np.zeros((3, 3), np.int16)))
    _publish(client, broken_snap)
    wait_until(lambda: node.counters.rejected > rejected, timeout=10)
    again = _call(client, "check_path", _query(THROUGH), planner_pb2.PathCheck)
    assert list(again.probabilities) == list(reply.probabilities)

    # a region snapshot replaces the map: a block without the wall
    region = _evidence()[:28]
    msg = snapshot_message(region, map_id="west")
    _publish(client, msg)
    wait_until(lambda: node.metrics["maps"] >= 2, timeout=20)
    west = _call(client, "check_path", _query(Path((0.5, 0.4, 0.0), [Line((1.0, 0.4, 0.0))])),
                 planner_pb2.PathCheck)  # fmt: skip
    assert west.collision_free
    bad("check_path", _query(THROUGH), planner_pb2.PathCheck, "outside the grid")


def test_the_recording_holds_the_plan(running):
    node, t, rrd = running["node"], running["thread"], running["rrd"]
    assert node.metrics["plans"] >= 2
    node.request_stop()
    t.join(timeout=20)
    assert rrd.exists() and rrd.stat().st_size > 0
    _, paths = recording.rrd_contents(rrd)
    for want in ("/world/plan/path", "/world/plan/swept_volume", "/world/plan/explored",
                 "/world/plan/poses"):  # fmt: skip
        assert want in paths, sorted(paths)


def test_snapshot_decoding_rejects_bad_messages():
    from stereogrid.messages.codec import MessageError

    good = snapshot_message(_evidence())
    snap = msg_to_snapshot(good)
    assert snap.spec == SPEC and snap.evidence.shape == SPEC.dims and snap.evidence_scale == SCALE
    bad = grid_pb2.GridSnapshot()
    bad.CopyFrom(good)
    bad.evidence_scale = 0.0
    with pytest.raises(MessageError, match="evidence_scale"):
        msg_to_snapshot(bad)
    bad.CopyFrom(good)
    bad.evidence.CopyFrom(codec.array_to_msg(np.zeros(SPEC.dims, np.float32)))
    with pytest.raises(MessageError, match="dtype"):
        msg_to_snapshot(bad)
    bad.CopyFrom(good)
    bad.offset_i = 50
    with pytest.raises(MessageError, match="does not fit"):
        msg_to_snapshot(bad)
    bad.CopyFrom(good)
    bad.spec.cell_size_m = -1.0
    with pytest.raises(MessageError, match="grid spec"):
        msg_to_snapshot(bad)


def test_bad_node_configs_are_refused():
    cfg = NodeConfig(robot="robot1")
    for bad in (dict(plan=PlanOptions(threshold=0.0)), dict(unknown_prior=2.0),
                dict(plan=PlanOptions(heuristic="bfs")), dict(n_headings=0),
                dict(ground_z=math.nan)):  # fmt: skip
        with pytest.raises(ValueError):
            PlannerNode(cfg, PlannerConfig(**bad))


def test_the_default_robot_can_come_from_a_voxel_file(tmp_path):
    shape = RobotShape.box(0.3, 0.3, 0.4, clearance=0.05)
    shape.save(tmp_path / "robot.npz", 0.05)
    node = PlannerNode(NodeConfig(robot="robot1"),
                       PlannerConfig(robot_file=str(tmp_path / "robot.npz"), n_headings=16, levels=2))  # fmt: skip
    node.snapshot_key = keys.topic("robot1", "grid", "snapshot")
    with pytest.raises(bus.RpcError) as err:
        node.handle_check_path(_query(THROUGH))
    assert err.value.code == "no_map"
    node.install_snapshot(snapshot_message(_evidence()))
    reply = node.handle_check_path(_query(THROUGH, threshold=0.5))
    cm = CollisionMap.from_evidence(_evidence(), SPEC, SCALE, unknown_prior=0.5)
    want = Checker(cm, RobotShape.load(tmp_path / "robot.npz").templates(0.05, 16, 2))
    core = want.check_path(THROUGH, 0.5, exact=True)
    np.testing.assert_allclose(reply.probabilities, core.probabilities, rtol=1e-12)
    assert reply.first_conflict_index == core.first_conflict > 0
