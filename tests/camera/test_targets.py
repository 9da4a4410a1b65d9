"""flatfish spot targets through known lenses: the image agrees with the returned truth."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.camera import SimSource, render_spot_target, render_spot_target_pair
from stereogrid.camera.targets import spot_coordinates
from stereogrid.geometry import fisheye, pinhole


def test_spot_layout_follows_the_report():
    c = spot_coordinates(16)
    assert (c[0] == 0).all()  # the centre spot first, at [0, 0]
    assert len(c) == 1 + 16 * 16
    assert [0.5, 0.5] in c.tolist() and [0.5, 1.5] in c.tolist() and [-7.5, -7.5] in c.tolist()
    with pytest.raises(ValueError, match="15 to 35"):
        spot_coordinates(10)


@pytest.mark.parametrize(
    "camera",
    [
        pinhole(160, 120, 60),
        fisheye(160, 120, 100, "equidistant"),
        fisheye(160, 120, 120, "polynomial"),
    ],
    ids=["pinhole60", "equidistant100", "polynomial120"],
)
def test_true_spot_centres_are_dark_and_the_background_light(camera):
    img, truth = render_spot_target(camera, 0.8, spacings=19, noise_sigma=0.0, supersample=2)
    assert truth.camera is camera  # the true lens parameters travel with the image
    assert truth.distance_m == 0.8 and truth.diameter_m == pytest.approx(truth.spacing_m / 2)
    px = truth.spot_px[np.isfinite(truth.spot_px[:, 0])]
    assert len(px) > 100
    vals = img[np.rint(px[:, 1]).astype(int), np.rint(px[:, 0]).astype(int)]
    assert np.median(vals) < 80
    # midway between four spots (integer coordinates other than the centre) is light
    mids = np.array([[1.0, 1.0], [-2.0, 1.0], [3.0, -2.0]]) * truth.spacing_m
    P = np.c_[mids, np.zeros(len(mids))] @ truth.T_cam_target[:3, :3].T + truth.T_cam_target[:3, 3]
    uv, ok = camera.project(P)
    assert ok.all()
    assert (img[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)] > 150).all()
    # the centre spot sits where the optical axis meets the pattern
    np.testing.assert_allclose(truth.spot_px[0], (camera.cx, camera.cy), atol=1e-6)


def test_wide_lens_bends_the_grid_and_pinhole_keeps_it_straight():
    for camera, straight in (
        (pinhole(200, 150, 60), True),
        (fisheye(200, 150, 110, "polynomial"), False),
    ):
        _, truth = render_spot_target(camera, 0.5, spacings=21, noise_sigma=0.0, supersample=1)
        row = np.isclose(truth.spot_coords[:, 1], -4.5)
        px = truth.spot_px[row]
        px = px[np.isfinite(px[:, 0])]
        spread = np.ptp(px[:, 1])
        assert (spread < 1e-6) if straight else (spread > 2.0)


def test_stereo_targets_aim_one_baseline_apart():
    rig = SimSource(scene="office_fisheye", width=160, height=120, frames=1).rig
    left, right, tl, tr = render_spot_target_pair(
        rig.left_model, rig.right_model, rig.baseline_m, 1.0, spacings=25, supersample=1
    )
    assert left.shape == right.shape == (120, 160)
    assert tl.spacing_m == tr.spacing_m
    assert (tr.aim[0] - tl.aim[0]) * tl.spacing_m == pytest.approx(rig.baseline_m)
    # the same spot appears further left in the right image (it sits one baseline to the left of its axis)
    k = np.isfinite(tl.spot_px[:, 0]) & np.isfinite(tr.spot_px[:, 0])
    assert (tr.spot_px[k, 0] < tl.spot_px[k, 0]).all()


def test_bad_target_requests():
    cam = pinhole(64, 48, 60)
    with pytest.raises(ValueError, match="distance"):
        render_spot_target(cam, 0.0)
    with pytest.raises(ValueError, match="diameter"):
        render_spot_target(cam, 1.0, diameter_ratio=1.5)
    with pytest.raises(ValueError, match="15 to 35"):
        render_spot_target(cam, 1.0, spacings=40)
