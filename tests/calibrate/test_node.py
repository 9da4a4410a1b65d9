"""The calibrate node over a real zenoh loopback session: the procedure, its error replies, the
latched calibration a late joiner fetches."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from stereogrid.calibrate import calibration, flatfish
from stereogrid.calibrate.config import CalibrateConfig
from stereogrid.calibrate.node import CalibrateNode
from stereogrid.messages import codec
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import calibration_pb2
from tests.calibrate.conftest import DISTANCE

ROBOT = "robot1"


@pytest.fixture
def node_on_bus(tmp_path, pair90, ff90):
    _, _, tl, _ = pair90
    initial = calibration.save(flatfish.camera_calibration(ff90, "boot"), tmp_path / "boot.yaml")
    port = bus.free_port()
    cfg = NodeConfig(
        robot=ROBOT, node_id="cal_test", bus=bus.loopback(port, listen=True), status_period_s=0.2
    )
    cc = CalibrateConfig(
        spot_spacing_m=tl.spacing_m,
        initial_calibration=str(initial),
        save_dir=str(tmp_path / "saved"),
    )
    node = CalibrateNode(cfg, cc)
    result = {}

    def run():
        try:
            result["rc"] = node.run(install_signals=False)
        except Exception as exc:
            result["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while node._procedure is None and t.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert node._procedure is not None, result.get("error")
    session = bus.open_session(bus.loopback(port, listen=False))
    from tests.conftest import wait_connected

    wait_connected(session)
    yield node, session, tmp_path
    session.close()
    node.request_stop()
    t.join(10)
    assert not t.is_alive()
    assert "error" not in result, result.get("error")


def _request(images, aims, kind="flatfish", hfov=90.0):
    req = calibration_pb2.CalibrateRequest(
        target_kind=kind, target_distance_m=DISTANCE, rectified_hfov_deg=hfov, rig_id="bench_rig"
    )
    for im in images:
        req.target_images.append(codec.image_to_msg(im))
    req.aim_points.extend(aims)
    return req


def test_procedure_calibrates_a_rig_and_publishes_it_latched(node_on_bus, pair90):
    _node, session, tmp = node_on_bus
    img_l, img_r, tl, tr = pair90
    key = keys.procedure(ROBOT, "calibrate", "calibrate")
    topic = keys.topic(ROBOT, "calibrate", "calibration")
    # the boot calibration is latched before any request
    boot = bus.fetch_latest(session, topic, calibration_pb2.StereoCalibration)
    assert boot[topic].rig_id == "boot"
    sub = bus.Subscriber(session, topic, calibration_pb2.StereoCalibration)
    time.sleep(0.2)
    reply = bus.call(
        session,
        key,
        _request([img_l, img_r], [*tl.aim, *tr.aim]),
        calibration_pb2.StereoCalibration,
        timeout=60,
    )
    assert reply.method == "flatfish" and reply.rig_id == "bench_rig"
    assert reply.left.WhichOneof("distortion") == "flatfish"
    assert abs(reply.baseline_m - 0.12) < 1e-6
    assert abs(reply.rectified.hfov_deg - 90.0) < 1e-6
    rig = msg_to_calibration(reply)
    assert abs(rig.left_model.cx - tl.camera.cx) < 0.05
    got = sub.get(timeout=5)
    assert got is not None and got.message.calibration_id == reply.calibration_id
    latest = bus.fetch_latest(session, topic, calibration_pb2.StereoCalibration)
    assert latest[topic].calibration_id == reply.calibration_id
    assert (tmp / "saved" / f"{reply.calibration_id}.yaml").exists()
    sub.close()


def test_procedure_answers_bad_requests_with_the_reason(node_on_bus, pair90):
    node, session, _ = node_on_bus
    img_l, img_r, _tl, _tr = pair90
    key = keys.procedure(ROBOT, "calibrate", "calibrate")
    with pytest.raises(bus.RpcError, match=r"image 2 is 600 × 480, image 1 is 640 × 480") as e:
        bus.call(
            session,
            key,
            _request([img_l, np.ascontiguousarray(img_r[:, :600])], [0, 0, 1, 0]),
            calibration_pb2.StereoCalibration,
            timeout=30,
        )
    assert e.value.code == "bad_request"
    with pytest.raises(bus.RpcError, match="aim_points holds 2 numbers"):
        bus.call(
            session,
            key,
            _request([img_l, img_r], [0, 0]),
            calibration_pb2.StereoCalibration,
            timeout=30,
        )
    with pytest.raises(bus.RpcError, match="target kind 'dots' is unknown"):
        bus.call(
            session,
            key,
            _request([img_l], [0, 0], kind="dots"),
            calibration_pb2.StereoCalibration,
            timeout=30,
        )
    blank = np.full((480, 640), 200, np.uint8)
    with pytest.raises(bus.RpcError, match="found 0 spots"):
        bus.call(
            session, key, _request([blank], [0, 0]), calibration_pb2.StereoCalibration, timeout=30
        )
    # still serving, and the rejections were counted
    assert node.counters.rejected >= 4
    latest = bus.fetch_latest(
        session, keys.topic(ROBOT, "calibrate", "calibration"), calibration_pb2.StereoCalibration
    )
    assert len(latest) == 1


def test_procedure_calibrates_from_chessboard_pairs(node_on_bus, data_dir):
    import cv2

    _node, session, _ = node_on_bus
    d = data_dir / "chessboard_stereo_opencv" / "images"
    images = []
    for k in ("01", "02", "03", "04", "05", "06"):
        images += [cv2.imread(str(d / f"left{k}.jpg"), 0), cv2.imread(str(d / f"right{k}.jpg"), 0)]
    req = _request(images, [], kind="chessboard", hfov=0.0)
    reply = bus.call(
        session,
        keys.procedure(ROBOT, "calibrate", "calibrate"),
        req,
        calibration_pb2.StereoCalibration,
        timeout=60,
    )
    assert reply.method == "opencv_chessboard"
    assert reply.left.WhichOneof("distortion") == "radial_tangential"
    assert 2.8 < reply.baseline_m < 3.8  # square units
    with pytest.raises(bus.RpcError, match="pairs of views"):
        bus.call(
            session,
            keys.procedure(ROBOT, "calibrate", "calibrate"),
            _request(images[:3], [], kind="chessboard"),
            calibration_pb2.StereoCalibration,
            timeout=30,
        )


def test_mount_from_the_robot_design_replaces_the_methods_own(ff90):
    from stereogrid.calibrate.errors import CalibrationError
    from stereogrid.calibrate.node import with_mount

    cal = flatfish.camera_calibration(ff90, "rig")
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    T[:3, 3] = (0.1, 0.0, 1.25)
    mounted = with_mount(cal, T.ravel().tolist())
    np.testing.assert_array_equal(mounted.rig.T_rig_left, T)
    assert mounted.rig.fx == cal.rig.fx and mounted.rig.calibration_id == cal.rig.calibration_id
    assert with_mount(cal, []) is cal  # none given: the method's own
    with pytest.raises(CalibrationError, match="16 finite numbers"):
        with_mount(cal, [1.0, 0.0])
    sheared = T.copy()
    sheared[0, 1] = 0.5
    with pytest.raises(CalibrationError, match="not a rigid transform"):
        with_mount(cal, sheared.ravel().tolist())
