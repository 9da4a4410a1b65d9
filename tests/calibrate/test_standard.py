"""Standard targets through OpenCV: real chessboard pairs, rendered circle grids and fish-eye views."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stereogrid.calibrate import CalibrationError, rectification_maps, standard
from stereogrid.geometry import CameraModel, fisheye, pinhole
from tests.calibrate.render import poses, render


@pytest.fixture(scope="module")
def chessboard_pairs(data_dir):
    d = data_dir / "chessboard_stereo_opencv" / "images"
    L = [cv2.imread(str(p), 0) for p in sorted(d.glob("left*.jpg"))]
    R = [cv2.imread(str(p), 0) for p in sorted(d.glob("right*.jpg"))]
    assert len(L) == len(R) == 13
    return L, R


def test_real_chessboard_stereo_rectifies_rows(chessboard_pairs):
    L, R = chessboard_pairs
    target = standard.Target("chessboard", 9, 6, 1.0)
    cal = standard.calibrate_stereo_views(L, R, target)
    assert cal.quality["stereo_rms_px"] < 0.6
    assert 3.0 < cal.rig.baseline_m < 3.6  # square units (SOURCE.md: ~3.3)
    assert cal.rig.left_model.model == "radtan" and cal.rig.left_model.params[0] < -0.2
    m = rectification_maps(cal)
    dys = []
    for a, b in zip(L, R, strict=True):
        ra, rb = m.remap(a, b)
        qa, qb = standard.detect(ra, target), standard.detect(rb, target)
        if qa is not None and qb is not None:
            dys.append(qa[:, 1] - qb[:, 1])
    assert len(dys) >= 8
    dy = np.concatenate(dys)
    assert np.sqrt(np.mean(dy**2)) < 0.3
    # and unrectified, the rows are far apart
    raw = [
        standard.detect(a, target)[:, 1] - standard.detect(b, target)[:, 1]
        for a, b in zip(L[:3], R[:3], strict=True)
    ]
    assert np.sqrt(np.mean(np.concatenate(raw) ** 2)) > 1.0


@pytest.mark.parametrize("kind", ["circle_grid", "asymmetric_circle_grid"])
def test_circle_grids_recover_a_known_pinhole(kind):
    cam = pinhole(640, 480, 60.0)
    cols, rows = (7, 5) if kind == "circle_grid" else (4, 9)
    target = standard.Target(kind, cols, rows, 1.0)
    centre = (3.0, 2.0) if kind == "circle_grid" else (3.5, 4.0)
    views = [render(cam, target, R, t) for R, t in poses(8, 12.0, seed=2, centre=centre)]
    found = [standard.detect(v, target) is not None for v in views]
    assert sum(found) >= 6
    res = standard.calibrate_views(views, target, "radtan")
    assert res.rms_px < 0.2
    assert abs(res.model.fx / cam.fx - 1) < 0.01
    assert abs(res.model.cx - cam.cx) < 3 and abs(res.model.cy - cam.cy) < 3


def test_fisheye_stereo_from_rendered_chessboards():
    cam = fisheye(640, 480, 120.0)
    target = standard.Target("chessboard", 9, 6, 1.0)
    b = 0.8  # baseline in square units
    lefts, rights = [], []
    for R, t in poses(10, 7.0, seed=4, spread=0.3):
        lefts.append(render(cam, target, R, t))
        rights.append(render(cam, target, R, t - np.array([b, 0.0, 0.0])))
    cal = standard.calibrate_stereo_views(lefts, rights, target, "fisheye", hfov_deg=100.0)
    assert cal.rig.left_model.model == "equidistant"
    assert abs(cal.rig.left_model.fx / cam.fx - 1) < 0.02
    assert abs(cal.rig.baseline_m - b) < 0.02
    assert abs(cal.rig.hfov_deg - 100.0) < 1e-9
    m = rectification_maps(cal)
    assert m.valid("left")[240].all()  # the wide view is kept, not cropped
    # rows align: detected corners in the rectified pairs
    dys = []
    for a, c in zip(lefts, rights, strict=True):
        ra, rc = m.remap(a, c)
        qa, qc = standard.detect(ra, target), standard.detect(rc, target)
        if qa is not None and qc is not None:
            dys.append(qa[:, 1] - qc[:, 1])
    assert dys
    assert np.sqrt(np.mean(np.concatenate(dys) ** 2)) < 0.3


def test_errors_name_what_is_missing(chessboard_pairs):
    L, R = chessboard_pairs
    target = standard.Target("chessboard", 9, 6, 1.0)
    blank = [np.full((480, 640), 128, np.uint8)] * 4
    with pytest.raises(CalibrationError, match=r"found the 9 × 6 chessboard in 0 of 4 images"):
        standard.calibrate_views(blank, target)
    with pytest.raises(CalibrationError, match=r"image 2 is 600 × 480, image 1 is 640 × 480"):
        standard.calibrate_views([L[0], L[1][:, :600], L[2]], target)
    with pytest.raises(CalibrationError, match="3 left images but 2 right images"):
        standard.calibrate_stereo_views(L[:3], R[:2], target)
    with pytest.raises(CalibrationError, match="unknown"):
        standard.Target("dots", 9, 6, 1.0)


def test_object_points_follow_opencv_order():
    t = standard.Target("asymmetric_circle_grid", 4, 3, 2.0)
    p = t.object_points()
    assert p.shape == (12, 3)
    np.testing.assert_allclose(p[:5, :2], [[0, 0], [4, 0], [8, 0], [12, 0], [2, 2]])
    assert math.isclose(float(standard.Target("chessboard", 9, 6, 0.5).object_points()[9, 1]), 0.5)
    assert isinstance(CameraModel, type)
