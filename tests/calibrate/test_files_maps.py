"""The calibration file (versioned, human-readable, round trip) and the rectification maps
(float and fixed-point, cached in memory and on disk)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from stereogrid.calibrate import CalibrationError, calibration, flatfish, maps
from stereogrid.geometry import fisheye, pinhole, rectify
from tests.calibrate.conftest import AIM, DISTANCE


@pytest.fixture(scope="module")
def cal90(ff90):
    return flatfish.camera_calibration(ff90)


def test_file_round_trip_keeps_the_geometry(cal90, tmp_path):
    p = calibration.save(cal90, tmp_path / "cam.yaml")
    text = p.read_text()
    assert text.startswith("# stereogrid calibration file")
    assert "model flatfish" in text  # documented in the file itself
    d = yaml.safe_load(text)
    assert d["format"] == "stereogrid-calibration" and d["version"] == 1
    assert d["details"]["camera"]["aim_spacings"] == list(AIM)
    back = calibration.load(p)
    assert back.method == "flatfish"
    a, b = cal90.rig, back.rig
    # the file stores what the rig holds (radians, repr floats): it reads back to the last bit
    assert a.left_model == b.left_model and a.right_model == b.right_model
    np.testing.assert_array_equal(a.R_rect_left, b.R_rect_left)
    np.testing.assert_array_equal(a.T_left_right, b.T_left_right)
    stored = {k: v for k, v in calibration.to_dict(cal90).items() if k != "created"}
    assert {k: v for k, v in calibration.to_dict(back).items() if k != "created"} == stored
    assert maps.map_key(a) == maps.map_key(b)
    pts = np.array([[10.0, 20.0], [320.0, 240.0], [600.0, 450.0]])
    np.testing.assert_allclose(a.left_model.unproject(pts)[0], b.left_model.unproject(pts)[0])


def test_file_errors(tmp_path, cal90):
    with pytest.raises(CalibrationError, match="missing"):
        calibration.load(tmp_path / "nope.yaml")
    p = calibration.save(cal90, tmp_path / "c.yaml")
    d = yaml.safe_load(p.read_text())
    d["version"] = 7
    (tmp_path / "v.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(CalibrationError, match="version 7 is not supported"):
        calibration.load(tmp_path / "v.yaml")
    del d["left"]
    d["version"] = 1
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(CalibrationError, match="missing or malformed field"):
        calibration.load(tmp_path / "m.yaml")
    (tmp_path / "x.yaml").write_text("just: words\n")
    with pytest.raises(CalibrationError, match="not a stereogrid-calibration file"):
        calibration.load(tmp_path / "x.yaml")


def test_maps_are_cached_in_memory_and_on_disk(cal90, tmp_path):
    maps._CACHE.clear()
    m1 = maps.rectification_maps(cal90, cache_dir=tmp_path)
    assert maps.rectification_maps(cal90) is m1
    files = list(tmp_path.glob("maps_*.npz"))
    assert len(files) == 1
    maps._CACHE.clear()
    m2 = maps.rectification_maps(cal90, cache_dir=tmp_path)
    assert m2 is not m1
    np.testing.assert_array_equal(m2.left_x, m1.left_x)
    np.testing.assert_array_equal(m2.left_fixed[0], m1.left_fixed[0])


def test_fixed_point_maps_agree_with_float_maps(cal90, target90):
    img, _ = target90
    m = maps.rectification_maps(cal90)
    assert m.left_fixed[0].dtype == np.int16 and m.left_fixed[0].shape == (480, 640, 2)
    a, _ = m.remap(img, img, fixed=True)
    b, _ = m.remap(img, img, fixed=False)
    diff = np.abs(a.astype(int) - b.astype(int))
    assert np.percentile(diff, 99) <= 2 and diff.mean() < 0.5


def test_maps_point_where_the_lens_sees_the_rectified_rays(cal90):
    m = maps.rectification_maps(cal90)
    rig = cal90.rig
    rect = rig.rectified_camera("left")
    for u, v in ((0, 0), (320, 240), (639, 479), (100, 400)):
        ray, _ = rect.unproject(np.array([[u, v]], float))
        raw = ray @ rig.R_rect_left
        px, ok = rig.left_model.project(raw)
        assert ok[0]
        np.testing.assert_allclose([m.left_x[v, u], m.left_y[v, u]], px[0], atol=1e-3)


def test_rectify_refuses_the_wrong_image_size(cal90):
    with pytest.raises(
        CalibrationError, match=r"image 2 is 320 × 240, the calibration is for 640 × 480"
    ):
        maps.rectify(cal90, np.zeros((480, 640), np.uint8), np.zeros((240, 320), np.uint8))


def test_stereo_rig_from_cameras_keeps_the_requested_view():
    cam = fisheye(640, 480, 120.0)
    T = np.eye(4)
    T[0, 3] = 0.1
    rig = calibration.rig_from_cameras(cam, cam, T, hfov_deg=100.0)
    assert abs(rig.hfov_deg - 100) < 1e-9
    assert maps.kept_hfov_deg(rig) > 99.0
    with pytest.raises(CalibrationError, match=r"image 2 is 320 × 240, image 1 is 640 × 480"):
        calibration.rig_from_cameras(cam, pinhole(320, 240, 60), T)
    assert DISTANCE > 0


@pytest.mark.parametrize("which", ["euroc", "mynteye"])
def test_opencv_map_builder_matches_the_generic_lens_path(data_dir, which):
    """The real lenses' maps (OpenCV's builder) against projecting each rectified ray through the
    lens model (stereogrid.geometry's generic path)."""
    from stereogrid.calibrate import imports

    if which == "euroc":
        d = data_dir / "euroc_v101_static"
        cal = imports.import_asl(d / "cam0_sensor.yaml", d / "cam1_sensor.yaml")
    else:
        d = data_dir / "fisheye_stereo_mynteye"
        cal = imports.import_asl(
            d / "left_sensor_fisheye.yaml", d / "right_sensor_fisheye.yaml", hfov_deg=100.0
        )
    maps._CACHE.clear()
    fast = maps.rectification_maps(cal)
    rig, rect = cal.rig, cal.rig.rectified_camera("left")
    lx, ly = rectify._lens_map(rig.left_model, rig.R_rect_left, rect)
    rx, ry = rectify._lens_map(rig.right_model, rig.R_rect_right, rect)
    for a, b in ((fast.left_x, lx), (fast.left_y, ly), (fast.right_x, rx), (fast.right_y, ry)):
        both = (a >= 0) & (b >= 0)
        assert both.mean() > 0.9
        assert np.abs(a[both] - b[both]).max() < 0.02
        # valid in one and not the other only along the edge of the source image
        assert ((a >= 0) != (b >= 0)).mean() < 0.01
