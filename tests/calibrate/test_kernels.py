"""Each calibrate kernel against its plain numpy reference (tests/calibrate/reference.py)."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.calibrate import _kernels as K
from stereogrid.calibrate import spots
from stereogrid.calibrate.flatfish import RadialFit, pattern_coords
from tests.calibrate.reference import (
    ref_local_maxima,
    ref_radial_inverse,
    ref_refine,
    ref_spotness,
)


def _spot_image(seed=0, H=70, W=90):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.full((H, W), 200.0)
    # spots of several sizes, one cut by the border, plus noise and a brightness ramp
    for cx, cy, r in ((20, 20, 4.0), (50, 30, 6.5), (75, 55, 3.2), (2, 60, 5.0), (40, 60, 2.5)):
        img[(x - cx) ** 2 + (y - cy) ** 2 <= r * r] = 50.0
    img += 0.3 * x + rng.normal(0, 2.0, img.shape)
    return img


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("fracs", [(1.0, 0.5), (0.3, 0.0), (2.0, 1.5)])
def test_spot_operator_matches_reference(seed, fracs):
    img = _spot_image(seed)
    params = spots.SpotParams(r_min=2.0, r_max=7.0, inner_frac=fracs[0], outer_frac=fracs[1])
    sp = spots.spotness(img, params)
    radii = params.ladder()
    ref, ref_r = ref_spotness(img, radii, fracs[0], fracs[1], params.gap_steps, params.outer_steps)
    np.testing.assert_allclose(sp.score, ref, rtol=1e-9, atol=1e-7)
    # the radius agrees wherever the best hypothesis is not a near tie
    assert np.mean(sp.radius == ref_r) > 0.999


def test_spot_operator_runs_to_the_edge_with_zero_weight_beyond():
    img = _spot_image(2)
    sp = spots.spotness(img, spots.SpotParams(r_min=2.0, r_max=7.0))
    assert np.isfinite(sp.score).all()
    # the spot cut by the left border is still found, its centre spotness positive
    assert sp.score[60, 2] > 0


def test_spot_operator_positive_only_in_spot_centres():
    img = _spot_image(0)
    sp = spots.spotness(img, spots.SpotParams(r_min=2.0, r_max=7.0))
    pos = sp.score > 0
    assert 0 < pos.mean() < 0.05
    # strongly positive pixels lie inside spots (at the very border a half mask can tip over 0)
    assert np.all(img[sp.score > 2.0] < 130)
    assert np.all(img[2:-2, 2:-2][pos[2:-2, 2:-2]] < 130)


def test_local_maxima_matches_reference():
    rng = np.random.default_rng(5)
    score = rng.normal(0, 1, (40, 50))
    score[10, 10] = score[10, 11] = 9.0  # a tie
    radius = rng.uniform(1, 8, score.shape)
    got = K.local_maxima(score, radius, 0.5, 2)
    ref = ref_local_maxima(score, radius, 0.5, 2)
    assert sorted(map(tuple, got)) == sorted(map(tuple, ref))
    assert (10, 10) in map(tuple, got) and (11, 10) not in map(tuple, got)


@pytest.mark.parametrize("spot", [(20, 20, 4.0), (50, 30, 6.5), (75, 55, 3.2)])
def test_refine_spot_matches_reference(spot):
    img = _spot_image(1)
    cx, cy, _r = spot
    got = K.refine_spot(img, cx, cy, 50.0, 200.0 + 0.3 * cx, 30, 2)
    ref = ref_refine(img, cx, cy, 50.0, 200.0 + 0.3 * cx, 2)
    assert got[3] == 0
    np.testing.assert_allclose(got[:2], ref[:2], atol=1e-9)
    assert got[2] == ref[2]
    assert abs(got[0] - cx) < 0.15 and abs(got[1] - cy) < 0.15


def test_refine_spot_flags_border_and_merged_blobs():
    img = _spot_image(1)
    assert K.refine_spot(img, 2, 60, 50.0, 200.0, 30, 2)[3] & 1  # cut by the border
    dark = np.full((40, 40), 50.0)
    assert K.refine_spot(dark, 20, 20, 50.0, 200.0, 8, 2)[3] & 2  # runs past its reach


def test_radial_inverse_matches_reference():
    fit = RadialFit(
        (320.3, 241.7), 1.01, (0.3, -0.2), np.array([40.0, -0.3, -0.05, 0.001]), 0.03, 0, 0, 10
    )
    u, v = np.meshgrid(np.linspace(0, 640, 23), np.linspace(0, 480, 17))
    sx, sy = pattern_coords(fit, u, v)
    rx, ry = ref_radial_inverse(
        u, v, *fit.axis, fit.aspect, fit.coeffs, fit.roll_rad, *fit.axis_coords
    )
    ok = np.isfinite(sx)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(sx[ok], rx[ok], atol=1e-7)
    np.testing.assert_allclose(sy[ok], ry[ok], atol=1e-7)
    # and it inverts the forward model
    back = fit.predict(np.stack([sx[ok], sy[ok]], axis=1))
    np.testing.assert_allclose(back, np.stack([u[ok], v[ok]], axis=1), atol=1e-6)
