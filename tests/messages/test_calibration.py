"""StereoCalibration ⇄ StereoRig: every lens model and both kinds of rig come back as they went out
(to the quaternions' rounding), and what a message lacks or holds wrong is said."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry import (
    CameraModel,
    StereoRig,
    camera_in_rig,
    fisheye,
    pinhole,
    raw_rig,
    rot_y,
    transform,
)
from stereogrid.messages import codec
from stereogrid.messages.calibration import (
    calibration_to_msg,
    camera_model_to_msg,
    msg_to_calibration,
    msg_to_camera_model,
)
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import calibration_pb2

T_LEFT_RIGHT = transform(rot_y(0.02), (0.12, 0.003, -0.001))

LENSES = [
    pinhole(160, 120, 70.0),
    CameraModel(160, 120, 115.0, 116.0, 81.0, 59.0, "radtan", (-0.28, 0.07, 2e-4, 2e-5)),
    CameraModel(160, 120, 115.0, 116.0, 81.0, 59.0, "radtan", (-0.2, 0.03, 1e-4, 0.0, 0.01)),
    CameraModel(160, 120, 115.0, 116.0, 81.0, 59.0, "radtan", (0.1, 0, 0, 0, 0, 0.02, 0, 0)),
    fisheye(160, 120, 110.0, "equidistant"),
    fisheye(160, 120, 100.0, "polynomial"),  # flatfish, with its own max angle
    CameraModel(160, 120, 100.0, 104.0, 80.0, 60.0, "flatfish", (1.0, -1e-4), roll=0.01),
]


def _wire(msg):
    return codec.decode(calibration_pb2.StereoCalibration, codec.encode(msg))


@pytest.mark.parametrize("lens", LENSES, ids=lambda m: m.model)
def test_camera_models_round_trip(lens):
    back = msg_to_camera_model(camera_model_to_msg(lens))
    assert back == lens  # plain float64 fields: exact


@pytest.mark.parametrize("lens", LENSES, ids=lambda m: m.model)
def test_a_raw_rig_round_trips(lens):
    rig = raw_rig(lens, lens, T_LEFT_RIGHT, hfov_deg=60.0, rig_id="r", method="test")
    rig = StereoRig(**{**rig.__dict__, "T_rig_left": camera_in_rig(0.2), "vertical_shift_px": 0.4})
    back = msg_to_calibration(_wire(calibration_to_msg(rig, header=codec.header(5, 0, "rig"))))
    assert not back.rectified
    assert back.left_model == rig.left_model and back.right_model == rig.right_model
    for name in ("width", "height", "fx", "fy", "cx", "cy", "baseline_m", "vertical_shift_px"):
        assert getattr(back, name) == getattr(rig, name), name
    assert (back.rig_id, back.calibration_id, back.method) == ("r", "r_test", "test")
    # rotations travel as quaternions: equal to their rounding
    for name in ("T_rig_left", "T_left_right", "R_rect_left", "R_rect_right"):
        np.testing.assert_allclose(getattr(back, name), getattr(rig, name), atol=1e-12)


def test_a_rectified_rig_round_trips_with_its_shift_once():
    rig = StereoRig(320, 240, 250.0, 250.0, 159.5, 119.5, 0.1, vertical_shift_px=0.75, rig_id="a")
    msg = calibration_to_msg(rig, method="kitti_import")
    assert msg.method == "kitti_import" and msg.right.cy == 119.5 + 0.75  # the shift in its cy
    back = msg_to_calibration(_wire(msg))
    assert back.rectified and back.vertical_shift_px == 0.75 and back.baseline_m == 0.1
    np.testing.assert_allclose(back.T_rig_left, rig.T_rig_left, atol=1e-12)
    # the same rig with the right model's cy left as the left one's: rectified too
    msg.right.cy = msg.left.cy
    assert msg_to_calibration(msg).rectified
    # what a sender may leave out: the mount (identity), the raw models (rectified)
    bare = calibration_pb2.StereoCalibration(baseline_m=0.1)
    bare.rectified.CopyFrom(msg.rectified)
    back = msg_to_calibration(bare)
    assert back.rectified and np.array_equal(back.T_rig_left, np.eye(4))
    # a rectified rig needs no t_left_right, but one sent broken is refused, not ignored
    # (found by `stereogrid fuzz stereo`)
    msg.t_left_right.rotation.w = 2.0
    with pytest.raises(MessageError, match="t_left_right: rotation quaternion has norm"):
        msg_to_calibration(msg)


def test_a_raw_message_without_rotations_or_pose_derives_them():
    msg = calibration_pb2.StereoCalibration(baseline_m=0.1)
    msg.rectified.CopyFrom(
        calibration_pb2.RectifiedGeometry(width=160, height=120, fx=100, fy=100, cx=80, cy=60)
    )
    msg.left.CopyFrom(camera_model_to_msg(LENSES[1]))
    msg.right.CopyFrom(camera_model_to_msg(LENSES[1]))
    rig = msg_to_calibration(msg)
    assert not rig.rectified and np.array_equal(rig.R_rect_left, np.eye(3))
    np.testing.assert_array_equal(rig.T_left_right[:3, 3], (0.1, 0.0, 0.0))


def test_an_uncalibrated_rig_travels_as_unknown():
    nan = math.nan
    rig = StereoRig(434, 383, nan, nan, 216.5, 191.0, nan, rig_id="venus")
    msg = calibration_to_msg(rig)
    assert msg.rectified.fx == 0.0 and msg.baseline_m == 0.0  # unknown travels as 0
    back = msg_to_calibration(msg)
    assert back.rectified and not back.metric and math.isnan(back.fx)
    assert math.isnan(back.baseline_m) and (back.width, back.height) == (434, 383)


def test_what_is_wrong_is_said():
    good = calibration_to_msg(raw_rig(LENSES[1], LENSES[1], T_LEFT_RIGHT, hfov_deg=60.0))
    with pytest.raises(MessageError, match="rectified geometry is missing"):
        msg_to_calibration(calibration_pb2.StereoCalibration())
    bad = _wire(good)
    bad.vertical_shift_px = 17.0
    with pytest.raises(MessageError, match=r"vertical_shift_px 17\.0 is outside"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.rectified.r_rectleft_left.w = 3.0
    with pytest.raises(MessageError, match="r_rectleft_left has norm"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.t_rig_left.rotation.w = 5.0
    with pytest.raises(MessageError, match="t_rig_left: rotation quaternion has norm"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.rectified.fx = 0.0
    with pytest.raises(MessageError, match="raw rig needs its rectified focal lengths"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.left.omnidirectional.c = 1.0
    with pytest.raises(MessageError, match=r"left camera: .*omnidirectional.* not supported"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.right.radial_tangential.coefficients.append(0.1)  # 5 -> 6 coefficients
    bad.right.radial_tangential.coefficients.append(0.1)
    with pytest.raises(MessageError, match="right camera: radtan takes 4, 5 or 8 parameters"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.left.fx = -1.0
    with pytest.raises(MessageError, match="focal lengths must be positive"):
        msg_to_calibration(bad)
    bad = _wire(good)
    bad.rectified.cx = math.inf
    with pytest.raises(MessageError, match="cx is inf"):
        msg_to_calibration(bad)
