"""`stereogrid plan` / `check-path` against a real planner node on a loopback router, and the
navigator node over the same bus, its plans checked against the map's exact occupancy."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest

from stereogrid.cli.main import main
from stereogrid.geometry import rig_pose
from stereogrid.messages import codec
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.messages.path import msg_to_pose2
from stereogrid.messages.pose import pose_estimate_to_msg
from stereogrid.planner import RobotShape
from stereogrid.planner.check import check_against_truth
from stereogrid.planner.config import NavigatorConfig, PlannerConfig
from stereogrid.planner.navigator import NavigatorNode
from stereogrid.planner.node import PlannerNode
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import grid_pb2, planner_pb2, pose_pb2

from ..conftest import wait_until
from .test_astar import GOAL, SPEC, START, _wall_map

ROBOT = "robot1"
BOX = (0.3, 0.3, 0.4)


def _evidence(p) -> np.ndarray:
    ev = np.zeros(SPEC.dims, dtype=np.int16)
    ev[p > 0.5] = 5 * 256
    ev[p < 0.5] = -20 * 256
    return ev


@pytest.fixture(scope="module")
def world():
    port = bus.free_port()
    router = bus.open_session(bus.BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"],
                                            connect=[], multicast_scouting=False))  # fmt: skip
    node = PlannerNode(NodeConfig(robot=ROBOT, node_id="planner", bus=bus.loopback(port, listen=False)),
                       PlannerConfig(n_headings=32, levels=3, robot_box=BOX))  # fmt: skip
    t = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    t.start()
    client = bus.open_session(bus.loopback(port, listen=False))
    wait_until(lambda: node._procs, timeout=60)
    p = _wall_map()
    pub = bus.Publisher(client, keys.topic(ROBOT, "grid", "snapshot"), grid_pb2.GridSnapshot)
    assert pub.wait_for_subscribers(20, settle=0.3)
    pub.put(snapshot_to_msg(SPEC, _evidence(p), evidence_scale=256.0, header=codec.header(1),
                            map_id="wall"))  # fmt: skip
    wait_until(lambda: node.metrics["maps"] >= 1, timeout=30)
    yield {"port": port, "client": client, "node": node, "occupied": p > 0.5}
    pub.close()
    node.request_stop()
    t.join(20)
    client.close()
    router.close()


def _cli(capsys, world, *args):
    code = main([*args, "--connect", f"tcp/127.0.0.1:{world['port']}"])
    return code, capsys.readouterr()


def test_plan_with_a_start_finds_the_way_through_the_wall(world, capsys):
    start, goal = ",".join(map(str, START)), ",".join(map(str, GOAL))
    code, out = _cli(capsys, world, "plan", "--start", start, "--goal", goal, "--json")
    assert code == 0, out.err
    d = json.loads(out.out.strip().splitlines()[-1])
    assert d["found"] and d["start_from"] == "--start"
    assert d["poses"][0][:2] == pytest.approx(START[:2]) and d["poses"][-1][:2] == pytest.approx(
        GOAL[:2]
    )
    assert 2.0 <= d["length_m"] < 6.0 and d["max_collision_probability"] < 0.5 and d["ms"] > 0
    # its swept volume never meets the map's true occupancy
    shape = RobotShape.box(*BOX, clearance=0.05)
    assert not check_against_truth(d["poses"], shape, world["occupied"], SPEC).meets_obstacle
    # readable too
    code, out = _cli(capsys, world, "plan", "--start", start, "--goal", goal)
    assert code == 0 and "found" in out.out and "swept-volume risk" in out.out


def test_plan_without_a_start_takes_the_robots_localize_pose(world, capsys):
    client = world["client"]
    pub = bus.Publisher(client, keys.topic(ROBOT, "localize", "pose"), pose_pb2.PoseEstimate)
    T = rig_pose(0.5, 1.9, 0.0, yaw=0.0)
    stop = threading.Event()

    def keep_publishing():  # a live robot: one estimate a frame
        while not stop.wait(0.1):
            pub.put(pose_estimate_to_msg(T, T, header=codec.header(time.time_ns()), score=1.0))

    th = threading.Thread(target=keep_publishing, daemon=True)
    th.start()
    try:
        code, out = _cli(capsys, world, "plan", "--goal", "2.5,1.9", "--json")
    finally:
        stop.set()
        th.join()
        pub.close()
    assert code == 0, out.err
    d = json.loads(out.out.strip().splitlines()[-1])
    assert d["start_from"] == "localize" and d["start"][:2] == pytest.approx([0.5, 1.9])
    assert d["goal"][2] == pytest.approx(0.0), "no goal yaw: facing the way from the start"


def test_plan_refusals_and_failures_are_reported(world, capsys):
    # the goal inside the wall: answered, not found, exit 1
    code, out = _cli(capsys, world, "plan", "--start", "0.5,1.0", "--goal", "1.55,0.4", "--json")
    d = json.loads(out.out.strip().splitlines()[-1])
    assert code == 1 and not d["found"] and "conflict" in d["reason"]
    # a start outside the grid: the planner's bad_request, exit 2
    code, out = _cli(capsys, world, "plan", "--start=-5,1.0", "--goal", "2.5,1.0")
    assert code == 2 and "bad_request" in out.err
    with pytest.raises(SystemExit, match="--goal"):
        main(["plan", "--goal", "1,nan", "--start", "0,0"])
    with pytest.raises(SystemExit, match="no --start"):
        main(["plan", "--goal", "1,1", "--pose-wait", "0.3", "--connect",
              f"tcp/127.0.0.1:{world['port']}"])  # fmt: skip


def test_check_path_through_the_wall_and_through_the_passage(world, capsys):
    code, out = _cli(capsys, world, "check-path", "--path", "0.5,0.5;2.5,0.5", "--json")
    d = json.loads(out.out.strip().splitlines()[-1])
    assert code == 1 and not d["collision_free"] and d["first_conflict_pose"][0] < 1.6
    code, out = _cli(capsys, world, "check-path", "--path", "0.5,1.9;2.5,1.9", "--json")
    d = json.loads(out.out.strip().splitlines()[-1])
    assert code == 0 and d["collision_free"] and d["max_collision_probability"] < 0.5
    with pytest.raises(SystemExit, match="at least two"):
        main(["check-path", "--path", "0.5,1.0"])


def test_the_truth_check_can_fail():
    occ = _wall_map() > 0.5
    shape = RobotShape.box(*BOX, clearance=0.05)
    through = check_against_truth([(0.5, 0.5, 0.0), (2.5, 0.5, 0.0)], shape, occ, SPEC)
    assert through.meets_obstacle and 1.2 < through.poses[through.first_conflict][0] < 1.6
    along = check_against_truth([(0.5, 1.9, 0.0), (2.5, 1.9, 0.0)], shape, occ, SPEC)
    assert not along.meets_obstacle and along.first_conflict == -1
    with pytest.raises(ValueError, match="shape"):
        check_against_truth([(0.5, 1.9, 0.0)], shape, occ[:5], SPEC)


def test_navigator_plans_every_n_frames_and_moves_on_to_the_next_goal(world):
    port, client = world["port"], world["client"]
    goals = [(2.5, 1.9, 0.0), (0.5, 1.9, math.pi)]
    nav = NavigatorNode(
        NodeConfig(robot=ROBOT, node_id="nav", bus=bus.loopback(port, listen=False),
                   status_period_s=0.2),
        NavigatorConfig(goals=goals, every_frames=2, advance_within_m=0.3),
    )  # fmt: skip
    t = threading.Thread(target=nav.run, kwargs={"install_signals": False}, daemon=True)
    t.start()
    plans: list[planner_pb2.Plan] = []
    sub = bus.Subscriber(client, keys.topic(ROBOT, "navigator", "plan"), planner_pb2.Plan,
                         callback=lambda r: plans.append(r.message))  # fmt: skip
    pub = bus.Publisher(client, keys.topic(ROBOT, "localize", "pose"), pose_pb2.PoseEstimate)
    try:
        wait_until(lambda: nav._pub is not None, timeout=30)
        assert pub.wait_for_subscribers(20, settle=0.3)
        # the robot drives along the passage to the first goal, and stays there two frames
        xs = [0.5, 0.8, 1.1, 1.4, 1.7, 2.0, 2.3, 2.5, 2.5]
        for k, x in enumerate(xs):
            T = rig_pose(x, 1.9, 0.0, yaw=0.0)
            pub.put(pose_estimate_to_msg(T, T, header=codec.header(1000 + k, k), score=1.0))
            time.sleep(0.15)
        # a bad estimate is rejected and counted; the navigator goes on
        r0 = nav.counters.rejected
        bad = pose_estimate_to_msg(T, T, header=codec.header(5000), score=1.0)
        bad.estimate.translation.x = float("nan")
        pub.put(bad)
        wait_until(lambda: nav.counters.rejected > r0, timeout=10)
        wait_until(lambda: len(plans) >= 5, timeout=30)
    finally:
        sub.close()
        pub.close()
        nav.request_stop()
        t.join(20)
    assert nav.frames == len(xs)
    m = nav.metrics
    assert m["plans_asked"] == 5 == len(plans), (m, len(plans))  # frames 1, 3, 5, 7, 9
    assert m["plans_found"] == 5 and m["plans_failed"] == 0 and m["goals_reached"] == 1
    assert m["plans_from_localize"] == 5
    occ, shape = world["occupied"], RobotShape.box(*BOX, clearance=0.05)
    meets = 0
    for k, plan in zip((0, 2, 4, 6, 8), plans, strict=True):
        assert plan.header.stamp_ns == 1000 + k and plan.request.header.stamp_ns == 1000 + k
        assert msg_to_pose2(plan.request.start)[0] == pytest.approx(xs[k])
        want = goals[0] if k < 6 else goals[1]  # at x 2.3, within 0.3 m: the first goal reached
        assert msg_to_pose2(plan.request.goal) == pytest.approx(want)
        poses = [msg_to_pose2(p) for p in plan.poses]
        meets += check_against_truth(poses, shape, occ, SPEC).meets_obstacle
    assert meets == 0, "plans meeting a ground-truth obstacle"
