"""The public core: interest schemes, known shifts recovered, alignment, validation, Middlebury."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereogrid import simd
from stereogrid.geometry import StereoRig
from stereogrid.stereo import (
    Rectifier,
    StereoConfig,
    check_vertical_alignment,
    interest_map,
    match_pair,
    select,
    shift_rows,
)
from stereogrid.stereo import evaluate as E
from stereogrid.stereo.config import InterestConfig, search_range


def texture(h=240, w=320, seed=0, blur=1.2):
    rng = np.random.default_rng(seed)
    img = rng.uniform(0, 255, (h, w)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), blur)
    img = (img - img.min()) / (img.max() - img.min()) * 230 + 10
    return img.astype(np.float32)


def shifted(img, dx, dy=0.0):
    """Content moved dx px left and dy rows down (so a left pixel x matches right x - dx)."""
    M = np.array([[1, 0, -dx], [0, 1, dy]], np.float32)
    return cv2.warpAffine(
        img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
    )


def cfg(lo=0, hi=31, **corr):
    c = StereoConfig(disparity_range=[lo, hi])
    for k, v in corr.items():
        setattr(c.correlator, k, v)
    return c


@pytest.mark.parametrize("d", [7.0, 12.4, 20.75])
@pytest.mark.parametrize("measure", ["adjusted", "ssd"])
def test_known_shift_recovered(d, measure):
    left = texture()
    right = shifted(left, d)
    # the correlator alone: the best-measure cut (an absolute m/n) drops this high-contrast
    # texture's sub-pixel matches (cubic interpolation error), see test_selection_*
    # and the report's weights (absolute Cscale 2, no-match term at 40): the default calibrated
    # model gives these poorer (m/n ~ 20) matches lower weights
    r = match_pair(
        left,
        right,
        None,
        cfg(measure=measure, max_best_measure=0.0, cscale=2.0, cscale_offset=0.0, null_measure=40),
    )
    best, w = r.best()
    ok = np.isfinite(best)
    assert ok.sum() > 400
    err = np.abs(best[ok] - d)
    assert np.median(err) < 0.15
    assert (err <= 1.0).mean() > 0.97
    assert np.median(w[ok]) > 0.8


def test_given_features_off_the_image_get_no_hypotheses():
    """match_pair's features= override may hold pixels outside the image (or on its border rows):
    those are searched nowhere, and the ones inside match as they would alone."""
    from stereogrid.stereo.interest import Features

    left = texture()
    right = shifted(left, 9.0)
    H, W = left.shape
    inside = [(200, 60), (250, 120)]
    off = [(200, -5), (200, H), (200, H + 40), (-3, 60), (W + 2, 60), (200, 0)]
    px = np.array(inside + off, np.int32)

    def feats(p):
        n = len(p)
        return Features(p, np.ones(n, np.float32), np.ones(n, np.float32), np.zeros(n, bool))

    c = cfg(max_best_measure=0.0)
    r = match_pair(left, right, None, c, features=(feats(px), Features.empty()))
    alone = match_pair(left, right, None, c, features=(feats(px[:2]), Features.empty()))
    assert r.n_features == len(px)
    assert set(np.unique(r.feature_id)) <= {0, 1}  # no hypothesis for a pixel off the image
    np.testing.assert_array_equal(r.disparity, alone.disparity)
    assert np.abs(r.best()[0][:2] - 9.0).max() < 0.5


def test_both_half_images_are_used_and_map_to_left_pixels():
    left = texture()
    right = shifted(left, 9.0)
    r = match_pair(left, right, None, cfg())
    W = left.shape[1]
    src = r.feat_source
    assert (r.feat_px[src == 0, 0] >= W // 2).all()
    assert (r.feat_px[src == 1, 0] < W // 2).all()
    assert (src == 0).sum() > 100 and (src == 1).sum() > 100
    # a right-image feature's left pixel is x_r + d
    first = r.rank == 0
    fid = r.feature_id[first]
    from_right = r.feat_source[fid] == 1
    np.testing.assert_allclose(
        r.feature_px[first][from_right, 0],
        r.feat_px[fid[from_right], 0] + r.disparity[first][from_right],
        atol=1e-4,
    )


@pytest.mark.parametrize(
    ("parts", "taper"), [(1, 1.0), (2, 1.0), (5, 1.0), (5, 0.6), (100_000, 1.0)]
)
def test_match_pair_in_parts_joins_to_match_pair(parts, taper):
    """match_pair_parts yields every piece (empty ones too, when there are more parts than
    features), each taper times the one before; MatchResult.concat of them is match_pair's
    result, array for array."""
    from stereogrid.stereo import MatchResult, match_pair_parts

    left = texture(seed=4)
    right = shifted(left, 11.3)
    right[100:140, 40:120] = 128.0  # a textureless patch: features without hypotheses
    c = cfg()
    whole = match_pair(left, right, None, c, return_curves=True)
    pieces = list(
        match_pair_parts(left, right, None, c, parts=parts, taper=taper, return_curves=True)
    )
    assert len(pieces) == parts
    assert sum(p.n_features for p in pieces) == whole.n_features > 300
    if parts == 5:
        sizes = np.array([p.n_features for p in pieces], float)
        np.testing.assert_allclose(sizes[1:] / sizes[:-1], taper, atol=0.05)
    joined = MatchResult.concat(pieces)
    for name in ("feat_px", "feat_source", "feat_strength", "feat_strong", "feature_id",
                 "feature_px", "disparity", "weight", "measure", "rank", "curves"):  # fmt: skip
        np.testing.assert_array_equal(getattr(joined, name), getattr(whole, name), err_msg=name)
    for key in ("features_left", "features_right", "positions_computed", "selection_dropped",
                "cross_check_dropped"):  # fmt: skip
        assert joined.stats[key] == whole.stats[key], key
    assert joined.stats["rejected_fraction"] == pytest.approx(whole.stats["rejected_fraction"])
    assert joined.stats["peaks_mean"] == pytest.approx(whole.stats["peaks_mean"])
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="parts must be a positive integer"):
            match_pair_parts(left, right, None, c, parts=bad)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="taper must lie in"):
            match_pair_parts(left, right, None, c, parts=2, taper=bad)
    with pytest.raises(ValueError, match="no parts"):
        MatchResult.concat([])


def test_means_adjustment_survives_a_gain_and_offset_change():
    left = texture()
    right = shifted(left, 10.0) * 0.9 + 15
    adj = match_pair(left, right, None, cfg(measure="adjusted", mean_reject_fraction=0.2))
    best, _ = adj.best()
    assert (np.abs(best[np.isfinite(best)] - 10) <= 1).mean() > 0.95


def test_multiple_hypotheses_on_a_repetitive_pattern():
    x = np.arange(320)
    row = 128 + 100 * np.sign(np.sin(2 * np.pi * x / 8.0))
    left = np.tile(row, (240, 1)).astype(np.float32)
    left += texture(seed=4) * 0.02
    right = shifted(left, 6.0)
    r = match_pair(left, right, None, cfg(lo=0, hi=31, cross_check_px=0.0, uniqueness_ratio=0.0))
    counts = np.bincount(r.feature_id.astype(int), minlength=r.n_features)
    assert (counts[counts > 0] >= 2).mean() > 0.5  # period 8 in a 32 px search: ambiguous
    assert r.weight.max() <= 1.0 and r.weight.min() >= r.k * 0 + 0.02 - 1e-6
    # the default distinctiveness test drops the ambiguous features; those it keeps (the faint
    # texture makes the true shift's minimum the clear one) are right
    sel = match_pair(left, right, None, cfg(lo=0, hi=31, cross_check_px=0.0))
    assert 0 < sel.n_matched < 0.7 * r.n_matched
    assert sel.stats["selection_dropped"] >= 0.3 * r.n_matched
    best, _ = sel.best()
    ok = np.isfinite(best)
    assert (np.abs(best[ok] - 6.0) <= 1.0).mean() > 0.97


def test_selection_keeps_distinct_good_matches_and_drops_poor_ones():
    left = texture(blur=2.0)
    right = shifted(left, 7.0)
    r = match_pair(left, right, None, cfg())
    best, _ = r.best()
    ok = np.isfinite(best)
    assert ok.sum() > 400 and (np.abs(best[ok] - 7.0) <= 1.0).mean() > 0.97
    # unrelated right image: best matches are poor or not distinct, nearly all dropped
    other = texture(seed=9, blur=2.0)
    junk = match_pair(left, other, None, cfg(cross_check_px=0.0))
    assert junk.n_matched < 0.1 * r.n_features
    off = match_pair(
        left, other, None, cfg(cross_check_px=0.0, uniqueness_ratio=0.0, max_best_measure=0.0)
    )
    assert off.n_matched > 5 * max(1, junk.n_matched)


def test_textureless_pair_has_no_features():
    flat = np.full((120, 160), 128, np.float32)
    r = match_pair(flat, flat, None, cfg())
    assert r.n_features == 0 and r.disparity.size == 0


def test_full_interest_is_stricter_than_horizontal():
    img = texture()
    img[:, 100:] = np.where(np.arange(220)[None, :] % 16 < 8, 50, 200)  # vertical stripes
    hz = interest_map(img, 8, "horizontal")
    full = interest_map(img, 8, "full")
    assert (full <= hz + 1e-9).all()
    stripes = slice(100 // 8 + 1, None)
    assert np.nanmax(full[:, stripes]) < 1e-6 < np.nanmin(hz[:, stripes])


def test_interest_schemes_and_window_size():
    img = texture()
    n8 = len(select(img, InterestConfig(window=8)))
    n6 = len(select(img, InterestConfig(window=6)))
    assert n6 > n8 > 0
    left, right = img, shifted(img, 5)
    counts = {}
    for scheme in ("half", "full_left", "full_both"):
        c = cfg()
        c.interest.scheme = scheme
        counts[scheme] = match_pair(left, right, None, c).n_features
    assert counts["half"] < counts["full_both"]
    assert counts["full_left"] < counts["full_both"]


@pytest.mark.parametrize("true_dy", [0.75, -1.25, 0.0])
def test_vertical_alignment_recovered(true_dy):
    left = texture(seed=2)
    right = shifted(left, 8.0, true_dy)
    al = check_vertical_alignment(left, right, None, cfg())
    assert al.used >= 50
    assert al.offset_px == pytest.approx(true_dy, abs=0.15)
    assert al.histogram.sum() == al.used
    # shifting the right image by the estimate removes the offset
    fixed = Rectifier.identity(al.offset_px).rectify(left, right)[1]
    again = check_vertical_alignment(left, fixed, None, cfg())
    assert abs(again.offset_px) < 0.15
    assert again.differs_from(0.0, 0.25) is False
    assert al.differs_from(0.0, 0.25) is (abs(true_dy) > 0.25)


def test_shift_rows_moves_content_and_marks_the_edge_unknown():
    img = texture(60, 80)
    out = shift_rows(img, 2.0)
    np.testing.assert_allclose(out[:-2], img[2:], atol=1e-3)
    assert np.isnan(out[-1]).all()


def test_rectifier_with_maps_remaps_and_marks_outside_nan():
    img = texture(60, 80)
    xs, ys = np.meshgrid(np.arange(80, dtype=np.float32), np.arange(60, dtype=np.float32))
    maps = ((xs + 3, ys), (xs, ys))
    a, b = Rectifier(maps, (80, 60)).rectify(img, img)
    np.testing.assert_allclose(a[:-1, :-4], img[:-1, 3:-1], atol=1e-3)
    assert np.isnan(a[:, -1]).all()
    np.testing.assert_allclose(b[:-1, :-1], img[:-1, :-1], atol=1e-3)


# the permute kernel's case only where the target has AVX-512F (its twin, portable, everywhere)
@pytest.mark.parametrize(
    "backend", [*(["avx512"] if simd.has_avx512() else []), "portable", "opencv"]
)
def test_rectifier_backends_remap_a_lens_as_cv2_does(backend):
    """Every remap backend on EuRoC-like lens maps: cv2.remap's NaN pattern and values (ours to
    float32 rounding), the vertical shift on top, spans shared by with_shift."""
    from stereogrid.geometry import CameraModel, rectify_maps, rig_from_rectification

    cam = CameraModel(320, 240, 230.0, 230.0, 160.0, 120.0, "radtan", (-0.28, 0.07, 2e-4, 2e-5))
    rect = CameraModel(320, 240, 220.0, 220.0, 158.0, 121.0)
    eye = np.eye(3)
    lx, ly, rx, ry = rectify_maps(rig_from_rectification(cam, cam, eye, eye, rect, 0.1))
    maps = ((lx, ly), (rx, ry))
    img = texture()
    img[100:104, 50:60] = np.nan  # unknown raw pixels stay unknown
    rect = Rectifier(maps, (320, 240), backend=backend)
    a, b = rect.rectify(img, img)
    want = cv2.remap(
        img, *maps[0], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan")
    )
    np.testing.assert_array_equal(np.isnan(a), np.isnan(want))
    np.testing.assert_allclose(a, want, atol=2e-4, equal_nan=True)
    assert np.isnan(a).any() and not np.isnan(a[120, 100:200]).any()
    shifted_rect = rect.with_shift(1.5)
    b2 = shifted_rect.rectify_right(img)
    np.testing.assert_allclose(b2[:-3], shift_rows(b, 1.5)[:-3], atol=1e-4, equal_nan=True)
    if backend != "opencv":
        assert shifted_rect._spans is rect._spans and len(rect._spans) == 2
    with pytest.raises(ValueError, match="backend"):
        Rectifier(maps, (320, 240), backend="gpu")
    if not simd.has_avx512():  # asking for the permute kernel where it cannot compile
        with pytest.raises(ValueError, match="AVX-512F target"):
            Rectifier(maps, (320, 240), backend="avx512")
    with pytest.raises(ValueError, match="two 2D tables"):
        Rectifier(((maps[0][0], maps[0][1][:-1]), maps[1]), (320, 240))


def test_validation_errors_say_what_is_wrong():
    a = texture(60, 80)
    with pytest.raises(ValueError, match="must match"):
        match_pair(a, a[:, :70], None, cfg())
    with pytest.raises(ValueError, match="geometry"):
        match_pair(a, a, StereoRig(64, 48, 100, 100, 40, 30, 0.1, T_rig_left=np.eye(4)), cfg())
    with pytest.raises(ValueError, match="empty"):
        match_pair(np.zeros((0, 0)), np.zeros((0, 0)), None, cfg())
    with pytest.raises(ValueError, match="infinite"):
        bad = a.copy()
        bad[3, 3] = np.inf
        match_pair(bad, a, None, cfg())
    with pytest.raises(ValueError, match="infinite"):  # finite in float64, not in float32
        huge = a.astype(np.float64)
        huge[3, 3] = 1e39
        match_pair(huge, a, None, cfg())
    # integer images cannot hold inf: no check, and the same result as their float copies
    ints = np.clip(a, 0, 255).astype(np.uint8)
    as_int = match_pair(ints, ints, None, cfg())
    as_float = match_pair(ints.astype(np.float32), ints.astype(np.float32), None, cfg())
    np.testing.assert_array_equal(as_int.disparity, as_float.disparity)
    c = cfg()
    c.correlator.window = 6
    with pytest.raises(ValueError, match="odd"):
        match_pair(a, a, None, c)
    with pytest.raises(ValueError, match="baseline"):  # a single camera: no depth range
        search_range(StereoRig(80, 60, 100, 100, 40, 30, 0.0), StereoConfig())
    with pytest.raises(ValueError, match="baseline"):
        StereoRig(80, 60, 100, 100, 40, 30, -0.1)


def test_a_checked_pair_is_taken_as_it_is():
    """check_images=False (the rectifier's own pair): the same result, and an error that says
    what to do for a pair the rectifier did not make."""
    img = np.round(texture(60, 96)).astype(np.uint8)
    xs, ys = np.meshgrid(np.arange(96, dtype=np.float32), np.arange(60, dtype=np.float32))
    a, b = Rectifier(((xs + 0.3, ys), (xs + 2.6, ys)), (96, 60)).rectify(img, img)
    c = cfg()
    want = match_pair(a, b, None, c)
    got = match_pair(a, b, None, c, check_images=False)
    assert got.n_matched > 0
    np.testing.assert_array_equal(got.disparity, want.disparity)
    np.testing.assert_array_equal(got.weight, want.weight)
    for bad in (img, a.astype(np.float64), np.asfortranarray(a), a[:, ::2], a[None]):
        with pytest.raises(ValueError, match="check_images=True"):
            match_pair(bad, b, None, c, check_images=False)
    with pytest.raises(ValueError, match="must match"):
        match_pair(a, b[:, :90].copy(), None, c, check_images=False)


def test_search_range_from_geometry_and_depth():
    g = StereoRig(640, 480, 500.0, 500.0, 320, 240, 0.156, T_rig_left=np.eye(4))
    c = StereoConfig(depth_min_m=1.0, depth_max_m=10.0)
    lo, hi = search_range(g, c)
    assert lo == int(np.floor(500 * 0.156 / 10)) and hi == int(np.ceil(500 * 0.156 / 1.0))


def test_middlebury_tsukuba_accuracy_smoke():
    pair = E.middlebury_pairs()[0]
    assert pair.name == "tsukuba"
    f, s, rows = E.evaluate_pair(pair, StereoConfig())
    assert f["features"] > 600
    assert f["top1_bad2"] < 0.10
    assert f["truth_in_hyp"] > 0.9
    assert f["ece"] < 0.15
    assert sum(r["n"] for r in rows) == s.hyp_weight.size
    assert 0 <= f["sgbm_bad2_same_px"] < 0.2


def test_sixteen_bit_and_rgb_images_match_like_eight_bit():
    left = texture()
    right = shifted(left, 9.0)
    base = match_pair(left, right, None, cfg())
    sixteen = match_pair(
        (left * 257).astype(np.uint16), (right * 257).astype(np.uint16), None, cfg()
    )
    rgb = match_pair(
        np.repeat(left[:, :, None], 3, 2).astype(np.uint8),
        np.repeat(right[:, :, None], 3, 2).astype(np.uint8),
        None,
        cfg(),
    )
    for r in (sixteen, rgb):
        best, _ = r.best()
        ok = np.isfinite(best)
        assert ok.sum() > 0.9 * base.n_matched
        assert (np.abs(best[ok] - 9.0) <= 1).mean() > 0.97


@pytest.mark.parametrize("shift", [0, 4])
def test_back_check_first_gives_the_same_hypotheses(shift):
    """With the selection off, match_pair runs the left-right check before weighing the peaks (it
    drops most candidates); the hypotheses equal those of weighing first, then checking."""
    import importlib

    C = importlib.import_module(
        "stereogrid.stereo.correlate"
    )  # the package's `correlate` is a function
    pair = E.middlebury_pairs()[1]  # venus: textured and plain regions, occlusions
    c = cfg(*E.common_range(*E.default_range(pair.gt)), uniqueness_ratio=0.0,
            max_best_measure=0.0, window_shift=shift)  # fmt: skip
    c.interest.scheme = "full_both"
    a, b = pair.left.astype(np.float32), pair.right.astype(np.float32)
    got = match_pair(a, b, None, c)
    assert got.stats["cross_check_dropped"] > 0
    fl, fr = C.half_image_features(a, b, c)
    lo, hi = got.d_range
    cc = c.correlator
    h = cc.window // 2
    sums = (C.window_kernels.box_sum(a, h), C.window_kernels.box_sum(b, h))
    want = []
    for src, dst, px, sign, sm in ((a, b, fl.px, -1, sums), (b, a, fr.px, 1, sums[::-1])):
        curves = C._correlate(src, dst, px.astype(np.int64), lo, hi, cc, sign, sm)
        hyp = C.peaks(curves, cc)  # the plain order: weigh every curve, then check
        C._cross_check(src, dst, px, hyp, (lo, hi), cc, sign, sm)
        want.append(hyp)
    for name in ("disparity", "weight", "measure"):
        w = np.concatenate([getattr(h, name) for h in want])
        valid = np.isfinite(np.concatenate([h.disparity for h in want]))
        fid, rank = np.nonzero(valid)
        np.testing.assert_array_equal(getattr(got, name), w[fid, rank])
    np.testing.assert_array_equal(got.feature_id, fid)


def test_warm_up_compiles_every_kernel_the_schemes_use():
    """After warm_up, matching under any interest scheme and either window, and a raw rig's
    remap, compile nothing more (the node warms up before its first frame, which must not wait
    for the compiler)."""
    import importlib
    import pkgutil

    import numba

    from stereogrid.stereo import _kernels, warm_up
    from stereogrid.stereo.config import INTEREST_SCHEMES

    warm_up()
    kernels = {
        f"{info.name}.{name}": f
        for info in pkgutil.iter_modules(_kernels.__path__)
        for name, f in vars(importlib.import_module(f"{_kernels.__name__}.{info.name}")).items()
        if isinstance(f, numba.core.registry.CPUDispatcher)
    }
    before = {name: len(f.signatures) for name, f in kernels.items()}
    rng = np.random.default_rng(3)
    left = np.round(rng.uniform(0, 255, (60, 96))).astype(np.float32)
    right = np.roll(left, -4, axis=1)
    for scheme in INTEREST_SCHEMES:
        for shift in (0, 3):
            c = StereoConfig(disparity_range=[0, 20])
            c.interest.scheme = scheme
            c.correlator.window_shift = shift
            assert match_pair(left, right, None, c).n_matched > 0
    ys, xs = np.mgrid[0:60, 0:96].astype(np.float32)  # a raw rig's remap, uint8 camera images
    maps = ((xs * 0.97 + 1.3, ys * 1.01 - 0.2), (xs + 0.4, ys))
    a, _ = Rectifier(maps, (96, 60)).rectify(left.astype(np.uint8), right.astype(np.uint8))
    assert np.isfinite(a).mean() > 0.9
    after = {name: len(f.signatures) for name, f in kernels.items()}
    assert after == before
