"""The windowed robot grid and the base's map of its hand-offs, two grid node processes on a real
zenoh loopback bus: the robot's window moves along a route that leaves its start and comes back,
its hand-offs cross on grid/handoff, and once the robot stops (handing off what it holds) the
base's map equals, cell for cell, one sparse grid fed every pair."""

from __future__ import annotations

import time

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.config import GridNodeConfig
from stereogrid.grid.sparse import SparseEvidenceGrid
from stereogrid.messages import codec
from stereogrid.messages.evidence import evidence_to_msg, msg_to_evidence
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.runtime import bus, keys
from stereogrid.v1 import evidence_pb2, grid_pb2, status_pb2

from .test_node import loop, start_node, stop

__all__ = ["loop"]  # the fixture, used by name

FB = 665.0 * 0.156
ROBOT_SPEC = GridSpec((0.0, -4.0, 0.0), 0.1, (200, 80, 25))
BASE_SPEC = GridSpec((-1.6, -5.0, 0.0), 0.1, (230, 100, 25))  # the same lattice, a bigger box
HANDOFF = keys.topic("robot1", "grid", "handoff")


def spec_args(spec: GridSpec) -> list[str]:
    o, d = spec.origin, spec.dims
    return ["--set", f"origin=[{o[0]},{o[1]},{o[2]}]", "--set", f"cell_size={spec.cell_size}",
            "--set", f"dims=[{d[0]},{d[1]},{d[2]}]"]  # fmt: skip


