"""The localize node over a real zenoh loopback session: snapshots and evidence in, PoseEstimate out,
the relocalize procedure, and the rejections (no map, empty map, mismatched map, bad evidence)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from stereogrid.geometry import rig_pose
from stereogrid.grid import EVIDENCE_SCALE, EvidenceGrid, GridSpec, SensorModel
from stereogrid.localize import errors, perturb
from stereogrid.localize.config import LocalizeNodeConfig
from stereogrid.localize.node import LocalizeNode
from stereogrid.messages import codec
from stereogrid.messages.evidence import evidence_to_msg
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.runtime import bus, keys
from stereogrid.runtime.bus import RpcError
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import evidence_pb2, grid_pb2, pose_pb2

from .test_search import _stereo_like_frame
from .world import SPEC, room_evidence, room_occupancy

ROBOT = "robot1"


def _evidence_msg(frame, model: SensorModel, seq: int) -> evidence_pb2.StereoEvidence:
    d = frame.disparities
    fb = model.fb
    with np.errstate(divide="ignore"):
        bounds = np.stack([fb / (d + 1), np.minimum(fb / (d - 1), 1e6)], axis=1)
    return evidence_to_msg(
        frame.left_origin, frame.right_origin, frame.endpoints, frame.weights, d,
        header=codec.header(1_000 + seq, seq, "world", "test"), feature_px=np.zeros((len(d), 2)),
        feature_id=np.arange(len(d), dtype=np.uint32), depth_bounds=bounds,
        T_world_rig=frame.T_world_rig, rig_id="room", frame_index=seq,
    )  # fmt: skip


def snapshot_message(grid: EvidenceGrid, map_id: str = "") -> grid_pb2.GridSnapshot:
    """The whole grid as the grid service publishes it."""
    return snapshot_to_msg(
        grid.spec, grid.data, evidence_scale=EVIDENCE_SCALE, header=codec.header(0),
        updates=grid.updates, map_id=map_id,
    )  # fmt: skip


def _wait(predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="module")
def running():
    port = bus.free_port()
    node = LocalizeNode(
        NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=True)), LocalizeNodeConfig()
    )
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    assert _wait(lambda: node._rpc is not None, 120), "the node did not start"
    session = bus.open_session(bus.loopback(port, listen=False))
    yield node, session
    session.close()
    node.request_stop()
    thread.join(20)
    assert not thread.is_alive()


def test_node_end_to_end(running):
    node, session = running
    occ = room_occupancy()
    model = SensorModel(focal_px=500.0, baseline_m=0.15)
    relocalize = keys.procedure(ROBOT, "localize", "relocalize")
    # nothing to localize against yet
    time.sleep(0.3)
    with pytest.raises(RpcError) as exc:
        bus.call(
            session, relocalize, pose_pb2.RelocalizeRequest(), pose_pb2.PoseEstimate, timeout=10
        )
    assert exc.value.code == "no_map"

    snaps = bus.Publisher(
        session,
        keys.topic(ROBOT, "grid", "snapshot"),
        grid_pb2.GridSnapshot,
        block_when_congested=True,
    )
    evid = bus.Publisher(
        session,
        keys.topic(ROBOT, "stereo", "evidence"),
        evidence_pb2.StereoEvidence,
        block_when_congested=True,
    )
    poses: list[pose_pb2.PoseEstimate] = []
    sub = bus.Subscriber(
        session,
        keys.topic(ROBOT, "localize", "pose"),
        pose_pb2.PoseEstimate,
        callback=lambda r: poses.append(r.message),
    )
    assert snaps.wait_for_subscribers(10) and evid.wait_for_subscribers(10)
    time.sleep(0.2)
    rng = np.random.default_rng(0)
    truth = [rig_pose(1.4 + 0.1 * k, 1.6 + 0.05 * k, 0.6, yaw=0.3 + 0.04 * k) for k in range(4)]

    # evidence before any map: held for it (localized once the map comes, below)
    evid.put(_evidence_msg(_stereo_like_frame(occ, truth[0], truth[0], model, rng), model, 0))
    assert _wait(lambda: node.metrics.get("pairs_held_for_map") == 1.0)
    assert not poses

    # an empty map is refused
    r0 = node.counters.rejected
    snaps.put(snapshot_message(EvidenceGrid(SPEC), map_id="empty"))
    assert _wait(lambda: node.counters.rejected > r0)
    assert "empty" in node.counters.last_error and node.pyramid is None

    # the real map
    grid = EvidenceGrid(SPEC)
    grid.data[:] = room_evidence(occ)
    snaps.put(snapshot_message(grid, map_id="room"))
    assert _wait(lambda: node.pyramid is not None)
    # the pair held for it is localized now
    assert _wait(lambda: len(poses) == 1) and poses[0].frame_index == 0
    assert errors(codec.transform_to_matrix(poses[0].estimate), truth[0])[0] < SPEC.cell_size

    # a map of another shape is refused, the map kept
    r0 = node.counters.rejected
    other = EvidenceGrid(GridSpec((0.0, 0.0, 0.0), 0.05, (48, 48, 24)))
    other.data[:] = 300
    snaps.put(snapshot_message(other, map_id="other"))
    assert _wait(lambda: node.counters.rejected > r0)
    assert "mismatch" in node.counters.last_error and node.pyramid.spec == SPEC

    # a region snapshot updates the map in place
    region = snapshot_to_msg(
        SPEC, grid.data[10:20, 10:20, :], evidence_scale=EVIDENCE_SCALE,
        header=codec.header(0), map_id="room", offset=(10, 10, 0),
    )  # fmt: skip
    updates = node.pyramid.updates
    snaps.put(region)
    assert _wait(lambda: node.pyramid.updates > updates)

    # frames with odometry off by a few centimetres and a degree: estimates near the truth
    for k, T in enumerate(truth):
        T_odo = perturb(T, 0.03, -0.02, np.radians(1.0))
        evid.put(_evidence_msg(_stereo_like_frame(occ, T, T_odo, model, rng), model, k + 1))
    assert _wait(lambda: len(poses) >= 1 + len(truth), 60), f"{len(poses)} estimates"
    for k, msg in enumerate(poses[-len(truth) :]):
        T_est = codec.transform_to_matrix(msg.estimate)
        assert msg.map_id == "room" and msg.frame_index == k + 1
        assert msg.converged and len(msg.covariance) == 36
        dt, dang, _ = errors(T_est, truth[k])
        assert dt < SPEC.cell_size and dang < 1.5, (k, dt, dang)  # 3 m rays in 5 cm cells

    # relocalize around a prior, then with none (whole map, every heading)
    T = truth[-1]
    req = pose_pb2.RelocalizeRequest(window_m=0.5, window_deg=20.0)
    req.prior.CopyFrom(codec.matrix_to_transform(perturb(T, 0.3, -0.25, np.radians(12))))
    reply = bus.call(session, relocalize, req, pose_pb2.PoseEstimate, timeout=30)
    assert errors(codec.transform_to_matrix(reply.estimate), T)[0] < SPEC.cell_size
    reply = bus.call(
        session, relocalize, pose_pb2.RelocalizeRequest(), pose_pb2.PoseEstimate, timeout=60
    )
    assert errors(codec.transform_to_matrix(reply.estimate), T)[0] < 2 * SPEC.cell_size
    # a bad window is a bad request
    req.window_deg = 400.0
    with pytest.raises(RpcError) as exc:
        bus.call(session, relocalize, req, pose_pb2.PoseEstimate, timeout=10)
    assert exc.value.code == "bad_request"
    sub.close()
    snaps.close()
    evid.close()


def test_node_with_a_map_file(tmp_path):
    occ = room_occupancy()
    grid = EvidenceGrid(SPEC)
    grid.data[:] = room_evidence(occ)
    path = tmp_path / "room.sggrid"
    grid.save(path)
    port = bus.free_port()
    node = LocalizeNode(
        NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=True)),
        LocalizeNodeConfig(map_file=str(path)),
    )
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        assert _wait(lambda: node._rpc is not None, 120)
        assert node.pyramid is not None and node.pyramid.spec == SPEC
        assert node._snapshots is None  # no snapshot subscription with a map file
        # a message that is not StereoEvidence is rejected, the node keeps running
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            pub = session.declare_publisher(keys.topic(ROBOT, "stereo", "evidence"))
            time.sleep(0.5)
            r0 = node.counters.rejected
            pub.put(b"\x01\x02garbage", encoding=bus.encoding_for(evidence_pb2.StereoEvidence))
            assert _wait(lambda: node.counters.rejected > r0)
    finally:
        node.request_stop()
        thread.join(20)


def test_rerun_recording_holds_the_stage(tmp_path):
    import subprocess

    from stereogrid.runtime import recording

    occ = room_occupancy()
    grid = EvidenceGrid(SPEC)
    grid.data[:] = room_evidence(occ)
    grid.save(tmp_path / "room.sggrid")
    path = tmp_path / "localize.rrd"
    port = bus.free_port()
    config = NodeConfig(
        robot=ROBOT,
        bus=bus.loopback(port, listen=True),
        rerun=recording.RecordingConfig(sink="file", path=str(path), recording_id="t1"),
    )
    node = LocalizeNode(
        config, LocalizeNodeConfig(map_file=str(tmp_path / "room.sggrid"), surfaces_every=1)
    )
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    model = SensorModel(focal_px=500.0, baseline_m=0.15)
    rng = np.random.default_rng(1)
    try:
        assert _wait(lambda: node._rpc is not None, 120)
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            pub = bus.Publisher(
                session, keys.topic(ROBOT, "stereo", "evidence"), evidence_pb2.StereoEvidence
            )
            # zenoh reports the match a little before its routes carry data: settle, and should
            # a put still be lost under load (one CI run never saw its second frame), send more
            assert pub.wait_for_subscribers(10, settle=0.3)
            for k in range(6):
                T = rig_pose(1.5 + 0.1 * (k % 2), 1.6, 0.6, yaw=0.3)
                pub.put(_evidence_msg(_stereo_like_frame(occ, T, T, model, rng), model, k))
                if k >= 1 and _wait(lambda: node.frames_done >= 2, 20):
                    break
            c = node.counters
            assert node.frames_done >= 2, (node.frames_done, c.received, c.dropped, c.last_error)
            pub.close()
    finally:
        node.request_stop()
        thread.join(20)
    assert recording.verify_rrd(path).returncode == 0
    printed = subprocess.run(
        [recording.rerun_cli(), "rrd", "print", str(path)], capture_output=True, text=True
    ).stdout
    for entity in (
        "/world/localize/map",
        "/world/localize/local_grid",
        "/world/localize/odometry",
        "/world/localize/corrected",
        "/world/localize/trajectory/corrected",
        "/stats/localize/score",
        "/stats/localize/score_surface/level_0",
        "/stats/localize/score_surface/level_3",
    ):
        assert f"- {entity} -" in printed, entity


def test_pairs_before_the_first_map_are_held_up_to_the_bound_then_refused():
    node = LocalizeNode(
        NodeConfig(robot=ROBOT, bus=bus.loopback(bus.free_port(), listen=True)),
        LocalizeNodeConfig(hold_before_map=2),
    )
    occ, model = room_occupancy(), SensorModel(focal_px=500.0, baseline_m=0.15)
    rng = np.random.default_rng(1)
    T = rig_pose(1.4, 1.6, 0.6, yaw=0.3)
    for k in range(3):
        node._hold(_evidence_msg(_stereo_like_frame(occ, T, T, model, rng), model, k))
    assert node.metrics["pairs_held_for_map"] == 2.0 and node.counters.rejected == 1
    assert "frame 0: no map yet after 2 pairs held" in node.counters.last_error
    assert [m.frame_index for m in node._held] == [1, 2]


def test_with_wait_for_own_map_each_pair_meets_the_map_that_holds_the_one_before():
    """Pair k is localized only once a snapshot stamped at or after pair k-1 is in (the grid has
    folded it); without one it goes on after map_wait_s, counted."""
    port = bus.free_port()
    node = LocalizeNode(
        NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=True)),
        LocalizeNodeConfig(wait_for_own_map=True, map_wait_s=1.5),
    )
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    assert _wait(lambda: node._rpc is not None, 120), "the node did not start"
    session = bus.open_session(bus.loopback(port, listen=False))
    try:
        snaps = bus.Publisher(session, keys.topic(ROBOT, "grid", "snapshot"),
                              grid_pb2.GridSnapshot, block_when_congested=True)  # fmt: skip
        evid = bus.Publisher(session, keys.topic(ROBOT, "stereo", "evidence"),
                             evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
        poses: list[int] = []
        sub = bus.Subscriber(session, keys.topic(ROBOT, "localize", "pose"), pose_pb2.PoseEstimate,
                             callback=lambda r: poses.append(r.message.header.stamp_ns))  # fmt: skip
        assert snaps.wait_for_subscribers(10) and evid.wait_for_subscribers(10)
        time.sleep(0.2)
        occ, model = room_occupancy(), SensorModel(focal_px=500.0, baseline_m=0.15)
        rng = np.random.default_rng(2)
        grid = EvidenceGrid(SPEC)
        grid.data[:] = room_evidence(occ)

        def snapshot(stamp_ns: int) -> grid_pb2.GridSnapshot:
            msg = snapshot_message(grid, map_id="room")
            msg.header.stamp_ns = stamp_ns  # the last pair the map folds in
            return msg

        truth = [rig_pose(1.4 + 0.05 * k, 1.6, 0.6, yaw=0.3) for k in range(3)]
        msgs = [_evidence_msg(_stereo_like_frame(occ, T, T, model, rng), model, k)
                for k, T in enumerate(truth)]  # fmt: skip
        stamps = [m.header.stamp_ns for m in msgs]
        snaps.put(snapshot(stamps[0]))  # the map with pair 0 in
        assert _wait(lambda: node.pyramid is not None)
        for m in msgs:
            evid.put(m)
        assert _wait(lambda: len(poses) == 2)  # pairs 0 and 1: their maps are in
        time.sleep(0.5)
        assert poses == stamps[:2] and node.metrics["pairs_waiting_for_map"] == 1.0
        snaps.put(snapshot(stamps[1]))  # pair 1 folded: pair 2 goes
        assert _wait(lambda: len(poses) == 3, 5)
        assert node.metrics.get("map_waits_timed_out", 0.0) == 0.0

        # no snapshot of pair 2 comes: pair 3 goes after map_wait_s, counted
        T = rig_pose(1.55, 1.6, 0.6, yaw=0.3)
        t0 = time.monotonic()
        evid.put(_evidence_msg(_stereo_like_frame(occ, T, T, model, rng), model, 3))
        assert _wait(lambda: len(poses) == 4, 10)
        assert time.monotonic() - t0 >= 1.4
        assert node.metrics["map_waits_timed_out"] == 1.0
        # the grid is silent: the next pair does not wait again until a snapshot comes
        t0 = time.monotonic()
        evid.put(_evidence_msg(_stereo_like_frame(occ, T, T, model, rng), model, 4))
        assert _wait(lambda: len(poses) == 5, 10)
        assert time.monotonic() - t0 < 1.0 and node.metrics["map_waits_timed_out"] == 1.0
        sub.close()
    finally:
        session.close()
        node.request_stop()
        thread.join(20)
