"""Camera models: projection and unprojection agree, fields of view, the raw/rectified rig types."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.camera import CameraModel, StereoRig, fisheye, geometry, pinhole


def _round_trip(model: CameraModel, step: int = 7):
    uv = model.pixel_grid()[::step, ::step].reshape(-1, 2)
    rays, ok = model.unproject(uv)
    assert ok.mean() > 0.9
    back, ok2 = model.project(rays[ok])
    assert ok2.all()
    np.testing.assert_allclose(back, uv[ok], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    "model",
    [
        pinhole(64, 48, 60),
        CameraModel(
            752,
            480,
            458.654,
            457.296,
            367.215,
            248.375,
            "radtan",
            (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
        ),
        CameraModel(
            752,
            480,
            366.163,
            365.631,
            380.573,
            225.95,
            "equidistant",
            (-0.020476, -0.007108, 0.002181, -0.001192),
        ),
        fisheye(160, 120, 100, "equidistant"),
        fisheye(160, 120, 120, "polynomial"),
        CameraModel(100, 80, 60.0, 63.0, 50.2, 39.7, "flatfish", (1.0, -1e-4, 2e-7), roll=0.05),
    ],
    ids=[
        "pinhole",
        "radtan_euroc",
        "kb_mynteye",
        "equidistant_100",
        "polynomial_120",
        "flatfish_roll",
    ],
)
def test_unproject_then_project_returns_the_pixel(model):
    _round_trip(model)


def test_pinhole_and_fisheye_fields_of_view():
    assert pinhole(640, 480, 60).hfov_deg == pytest.approx(60.0, abs=1e-9)
    assert pinhole(640, 480, 60).fx == pytest.approx(320 / math.tan(math.radians(30)))
    for hfov in (60, 90, 120):
        assert fisheye(640, 480, hfov, "equidistant").hfov_deg == pytest.approx(hfov, abs=0.01)
        assert fisheye(640, 480, hfov, "polynomial").hfov_deg == pytest.approx(hfov, abs=1.0)


def test_points_behind_or_beyond_the_lens_are_not_imaged():
    cam = pinhole(64, 48, 60)
    uv, ok = cam.project(np.array([[0, 0, -1.0], [0, 0, 0.0], [1, 0, 1.0], [np.nan, 0, 1]]))
    assert not ok[0] and not ok[1] and ok[2] and not ok[3]
    assert np.isnan(uv[0]).all()
    fe = fisheye(64, 48, 100, "equidistant")
    _, ok = fe.project(
        np.array([[1.0, 0, -0.1]])
    )  # 95 degrees off axis, inside its 100 degree limit
    assert ok[0]
    _, ok = fe.project(np.array([[0.1, 0, -1.0]]))  # 174 degrees: beyond
    assert not ok[0]


def test_bad_models_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="unknown"):
        CameraModel(10, 10, 5, 5, 5, 5, "cubist")
    with pytest.raises(ValueError, match="4 parameters"):
        CameraModel(10, 10, 5, 5, 5, 5, "equidistant", (0.1,))
    with pytest.raises(ValueError, match="positive"):
        CameraModel(10, 10, -5, 5, 5, 5)
    with pytest.raises(ValueError, match="finite"):
        CameraModel(10, 10, 5, 5, np.nan, 5)
    with pytest.raises(ValueError, match="empty"):
        CameraModel(0, 10, 5, 5, 5, 5)
    with pytest.raises(ValueError, match="field of view"):
        pinhole(10, 10, 180)


def test_scaled_model_keeps_pixel_geometry():
    for cam in (pinhole(64, 48, 60), fisheye(64, 48, 110, "polynomial")):
        half = cam.scaled(0.5)
        P = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [-0.5, 0.3, 1.0]])
        a, _ = cam.project(P)
        b, _ = half.project(P)
        np.testing.assert_allclose((b + 0.5) * 2 - 0.5, a, atol=1e-6)


def test_rig_frames_and_validation():
    T = geometry.camera_in_rig(math.radians(14))
    # the optical axis (camera z) points forward and 14 degrees down in the rig
    z_axis = T[:3, 2]
    assert z_axis[0] > 0 and z_axis[2] == pytest.approx(-math.sin(math.radians(14)))
    # camera x (right) is rig -y
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)
    rig = StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, T_rig_left=T)
    np.testing.assert_allclose(rig.T_rig_right[:3, 3], 0.156 * T[:3, 0])
    assert rig.metric and rig.hfov_deg == pytest.approx(60.0, abs=0.05)
    with pytest.raises(ValueError, match="rigid"):
        StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, T_rig_left=np.ones((4, 4)))
    with pytest.raises(ValueError, match="left_model"):
        StereoRig(640, 480, 554.0, 554.0, 319.5, 239.5, 0.156, rectified=False)
