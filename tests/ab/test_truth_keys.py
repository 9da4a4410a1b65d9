"""A sim run's log carries its truth: the camera node with truth_topics puts each frame's true
pose beside its odometry on camera/truth_pose and the run's truth grid, latched, on
camera/truth_grid; a recorder on a real loopback bus writes them to MCAP, and the file alone gives
back the exact masks of Scene.ground_truth_grid for the run's frames."""

from __future__ import annotations

import threading
import time

import numpy as np

from stereogrid.camera import open_source
from stereogrid.camera.config import CameraConfig
from stereogrid.camera.node import CameraNode
from stereogrid.camera.truth import truth_masks
from stereogrid.geometry import GridSpec
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.recorder import RecorderNode
from stereogrid.recorder.config import RecorderConfig
from stereogrid.runtime import bus, keys
from stereogrid.runtime.mcap_log import read_bus_log
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import grid_pb2, pose_pb2

ROBOT = "truthbot"
SPEC = GridSpec((0.0, 0.0, 0.0), 0.09375, (64, 64, 22))


def _thread(node):
    t = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    t.start()
    return t


def test_a_recorded_sim_run_carries_its_truth_poses_and_grid(tmp_path):
    port = bus.free_port()
    router = bus.open_session(bus.loopback(port, listen=True))
    log = tmp_path / "run.mcap"
    try:
        rec = RecorderNode(NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=False)),
                           RecorderConfig(output=str(log), flush_period_s=0.2))  # fmt: skip
        rec_t = _thread(rec)
        time.sleep(1.0)
        src = open_source("sim:office", frames=3, width=320, height=240)
        camera = CameraNode(
            NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=False)),
            CameraConfig(source="sim:office", rate_hz=0, count=3, wait_for_subscriber_s=10,
                         settle_s=0.5, truth_topics=True, truth_grid_cell_m=SPEC.cell_size,
                         truth_grid_origin=SPEC.origin, truth_grid_dims=SPEC.dims),
            source=src,
        )  # fmt: skip
        cam_t = _thread(camera)
        cam_t.join(120)
        assert not cam_t.is_alive(), "the camera did not finish its 3 frames"
        time.sleep(1.0)
        rec.request_stop()
        rec_t.join(20)
    finally:
        router.close()

    messages = list(read_bus_log(log))
    grids = [m for m in messages if m.key == keys.topic(ROBOT, "camera", "truth_grid")]
    poses = [m for m in messages if m.key == keys.topic(ROBOT, "camera", "truth_pose")]
    assert grids, "no truth grid in the log"
    assert {m.schema for m in grids} == {"stereogrid.v1.GridSnapshot"}
    snap = msg_to_snapshot(grid_pb2.GridSnapshot.FromString(grids[-1].payload))
    assert snap.spec == SPEC and snap.map_id == "truth"
    occ, free, vis = truth_masks(snap.evidence)
    want = src.scene.ground_truth_grid(SPEC.origin, SPEC.cell_size, SPEC.dims,
                                       poses=src.poses_truth[:3])  # fmt: skip
    for got, exact, name in zip(
        (occ, free, vis), want, ("occupied", "free", "visible"), strict=True
    ):
        assert np.array_equal(got, exact), name
    assert vis.sum() > 1000 and free.sum() > 1000 and (occ & vis).sum() > 100

    assert len(poses) == 3, [m.key for m in messages][:20]
    for i, m in enumerate(poses):
        est = msg_to_pose_estimate(pose_pb2.PoseEstimate.FromString(m.payload))
        pair = src[i]
        assert est.stamp_ns == pair.stamp_ns
        assert np.allclose(est.estimate, pair.T_world_rig_truth)
        assert np.allclose(est.prior, pair.T_world_rig)
        # the sim's placement error: odometry and truth differ
        assert not np.allclose(est.prior, est.estimate)
