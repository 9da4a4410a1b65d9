"""Imports of calibrations made elsewhere, checked on the real data they came with."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.calibrate import (
    CalibrationError,
    evaluate,
    imports,
    kept_hfov_deg,
    rectification_maps,
)
from stereogrid.camera.datasets import read_grey


def test_kitti_projection_matrices(data_dir):
    cal = imports.import_kitti(data_dir / "kitti_odom_a" / "calib.txt", 1226, 370)
    assert cal.rig.rectified
    assert abs(cal.rig.baseline_m - 0.5372) < 1e-3
    assert cal.rig.fx == pytest.approx(707.0912)
    # already rectified: the maps are the identity
    m = rectification_maps(cal)
    assert np.all(m.left_x[5] == np.arange(1226)) and np.all(m.left_y[:, 7] == np.arange(370))


def test_kitti_bad_file(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("P0: 1 2 3\n")
    with pytest.raises(CalibrationError, match="P0 and P1"):
        imports.import_kitti(p, 100, 100)


def test_euroc_radtan_yaml_rectifies_rows(data_dir):
    d = data_dir / "euroc_v101_static"
    cal = imports.import_asl(d / "cam0_sensor.yaml", d / "cam1_sensor.yaml")
    assert cal.rig.left_model.model == "radtan"
    assert abs(cal.rig.baseline_m - 0.1101) < 1e-3
    m = rectification_maps(cal)
    f = sorted((d / "cam0").glob("*.png"))[3]
    a, b = read_grey(f), read_grey(d / "cam1" / f.name)
    raw = evaluate.matched_dy(a, b)
    ra, rb = m.remap(a, b)
    rect = evaluate.matched_dy(ra, rb, valid=(m.valid("left"), m.valid("right")))
    assert len(rect) > 100
    assert np.median(raw) > 8.0
    assert np.median(rect) < 0.5


def test_mynteye_kannala_brandt_keeps_a_wide_view(data_dir):
    d = data_dir / "fisheye_stereo_mynteye"
    cal = imports.import_asl(
        d / "left_sensor_fisheye.yaml", d / "right_sensor_fisheye.yaml", hfov_deg=100.0
    )
    assert cal.rig.left_model.model == "equidistant"
    m = rectification_maps(cal)
    assert kept_hfov_deg(cal, m) >= 90.0
    a, b = read_grey(d / "left_fisheye_img_0.png"), read_grey(d / "right_fisheye_img_0.png")
    ra, rb = m.remap(a, b)
    dy = evaluate.matched_dy(ra, rb, valid=(m.valid("left"), m.valid("right")))
    assert len(dy) > 100 and np.median(dy) < 0.5


def test_ocamcalib_polynomial_becomes_kannala_brandt(data_dir):
    path = data_dir / "fisheye_ocamcalib" / "calib_results_fisheye.txt"
    model, rms, oc = imports.import_ocamcalib(path)
    assert rms < 0.2
    assert (model.width, model.height) == (1024, 768)
    assert model.cx == pytest.approx(505.480427) and model.cy == pytest.approx(381.777786)
    # the fitted lens and the OCam model agree on rays across the image
    u, v = np.meshgrid(np.linspace(100, 900, 9), np.linspace(100, 650, 7))
    r_oc = oc.rays(u.ravel(), v.ravel())
    r_kb, ok = model.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
    assert ok.all()
    ang = np.degrees(np.arccos(np.clip(np.sum(r_oc * r_kb, axis=1), -1, 1)))
    assert ang.max() < 0.1


def test_ocamcalib_bad_file(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("#pol\n5 1 2 3\n")
    with pytest.raises(CalibrationError, match="value lines"):
        imports.import_ocamcalib(p)
    with pytest.raises(CalibrationError, match="missing"):
        imports.import_ocamcalib(tmp_path / "none.txt")