def pair_at(rng, x: float, seq: int, n: int = 150):
    lo, ro = np.array([x, 0.078, 0.75]), np.array([x, -0.078, 0.75])
    ends = np.stack(
        [x + rng.uniform(1.0, 2.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(0.2, 1.6, n)], 1
    )
    return evidence_to_msg(
        lo, ro, ends, rng.uniform(0.3, 1.0, n), FB / (ends[:, 0] - x),
        header=codec.header(1_000_000 * seq + 1, seq, "world", "test"), frame_index=seq,
    )  # fmt: skip


def call(session, service: str, timeout=2.0):
    return bus.call(
        session, keys.procedure("robot1", service, "snapshot"), grid_pb2.GridRegionQuery(),
        grid_pb2.GridSnapshot, timeout=timeout,
    )  # fmt: skip


def wait_ready(session, proc, service: str, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(
                f"{service} exited {proc.returncode}:\n{proc.log_path.read_text()}"
            )
        try:
            return call(session, service, timeout=1.0)
        except bus.RpcError:
            time.sleep(0.2)
    raise AssertionError(f"{service} not ready in {timeout} s:\n{proc.log_path.read_text()}")


def status_msg(session, service: str):
    found = bus.fetch_latest(
        session, keys.topic("robot1", service, "status"), status_pb2.NodeStatus, timeout=2.0
    )
    return next(iter(found.values())) if found else None


def metrics(session, service: str) -> dict:
    found = bus.fetch_latest(
        session, keys.topic("robot1", service, "status"), status_pb2.NodeStatus, timeout=2.0
    )
    return dict(next(iter(found.values())).metrics) if found else {}


def test_base_map_of_the_robot_windows_handoffs_equals_one_grid_of_every_pair(loop, tmp_path):
    session = loop.session
    rng = np.random.default_rng(4)
    route = [*np.arange(1.0, 16.0, 1.0), *np.arange(15.0, 2.0, -1.0)]  # out and back
    msgs = [pair_at(rng, x, seq) for seq, x in enumerate(route, start=1)]
    seen = []
    watch = bus.Subscriber(session, HANDOFF, grid_pb2.GridSnapshot,
                           callback=lambda item: seen.append(item.message.header.seq))  # fmt: skip
    pub = bus.Publisher(session, keys.topic("robot1", "stereo", "evidence"),
                        evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
    base = start_node(
        loop.port, tmp_path, tmp_path / "base.sggrid", "--set", "kind=sparse",
        "--set", f"handoff_from={HANDOFF}", "--set", "key_service=map", *spec_args(BASE_SPEC),
        name="base",
    )  # fmt: skip
    robot = None
    try:
        wait_ready(session, base, "map")
        # a hand-off of another lattice, or that is not protobuf, is refused with its reason
        from stereogrid.messages.grid import snapshot_to_msg

        raw = session.declare_publisher(HANDOFF)
        raw.put(b"\x08\x96\x01 junk", encoding=bus.encoding_for(grid_pb2.GridSnapshot))
        time.sleep(0.3)
        bad = bus.Publisher(session, HANDOFF, grid_pb2.GridSnapshot, block_when_congested=True)
        other = GridSpec((0.05, -4.0, 0.0), 0.1, (200, 80, 25))  # half a cell off
        bad.put(snapshot_to_msg(other, np.ones((4, 4, 4), np.int16), evidence_scale=256.0,
                                header=codec.header(1, 1, "world", "test")))  # fmt: skip
        deadline = time.monotonic() + 10
        while (st := status_msg(session, "map")) is None or st.rejected < 2:
            assert time.monotonic() < deadline, st
            time.sleep(0.2)
        assert "is not a whole number of cells" in st.last_error, st
        bad.close()
        raw.undeclare()
        seen.clear()  # those were ours
        robot_ckpt = tmp_path / "robot.sggrid"
        robot = start_node(
            loop.port, tmp_path, robot_ckpt, "--set", "kind=sparse", *spec_args(ROBOT_SPEC),
            "--set", "window.enabled=true", "--set", "window.margin_m=2",
            "--set", "window.size_m=[8,8,2.5]", "--set", "window.outside=handoff",
            "--set", "forgetting.enabled=false", name="robot",
        )  # fmt: skip
        first = msg_to_snapshot(wait_ready(session, robot, "grid"))
        # the robot's whole snapshot is its window: 5 x 5 x 2 bricks of 1.6 m
        assert first.evidence.shape == (80, 80, 25)
        for m in msgs:
            pub.put(m)
        deadline = time.monotonic() + 30
        while (snap := msg_to_snapshot(call(session, "grid"))).updates < len(msgs):
            assert time.monotonic() < deadline, f"{snap.updates} sensings"
            time.sleep(0.2)
        assert snap.evidence.shape[0] <= 80  # still only the window
        lo_x = ROBOT_SPEC.origin[0] + snap.offset[0] * 0.1
        assert lo_x + 2.0 <= route[-1] <= lo_x + 8.0 - 2.0  # around the robot's last pose
        deadline = time.monotonic() + 10  # the status goes out once a second
        while (robot_metrics := metrics(session, "grid")).get("sensings", 0) < len(msgs):
            assert time.monotonic() < deadline, robot_metrics
            time.sleep(0.2)
        assert robot_metrics["window_recentres"] >= 4, robot_metrics
        assert robot_metrics["handoffs_published"] >= 4, robot_metrics
        stop(robot)
        assert robot.returncode == 0, robot.log_path.read_text()
        # every hand-off (those at stop too) reaches the base and is added
        deadline = time.monotonic() + 20
        while metrics(session, "map").get("handoffs_added", 0) < len(seen) or not seen:
            assert time.monotonic() < deadline, (len(seen), metrics(session, "map"))
            time.sleep(0.2)
        assert sorted(seen) == list(range(1, len(seen) + 1))  # none lost on the way
        got = msg_to_snapshot(call(session, "map", timeout=5.0))
    finally:
        if robot is not None:
            stop(robot)
        stop(base)
        watch.close()
    assert got.spec == BASE_SPEC and got.offset == (0, 0, 0)
    twin = SparseEvidenceGrid(ROBOT_SPEC)
    model = GridNodeConfig().model.build()
    for m in msgs:
        ev = msg_to_evidence(m)
        twin.insert_stereo(ev.left_origin, ev.right_origin, ev.endpoints, ev.weights,
                           ev.disparities, model, rays="fat")  # fmt: skip
    want = np.zeros(BASE_SPEC.dims, np.int16)
    want[16:216, 10:90, :] = twin.to_dense()  # the robot's box in the base's cells
    assert np.count_nonzero(want) > 20_000
    np.testing.assert_array_equal(got.evidence, want)
    # the robot handed everything off at stop: its last checkpoint holds nothing
    assert SparseEvidenceGrid.load(robot_ckpt).n_bricks == 0
