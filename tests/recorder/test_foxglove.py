"""Foxglove's views of our messages: each view's content against the message it came from, a log
exported with them read back through the schemas it carries, `rerun mcap check`, and the recorder
writing them live."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from stereogrid.geometry import GridSpec, StereoRig
from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg
from stereogrid.messages.evidence import evidence_to_msg
from stereogrid.messages.frame import stereo_frame_to_msg
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.messages.pose import pose_estimate_to_msg
from stereogrid.recorder import foxglove
from stereogrid.recorder.export import check_log, export_foxglove
from stereogrid.runtime import bus, keys
from stereogrid.runtime.mcap_log import BusLogWriter, read_bus_log
from stereogrid.v1 import geometry_pb2, planner_pb2
from tests.conftest import SHARED_DATA, wait_until
from tests.recorder.test_record_replay import start_recorder, stop_recorder

KITTI = SHARED_DATA / "kitti_odom_a"
STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def _kitti_pair() -> tuple[np.ndarray, np.ndarray]:
    left = sorted((KITTI / "image_0").glob("*.png"))
    right = sorted((KITTI / "image_1").glob("*.png"))
    if not left or not right:
        pytest.fail(f"no KITTI images under {KITTI} (image_0/, image_1/): the test needs them")
    return cv2.imread(str(left[0]), cv2.IMREAD_GRAYSCALE), cv2.imread(str(right[0]), 0)


def _pose(x, y, z, yaw) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = x, y, z
    return T


def _messages(stamp: int = 1_000_000_000):
    """One of each message with a view, from a real KITTI pair and a small grid."""
    rng = np.random.default_rng(3)
    left, right = _kitti_pair()
    h = codec.header(stamp, 0, "world", "test/0")
    T = _pose(1.0, 2.0, 0.3, 0.4)
    frame = stereo_frame_to_msg(left, right, header=h, T_world_rig=T, frame_index=4)
    n = 500
    ends = rng.uniform(-2, 2, (n, 3))
    ev = evidence_to_msg(np.zeros(3), np.array([0.1, 0, 0]), ends, rng.uniform(0, 1, n),
                         rng.uniform(1, 60, n), header=h, T_world_rig=T)  # fmt: skip
    spec = GridSpec((-1.0, -1.0, 0.0), 0.1, (20, 20, 10))
    evidence = np.zeros(spec.dims, np.int16)
    evidence[3, 4, 5], evidence[10, 11, 2], evidence[0, 0, 0] = 400, 200, -300
    snap = snapshot_to_msg(spec, evidence, evidence_scale=100.0, header=h, updates=2)
    pose = pose_estimate_to_msg(T, T, header=h, score=0.5, frame_index=4)
    plan = planner_pb2.Plan(found=True, length_m=2.0)
    plan.header.CopyFrom(h)
    plan.poses.extend(geometry_pb2.Pose2(x=0.5 * i, y=0.1 * i, yaw=0.2) for i in range(5))
    rig = StereoRig(left.shape[1], left.shape[0], 718.9, 718.9, 607.2, 185.2, 0.54)
    calibration = calibration_to_msg(rig, header=h)
    k = lambda s, o: keys.topic("robot1", s, o)  # noqa: E731
    return {
        k("camera", "calibration"): calibration,
        k("camera", "frames"): frame,
        k("stereo", "evidence"): ev,
        k("grid", "snapshot"): snap,
        k("localize", "pose"): pose,
        k("navigator", "plan"): plan,
    }, (left, right, T, ends, spec, evidence)


def _cloud_points(cloud: PointCloud) -> np.ndarray:
    assert [f.name for f in cloud.fields][:3] == ["x", "y", "z"] and cloud.point_stride == 16
    return np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 4)


def test_each_view_holds_what_its_message_holds():
    msgs, (left, right, _, ends, spec, _) = _messages()
    views = {}
    for key, msg in msgs.items():
        for topic, view in foxglove.views(key, codec.schema_name(msg), codec.encode(msg)):
            views.setdefault(topic, []).append(view)
    img = views["/robot1/camera/frames/left"][0]
    assert (img.width, img.height, img.encoding, img.step) == (left.shape[1], left.shape[0],
                                                                "mono8", left.shape[1])  # fmt: skip
    assert np.array_equal(np.frombuffer(img.data, np.uint8).reshape(left.shape), left)
    assert views["/robot1/camera/frames/right"][0].data == right.tobytes()
    assert img.timestamp.seconds == 1 and img.timestamp.nanos == 0
    cloud = _cloud_points(views["/robot1/stereo/evidence"][0])
    np.testing.assert_allclose(cloud[:, :3], ends, atol=1e-5)
    occupied = _cloud_points(views["/robot1/grid/snapshot"][0])
    # p >= 0.7 is log-odds >= 0.847, 84.7 units: the cells of 400 and 200, not of -300
    np.testing.assert_allclose(
        np.sort(occupied[:, :3], axis=0),
        np.sort(spec.cell_to_world(np.array([[3, 4, 5], [10, 11, 2]])), axis=0), atol=1e-6,
    )  # fmt: skip
    np.testing.assert_allclose(np.sort(occupied[:, 3]), [2.0, 4.0])
    pose = views["/robot1/localize/pose"][0].pose
    assert (pose.position.x, pose.position.y, pose.position.z) == pytest.approx((1.0, 2.0, 0.3))
    assert pose.orientation.z == pytest.approx(math.sin(0.2)) and pose.orientation.w == (
        pytest.approx(math.cos(0.2))
    )
    tf = [t for m in views["/tf"] for t in m.transforms]
    assert {t.child_frame_id for t in tf if t.parent_frame_id == "world"} == {"rig_odometry", "rig"}
    cal = views["/robot1/camera/calibration/right"][0]
    assert (cal.width, cal.height, cal.frame_id) == (left.shape[1], left.shape[0], "right")
    assert cal.K[0] == pytest.approx(718.9) and cal.P[3] == pytest.approx(-718.9 * 0.54)
    cameras = {(t.parent_frame_id, t.child_frame_id): t for m in views["/tf"] for t in m.transforms}
    assert cameras[("left", "right")].translation.x == pytest.approx(0.54)
    assert ("rig_odometry", "left") in cameras
    path = views["/robot1/navigator/plan"][0].poses
    assert [p.position.x for p in path] == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    line = views["/robot1/navigator/plan/scene"][0].entities[0].lines[0]
    assert len(line.points) == 5 and line.color.g > line.color.r  # found: green


def test_messages_without_a_view_or_that_do_not_validate():
    status = keys.topic("robot1", "grid", "status")
    assert foxglove.views(status, "stereogrid.v1.NodeStatus", b"") == []
    with pytest.raises(codec.MessageError):
        foxglove.views(keys.topic("robot1", "stereo", "evidence"), "stereogrid.v1.StereoEvidence",
                       b"\xff\x00garbage")  # fmt: skip


def _write_log(path: Path) -> int:
    msgs, _ = _messages()
    written = 0
    with BusLogWriter(path) as w:
        for i in range(3):
            for key, msg in msgs.items():
                t = 1_000_000_000 + i * 100_000_000
                w.write(key, codec.schema_name(msg), codec.encode(msg), t, t)
                written += 1
        bad = b"\x0a\x03abc\xff"  # a record that does not decode: kept, with no view
        w.write(keys.topic("robot1", "stereo", "evidence"), "stereogrid.v1.StereoEvidence", bad,
                2_000_000_000, 2_000_000_000)  # fmt: skip
    return written + 1


def test_an_exported_log_reads_back_through_its_own_schemas(tmp_path):
    src, dst = tmp_path / "bus.mcap", tmp_path / "foxglove.mcap"
    n = _write_log(src)
    result = export_foxglove(src, dst)
    assert result.messages_in == n
    assert sum(result.skipped.values()) == 1  # the record that does not decode
    # 3 x (2 calibrations + tf, 2 images + tf, a cloud, a cloud, a pose + tf, a path + a scene)
    assert result.views_out == 3 * 12
    rows = {r.topic: r for r in check_log(dst)}
    evidence = rows.pop("sg/@v1/robot1/stereo/evidence")
    assert (evidence.messages, evidence.decoded) == (4, 3)  # the bad record, copied, is found
    assert all(r.decoded == r.messages for r in rows.values()), rows
    rows["sg/@v1/robot1/stereo/evidence"] = evidence
    expect = {
        "/robot1/camera/frames/left": ("foxglove.RawImage", 3),
        "/robot1/stereo/evidence": ("foxglove.PointCloud", 3),
        "/robot1/grid/snapshot": ("foxglove.PointCloud", 3),
        "/robot1/localize/pose": ("foxglove.PoseInFrame", 3),
        "/robot1/navigator/plan": ("foxglove.PosesInFrame", 3),
        "/robot1/navigator/plan/scene": ("foxglove.SceneUpdate", 3),
        "/tf": ("foxglove.FrameTransforms", 9),
        "/robot1/camera/calibration/left": ("foxglove.CameraCalibration", 3),
        "sg/@v1/robot1/stereo/evidence": ("stereogrid.v1.StereoEvidence", 4),
    }
    for topic, (schema, count) in expect.items():
        assert (rows[topic].schema, rows[topic].messages) == (schema, count), topic
    # ours, unchanged and in order, is all that replay and scoring read
    ours = list(read_bus_log(dst))
    assert [m.payload for m in ours] == [m.payload for m in read_bus_log(src)]
    assert len(list(read_bus_log(dst, include_views=True))) == n + 36
    check = subprocess.run([str(Path(sys.executable).with_name("rerun")), "mcap", "check", str(dst)],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert check.returncode == 0, check.stdout + check.stderr
    assert "/robot1/grid/snapshot" in check.stdout


def test_the_export_command_prints_every_channel_and_refuses_bad_paths(tmp_path):
    src = tmp_path / "bus.mcap"
    _write_log(src)
    out = subprocess.run([STEREOGRID, "export-foxglove", str(src), str(tmp_path / "f.mcap"),
                          "--views-only"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "foxglove.PointCloud" in out.stdout and "sg/@v1/" not in out.stdout
    missing = subprocess.run([STEREOGRID, "export-foxglove", str(tmp_path / "none.mcap"),
                              str(tmp_path / "g.mcap")], capture_output=True, text=True)  # fmt: skip
    assert missing.returncode == 2 and "Traceback" not in missing.stderr
    assert "is not a file" in missing.stderr
    with pytest.raises(ValueError, match="another file"):
        export_foxglove(src, src)


@pytest.mark.timeout(120)
def test_the_recorder_writes_the_views_live(tmp_path):
    port = bus.free_port()
    path = tmp_path / "live.mcap"
    rec = start_recorder(port, path, extra=["--set", "foxglove=true"])
    msgs, _ = _messages()
    with bus.open_session(bus.loopback(port, listen=False)) as s:
        pubs = {
            k: s.declare_publisher(k, encoding=bus.encoding_for(type(m))) for k, m in msgs.items()
        }
        # every key routed to the recorder before its one put (a put before that is lost)
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), timeout=30)
        time.sleep(0.5)
        for k, m in msgs.items():
            pubs[k].put(codec.encode(m))

        def views_in():
            try:
                return len(list(read_bus_log(path, include_views=True)))
            except FileNotFoundError:
                return 0

        wait_until(lambda: views_in() >= len(msgs) + 12, timeout=30)
    assert stop_recorder(rec) == 0
    rows = {r.topic: r for r in check_log(path)}
    assert set(msgs) <= set(rows), sorted(set(msgs) - set(rows))  # every message recorded
    assert rows["/robot1/grid/snapshot"].schema == "foxglove.PointCloud"
    assert all(r.decoded == r.messages for r in rows.values()), rows
