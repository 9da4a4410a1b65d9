"""flatfish against spot targets rendered through known lenses (stereogrid.camera.targets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.calibrate import CalibrationError, evaluate, flatfish, rectification_maps
from stereogrid.camera import render_spot_target
from stereogrid.geometry import fisheye
from tests.calibrate.conftest import AIM, DISTANCE


def test_recovers_the_optical_axis_aspect_roll_and_radial_curve(ff90, target90):
    _img, truth = target90
    cam = truth.camera
    f = ff90.fit
    assert math.hypot(f.axis[0] - cam.cx, f.axis[1] - cam.cy) < 0.05
    assert abs(f.aspect - 1.0) < 1e-3
    assert abs(f.roll_rad - 0.02) < 1e-3
    assert f.scatter_rms_px < 0.1
    np.testing.assert_allclose(f.axis_coords, AIM, atol=0.005)
    # the lens model reprojects the true spot centres
    pred, ok = ff90.model.project(evaluate.true_points(truth))
    ok &= np.isfinite(truth.spot_px[:, 0])
    err = np.linalg.norm(pred[ok] - truth.spot_px[ok], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.1
    assert abs(ff90.model.fx / cam.fx - 1) < 0.005


def test_spot_coordinates_follow_the_report(ff90, target90):
    _, truth = target90
    g = ff90.grid
    assert tuple(g.coords[0]) == (0.0, 0.0)
    assert np.all(np.abs(g.coords[1:] % 1.0 - 0.5) < 1e-12)  # regular spots at half-integers
    truth_px = {tuple(c): p for c, p in zip(truth.spot_coords, truth.spot_px, strict=True)}
    d = [np.linalg.norm(p - truth_px[tuple(c)]) for c, p in zip(g.coords, g.px, strict=True)]
    assert max(d) < 0.5, "a linked spot got the wrong spot coordinates"
    assert len(g.px) > 300 and max(g.extent) >= 15


def test_scatter_about_a_random_centre_is_far_worse_than_at_the_optimum(ff90):
    # the report: ~2.5 px rms about an arbitrary centre, < 0.5 px at the optimum
    assert ff90.random_scatter[2] > 1.0
    assert ff90.optimum_scatter[2] < 0.1
    assert ff90.random_scatter[2] > 20 * ff90.optimum_scatter[2]


def test_rectified_target_lies_on_the_ideal_grid(ff90, target90):
    img, truth = target90
    r = evaluate.score_camera(ff90, img, truth, 90.0, 90.0, 0.0)
    assert r.rect_rms_px < 0.2
    assert r.fov_err_deg < 0.2


def test_wide_angle_120_rectified_to_100(target120):
    img, truth = target120
    ff = flatfish.calibrate_camera(
        img, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=100.0, aim=truth.aim
    )
    r = evaluate.score_camera(ff, img, truth, 120.0, 100.0, 0.0)
    assert r.oa_err_px < 0.05
    assert r.radial_rms_px < 0.1
    assert r.rect_rms_px < 0.2
    assert r.fov_err_deg < 0.2
    # the rectified view keeps the whole width (no crop to the valid region)
    maps = rectification_maps(flatfish.camera_calibration(ff))
    assert maps.valid("left")[240].all()


def test_stereo_rig_from_two_aim_points_one_baseline_apart(pair90):
    img_l, img_r, tl, tr = pair90
    cal, L, R = flatfish.calibrate_rig(
        img_l,
        img_r,
        distance_m=DISTANCE,
        spacing_m=tl.spacing_m,
        hfov_deg=90.0,
        aim_left=tl.aim,
        aim_right=tr.aim,
    )
    assert abs(cal.rig.baseline_m - 0.12) < 1e-9
    rl, rr = rectification_maps(cal).remap(img_l, img_r)
    _il, fl, cl = evaluate.rectified_grid_residuals(rl, L, tl.spot_coords)
    _ir, fr, cr = evaluate.rectified_grid_residuals(rr, R, tr.spot_coords)
    right = {tuple(c): p for c, p in zip(cr, fr, strict=True)}
    dy = np.array(
        [p[1] - right[tuple(c)][1] for c, p in zip(cl, fl, strict=True) if tuple(c) in right]
    )
    dx = np.array(
        [p[0] - right[tuple(c)][0] for c, p in zip(cl, fl, strict=True) if tuple(c) in right]
    )
    assert len(dy) > 150
    assert np.sqrt(np.mean(dy**2)) < 0.2
    # a point on the pattern has disparity f b / D
    np.testing.assert_allclose(np.median(dx), cal.rig.fx * 0.12 / DISTANCE, atol=0.2)
    # the two rectified frames are parallel: T_left_right has (almost) no rotation
    assert np.allclose(cal.rig.T_left_right[:3, :3], np.eye(3), atol=2e-3)


def test_error_names_the_spot_count_when_there_is_no_centre_spot(target90):
    img, truth = target90
    img = img.copy()
    c = truth.spot_px[0]
    y, x = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    img[np.hypot(x - c[0], y - c[1]) < 12] = 210  # paint the centre spot out (spot radius ~9 px)
    with pytest.raises(CalibrationError, match=r"found \d+ spots but no centre spot"):
        flatfish.calibrate_camera(
            img, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=90.0
        )


def test_error_names_where_grid_linking_stopped():
    # a pattern of only 10 spacings: linking cannot reach the 15 the program expects
    cam = fisheye(640, 480, 60.0)
    from stereogrid.camera.targets import spot_coordinates  # noqa: F401  (the 15..35 rule lives there too)

    img, truth = render_spot_target(cam, DISTANCE, supersample=1, seed=1)
    crop = np.ascontiguousarray(img[140:340, 180:460])
    with pytest.raises(
        CalibrationError, match=r"grid linking stopped at \d+ × \d+; expected 15 to 35 spacings"
    ):
        flatfish.calibrate_camera(
            crop, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=60.0
        )


def test_error_names_both_image_sizes(target90):
    img, truth = target90
    with pytest.raises(CalibrationError, match=r"image 2 is 600 × 480, image 1 is 640 × 480"):
        flatfish.calibrate_rig(
            img,
            img[:, :600],
            distance_m=DISTANCE,
            spacing_m=truth.spacing_m,
            hfov_deg=90.0,
            aim_left=(0, 0),
            aim_right=(1, 0),
        )


def test_ordinary_scene_is_not_a_spot_pattern(data_dir):
    from stereogrid.calibrate import spots
    from stereogrid.camera.datasets import read_grey

    img = read_grey(sorted((data_dir / "euroc_v101_static" / "cam0").glob("*.png"))[0])
    sp = spots.spotness(img)
    assert (sp.score > 0).mean() < 0.01  # negative almost everywhere
    with pytest.raises(CalibrationError):
        flatfish.calibrate_camera(img, distance_m=2.0, spacing_m=0.1, hfov_deg=90.0)


def test_bad_set_up_values_are_refused(target90):
    img, truth = target90
    with pytest.raises(CalibrationError, match="distance must be a positive number"):
        flatfish.calibrate_camera(img, distance_m=-1.0, spacing_m=truth.spacing_m, hfov_deg=90.0)
    with pytest.raises(CalibrationError, match="field of view"):
        flatfish.calibrate_camera(img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=200.0)
    with pytest.raises(CalibrationError, match="coincide"):
        flatfish.calibrate_rig(
            img,
            img,
            distance_m=2.0,
            spacing_m=0.1,
            hfov_deg=90.0,
            aim_left=(0, 0),
            aim_right=(0, 0),
        )


def test_aspect_ratio_off_centre_axis_roll_and_vignetting_are_recovered():
    import dataclasses

    cam = fisheye(640, 480, 90.0)
    cam = dataclasses.replace(cam, fy=cam.fx * 1.03, cx=cam.cx + 7.3, cy=cam.cy - 4.1)
    img, truth = render_spot_target(
        cam, DISTANCE, roll_rad=0.08, aim=(0.1, 0.4), vignetting=0.3, supersample=2, seed=2
    )
    ff = flatfish.calibrate_camera(
        img, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=90.0, aim=(0.1, 0.4)
    )
    assert abs(ff.fit.aspect - 1.03) < 1e-3
    assert abs(ff.fit.roll_rad - 0.08) < 1e-3
    r = evaluate.score_camera(ff, img, truth, 90.0, 90.0, 0.0)
    assert r.oa_err_px < 0.05 and r.rect_rms_px < 0.2 and r.fov_err_deg < 0.2


def test_a_tilted_pattern_is_detected_and_modelled():
    # 1.5° and -1.5° off perpendicular: ignoring it moves the optical axis by ~14 px
    cam = fisheye(640, 480, 90.0)
    img, truth = evaluate.render_tilted_spot_target(
        cam, DISTANCE, tilt_deg=(1.5, -1.5), roll_rad=0.02, aim=(0.3, -0.2), seed=6
    )
    ff = flatfish.calibrate_camera(
        img, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=90.0, aim=(0.3, -0.2)
    )
    np.testing.assert_allclose(np.degrees(ff.fit.tilt), (1.5, -1.5), atol=0.05)
    r = evaluate.score_camera(ff, img, truth, 90.0, 90.0, 0.0, truth_grid=True)
    assert r.oa_err_px < 0.05 and r.model_rms_px < 0.1 and r.rect_rms_px < 0.2
    # the camera's pose against the pattern: rotation to ~0.05°, position to a millimetre
    T = np.linalg.inv(ff.T_target_camera)
    np.testing.assert_allclose(T[:3, :3], truth.T_cam_target[:3, :3], atol=1e-3)
    np.testing.assert_allclose(T[:3, 3], truth.T_cam_target[:3, 3], atol=1e-3)
    flat = flatfish.calibrate_camera(
        img,
        distance_m=DISTANCE,
        spacing_m=truth.spacing_m,
        hfov_deg=90.0,
        aim=(0.3, -0.2),
        params=flatfish.FlatfishParams(tilt=False),
    )
    assert evaluate.score_camera(flat, img, truth, 90.0, 90.0, 0.0).oa_err_px > 5.0


def test_perpendicular_pattern_keeps_zero_tilt(ff90):
    assert ff90.fit.tilt == (0.0, 0.0)
