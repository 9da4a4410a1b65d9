"""The stereo rig (rectified geometry, raw lenses) and its rectification maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid import geometry as g
from stereogrid.geometry import CameraModel, StereoRig, fisheye, pinhole, rectify
from stereogrid.geometry.rectify import raw_rig, rectify_maps, rig_from_rectification


def test_rig_frames_and_validation():
    T = g.camera_in_rig(math.radians(14))
    rig = StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, T_rig_left=T)
    np.testing.assert_allclose(rig.T_rig_right[:3, 3], 0.156 * T[:3, 0])
    assert rig.metric and rig.hfov_deg == pytest.approx(60.0, abs=0.05)
    assert rig.disparity_for_depth(2.0) == pytest.approx(554.0 * 0.156 / 2.0)
    np.testing.assert_allclose(rig.depth_for_disparity([554.0 * 0.156, 0.0]), [1.0, np.inf])
    with pytest.raises(ValueError, match="rigid"):
        StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, T_rig_left=np.ones((4, 4)))
    with pytest.raises(ValueError, match="left_model"):
        StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, rectified=False)
    with pytest.raises(ValueError, match=r"fx is -1\.0; it must be positive"):
        StereoRig(640, 480, -1.0, 554.0, 319.5, 239.5, 0.156)
    with pytest.raises(ValueError, match="cy is nan; it must be finite"):
        StereoRig(640, 480, 554.0, 554.0, 319.5, math.nan, 0.156)
    with pytest.raises(ValueError, match="empty"):
        StereoRig(0, 480, 554.0, 554.0, 319.5, 239.5, 0.156)
    # unknown focal length and baseline (an uncalibrated source), or one camera: not metric
    for fx, b in ((math.nan, math.nan), (554.0, 0.0)):
        rig = StereoRig(640, 480, fx, fx, 319.5, 239.5, b, rig_id="mb")
        assert not rig.metric
        with pytest.raises(ValueError, match="rig mb has no focal length or no baseline"):
            rig.check_metric("triangulation")


def test_a_raw_rig_rectifies_by_rotation_with_the_baseline_along_x():
    lens = fisheye(320, 240, 110.0)
    R = g.rot_y(math.radians(3)) @ g.rot_x(math.radians(-2))
    T_left_right = g.transform(R, (0.12, 0.004, -0.003))
    rig = raw_rig(lens, lens, T_left_right, hfov_deg=80.0, rig_id="r", method="m")
    assert not rig.rectified and not rig.images_rectified
    assert rig.calibration_id == "r_m" and rig.hfov_deg == pytest.approx(80.0)
    assert rig.baseline_m == pytest.approx(np.linalg.norm([0.12, 0.004, -0.003]))
    # the right camera's centre lies on the rectified x axis; both rectified frames are one
    c = rig.R_rect_left @ T_left_right[:3, 3]
    np.testing.assert_allclose(c, [rig.baseline_m, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rig.R_rect_left, rig.R_rect_right @ R.T, atol=1e-12)
    # from the rotations alone, T_left_right follows
    again = rig_from_rectification(
        lens, lens, rig.R_rect_left, rig.R_rect_right, rig.rectified_camera(), rig.baseline_m
    )
    np.testing.assert_allclose(again.T_left_right, T_left_right, atol=1e-12)
    with pytest.raises(ValueError, match="cameras must match"):
        raw_rig(lens, pinhole(160, 120, 60), T_left_right)
    with pytest.raises(ValueError, match="zero baseline"):
        raw_rig(lens, lens, np.eye(4))


def _rig(left, right, R_left=None, R_right=None, shift=0.0, rect=None):
    R_left = np.eye(3) if R_left is None else R_left
    R_right = np.eye(3) if R_right is None else R_right
    rect = rect or pinhole(left.width, left.height, 70.0)
    return rig_from_rectification(left, right, R_left, R_right, rect, 0.1, vertical_shift_px=shift)


@pytest.mark.parametrize(
    "lens",
    [
        CameraModel(320, 240, 230.0, 231.0, 161.0, 119.0, "radtan", (-0.28, 0.07, 2e-4, 2e-5)),
        CameraModel(320, 240, 230.0, 231.0, 161.0, 119.0, "radtan", (-0.2, 0.03, 1e-4, 0, 0.01)),
        fisheye(320, 240, 110.0, "equidistant"),
        pinhole(320, 240, 75.0),
    ],
    ids=["radtan4", "radtan5", "equidistant", "pinhole"],
)
def test_opencvs_maps_are_the_lens_models_own(lens):
    """rectify_maps takes OpenCV's builder for the models it has: the same maps as projecting
    each rectified ray through the lens model (within 0.02 px; valid pixels agree but for the
    raw image's edge)."""
    R = g.rot_y(math.radians(4)) @ g.rot_z(math.radians(1))
    rig = _rig(lens, lens, R, R.T)
    got = rectify_maps(rig)
    for side, (R_side, (mx, my)) in enumerate(((R, got[:2]), (R.T, got[2:]))):
        wx, wy = rectify._lens_map(lens, R_side, rig.rectified_camera())
        both = (mx >= 0) & (wx >= 0)
        assert both.mean() > 0.8, side
        assert np.abs(mx[both] - wx[both]).max() < 0.02
        assert np.abs(my[both] - wy[both]).max() < 0.02
        assert ((mx >= 0) != (wx >= 0)).mean() < 0.01


def test_the_maps_take_out_the_vertical_shift():
    """The right maps sample the rectified right view vertical_shift_px rows lower, for a
    rectified rig (the identity plus the shift) and a raw one alike."""
    cam = pinhole(64, 48, 60.0)
    shift = 0.75
    rect = StereoRig(64, 48, cam.fx, cam.fy, cam.cx, cam.cy, 0.1, vertical_shift_px=shift)
    lx, ly, rx, ry = rectify_maps(rect)
    v = np.arange(48, dtype=np.float32)[:, None]
    np.testing.assert_array_equal(ly, np.broadcast_to(v, ly.shape))
    np.testing.assert_array_equal(ry, np.broadcast_to(v + shift, ry.shape))
    np.testing.assert_array_equal(rx, lx)
    raw = _rig(cam, cam, shift=shift, rect=cam)  # raw cameras that are the rectified pinholes
    assert raw.images_rectified
    got = rectify_maps(raw)
    inside = got[3] >= 0
    assert inside[:-2].all() and not inside[-1].any()  # the last row's source lies below
    np.testing.assert_allclose(got[3][inside], ry[inside], atol=1e-4)
    np.testing.assert_allclose(got[1], ly, atol=1e-4)


def test_flatfish_maps_point_where_the_lens_sees_the_rectified_rays():
    lens = fisheye(320, 240, 120.0, "polynomial")
    assert lens.model == "flatfish"
    R = g.rot_x(math.radians(5))
    rig = _rig(lens, lens, R, R)
    lx, ly, _, _ = rectify_maps(rig)
    rect = rig.rectified_camera()
    for u, v in ((0, 0), (160, 120), (319, 239), (50, 200)):
        ray, _ = rect.unproject(np.array([[u, v]], float))
        px, ok = lens.project(ray @ R)
        assert ok[0]
        np.testing.assert_allclose([lx[v, u], ly[v, u]], px[0], atol=1e-3)
