"""Every numba kernel against its plain numpy reference, on ordinary and hostile inputs."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid import simd
from stereogrid.stereo._kernels import (
    curves,
    hypotheses,
    interest,
    peaks,
    remap,
    strip,
    triangulate,
    windows,
)
from tests.stereo import reference as ref

# Every hand-written vector kernel and its portable twin (what STEREOGRID_SIMD=off runs).
PATHS = ["vector", "portable"]


def strip_kernel(path):
    """match_curves_strip (the vector kernel or its twin) with its search as plain arguments."""
    kernel = strip.match_curves_strip if path == "vector" else strip.match_curves_strip_portable

    def run(src, dst, sum_src, sum_dst, px, py, d_lo, n_d, sign, h, sx, thr, adjusted, out,
            slide=False, best_k=None, runs=True):  # fmt: skip
        search = curves.make_search(d_lo, n_d, sign, h, thr, adjusted, sx, 0, slide, runs)
        return kernel(src, dst, sum_src, sum_dst, px, py, search, out, best_k)

    return run


def peaks_kernel(path):
    """extract_peaks (the vector kernel or its twin) with its rule as plain arguments."""
    kernel = peaks.extract_peaks if path == "vector" else peaks.extract_peaks_portable

    def run(c, d_lo, K, cscale, min_p, subpixel, d, w, m, npk, *rule):
        return kernel(
            c, peaks.make_peak_rule(d_lo, K, cscale, min_p, subpixel, *rule), d, w, m, npk
        )

    return run


def match_curves(src, dst, sum_src, sum_dst, px, py, d_lo, n_d, sign, h, thr, adjusted, out):
    search = curves.make_search(d_lo, n_d, sign, h, thr, adjusted)
    return curves.match_curves(src, dst, sum_src, sum_dst, px, py, search, out)


RNG = np.random.default_rng(7)


def _textured(h=40, w=56, seed=0):
    rng = np.random.default_rng(seed)
    return np.round(rng.uniform(0, 255, (h, w))).astype(np.float32)


def _images():
    """(name, image): ordinary texture, NaN holes, textureless, saturated, tiny."""
    tex = _textured()
    holes = tex.copy()
    holes[5:9, 10:13] = np.nan
    holes[:, -2:] = np.nan
    flat = np.full((40, 56), 128, np.float32)
    sat = tex.copy()
    sat[sat > 150] = 255
    sat[sat < 60] = 0
    tiny = tex[:5, :6].copy()
    return [("textured", tex), ("nan", holes), ("flat", flat), ("saturated", sat), ("tiny", tiny)]


IMAGES = _images()


@pytest.mark.parametrize("name,img", IMAGES, ids=[n for n, _ in IMAGES])
@pytest.mark.parametrize("h", [1, 3])
def test_box_sum(name, img, h):
    got = windows.box_sum(img, h)
    want = ref.box_sum(img, h)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("name,img", IMAGES, ids=[n for n, _ in IMAGES])
@pytest.mark.parametrize("h", [3, 4])  # 4: the default 9 x 9 window's unrolled sums
def test_box_sum_rows(name, img, h):
    rows = np.array([0, 3, 3, 7, 20, img.shape[0] - 1, img.shape[0] - 4], np.int64)
    rows = rows[(rows >= 0) & (rows < img.shape[0])]
    got = windows.box_sum_rows(img, h, rows)
    assert got.dtype == np.float32  # the precision the correlator reads the sums in
    got = got[rows]
    want = ref.box_sum(img, h)[rows]
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    # whole-number images: every sum is exact in float32
    np.testing.assert_array_equal(got[~np.isnan(got)], want[~np.isnan(want)].astype(np.float32))
    # a fractional image: the float64 sum rounded once
    frac = img + np.float32(0.37)
    got = windows.box_sum_rows(frac, h, rows)[rows]
    want = ref.box_sum(frac, h)[rows]
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-6)


@pytest.mark.parametrize("kind", ["ordinary", "outside", "empty"])
def test_feature_rows(kind):
    """The distinct feature rows in order; rows off the image (given features) left out."""
    rng = np.random.default_rng(2)
    a = rng.integers(0, 40, (30, 2)).astype(np.int32)
    b = rng.integers(0, 40, (12, 2)).astype(np.int64)
    if kind == "outside":
        a[:5, 1] = [-1, -7, 40, 41, 10**6]
    if kind == "empty":
        a, b = a[:0], b[:0]
    got = windows.feature_rows(a, b, 40)
    want = ref.feature_rows(a, b, 40)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, want)
    assert kind != "ordinary" or got.size > 10


def test_box_sum_empty():
    got = windows.box_sum(np.zeros((0, 0), np.float32), 3)
    assert got.shape == (0, 0)


@pytest.mark.parametrize("name,img", IMAGES, ids=[n for n, _ in IMAGES])
@pytest.mark.parametrize(
    "w,full", [(8, False), (8, True), (6, False), (5, True), (4, False), (4, True)]
)
def test_interest_raw(name, img, w, full):
    got = interest.interest_raw(img, w, full)
    want = ref.interest_raw(img, w, full)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name,img", IMAGES, ids=[n for n, _ in IMAGES])
@pytest.mark.parametrize("w,full", [(8, False), (5, True), (4, False), (4, True)])
def test_interest_raw_column_range(name, img, w, full):
    """The windows from column x_off on, at most n of them: the values of the view's windows."""
    W = img.shape[1]
    for x_off, n in ((0, -1), (w, 2), (3, 100), (max(W - w, 0), 5), (W, 3), (W + 4, -1)):
        got = interest.interest_raw(img, w, full, x_off, n)
        view = np.ascontiguousarray(img[:, x_off:])
        want = interest.interest_raw(view, w, full)
        if n >= 0:
            want = want[:, :n]
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="x_off"):
        interest.interest_raw(img, w, full, -1, -1)


def test_interest_full_rejects_simple_edges():
    """A vertical edge has horizontal but no vertical variation: full interest 0, horizontal > 0."""
    img = np.zeros((16, 16), np.float32)
    img[:, 3:] = 200
    assert interest.interest_raw(img, 8, False)[0, 0] > 0
    assert interest.interest_raw(img, 8, True)[0, 0] == 0


@pytest.mark.parametrize(
    "raw",
    [
        RNG.uniform(0, 100, (7, 9)),
        np.array([[5.0]]),
        np.where(RNG.uniform(size=(6, 6)) < 0.3, np.nan, RNG.uniform(0, 50, (6, 6))),
        np.zeros((0, 4)),
        RNG.uniform(0, 9, (1, 5)),
        RNG.uniform(0, 9, (5, 1)),
        RNG.uniform(0, 9, (2, 2)),
        np.array([[np.nan] * 4, [np.nan, 3.0, np.nan, 1.0], [np.nan] * 4, [2.0, np.nan, 7.0, 1.0]]),
    ],
    ids=["ordinary", "single", "nan", "empty", "row", "column", "2x2", "no-neighbour"],
)
def test_highpass(raw):
    got = interest.highpass(np.ascontiguousarray(raw, np.float64))
    want = ref.highpass(raw)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-12)


@pytest.mark.parametrize(
    "shape,x_lo,x_hi,min_raw",
    [((9, 13), -1000, 1000, 1.0), ((9, 13), 10, 30, 0.0), ((1, 1), 0, 4, 1.0), ((0, 5), 0, 9, 1.0)],
    ids=["whole", "x-range", "single", "empty"],
)
def test_chosen_windows(shape, x_lo, x_hi, min_raw):
    raw = RNG.uniform(0, 4, shape)
    raw[RNG.uniform(size=shape) < 0.2] = np.nan
    hp = raw - RNG.uniform(0, 3, shape)
    hp[RNG.uniform(size=shape) < 0.1] = np.nan
    if hp.size:
        hp.flat[0] = 0.0  # zero high-pass: not chosen
    got = interest.chosen_windows(raw, hp, min_raw, 4, 1, 8, x_lo, x_hi)
    want = ref.chosen_windows(raw, hp, min_raw, 4, 1, 8, x_lo, x_hi)
    for g, e in zip(got, want, strict=True):
        assert g.dtype == e.dtype
        np.testing.assert_array_equal(g, e)
    if shape == (9, 13):
        assert 0 < len(got[0]) < raw.size


@pytest.mark.parametrize("n", [0, 1, 2, 7, 8, 1751])
def test_strong_windows(n):
    """Against numpy's median, odd and even counts, with ties (whole numbers) and the exact
    threshold itself present."""
    rng = np.random.default_rng(n)
    for whole in (False, True):
        s = rng.gamma(1.0, 30.0, n).astype(np.float32)
        if whole:
            s = np.round(s).astype(np.float32)
        if n > 2:  # a value above the median moved onto the threshold (the median stays)
            med = float(np.median(s))
            s[np.argmax(s)] = np.float32(2.0 * med)
            assert float(np.median(s)) == med and (s == np.float32(2.0 * med)).any()
        want = s >= 2.0 * float(np.median(s)) if n else np.zeros(0, bool)
        before = s.copy()
        got = interest.strong_windows(s, 2.0)
        np.testing.assert_array_equal(s, before)  # the median's selection works on a copy
        assert got.dtype == np.bool_
        np.testing.assert_array_equal(got, want)


def _pair(kind: str):
    left = _textured(48, 80, seed=3)
    right = np.roll(left, -5, axis=1) + 12  # shift 5 px and a brightness offset
    if kind == "nan":
        left[10:13, 40:44] = np.nan
        right[20:24, 5:9] = np.nan
    elif kind == "flat":
        left[:] = 90
        right[:] = 90
    elif kind == "saturated":
        left = np.clip(left * 3, 0, 255)
        right = np.clip(right * 3, 0, 255)
    return left.astype(np.float32), right.astype(np.float32)


FEATURES = (  # several share rows (as interest windows do), some at or past the borders
    np.array([40, 60, 3, 79, 10, 0, 25, 41, 70, 46, 52, 20]),
    np.array([20, 30, 20, 10, 2, 0, 47, 11, 24, 20, 20, 30]),
)


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "saturated"])
@pytest.mark.parametrize("adjusted", [True, False])
@pytest.mark.parametrize("thr", [0.0, 0.1 * 255 * 49])
@pytest.mark.parametrize("path", PATHS)
def test_match_curves(path, kind, adjusted, thr):
    a, b = _pair(kind)
    px, py = FEATURES
    out = np.empty((px.size, 16), np.float32)
    match_curves(
        a,
        b,
        windows.box_sum(a, 3),
        windows.box_sum(b, 3),
        px,
        py,
        0,
        16,
        -1,
        3,
        thr,
        adjusted,
        out,
    )
    want = ref.match_curves(a, b, px, py, 0, 16, -1, 3, thr, adjusted)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(want))
    np.testing.assert_allclose(out[~np.isnan(out)], want[~np.isnan(want)], rtol=1e-5, atol=1e-3)
    on_strip = np.empty_like(out)
    strip_kernel(path)(
        a,
        b,
        windows.box_sum(a, 3),
        windows.box_sum(b, 3),
        px,
        py,
        0,
        16,
        -1,
        3,
        0,
        thr,
        adjusted,
        on_strip,
    )
    np.testing.assert_array_equal(np.isnan(on_strip), np.isnan(want))
    np.testing.assert_allclose(
        on_strip[~np.isnan(on_strip)], want[~np.isnan(want)], rtol=1e-4, atol=1e-2
    )


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "saturated"])
@pytest.mark.parametrize("adjusted", [True, False])
@pytest.mark.parametrize("sx,sy", [(3, 0), (2, 1)])
@pytest.mark.parametrize("path", PATHS)
def test_match_curves_shiftable(path, kind, adjusted, sx, sy):
    a, b = _pair(kind)
    px, py = FEATURES
    thr = 0.1 * 255 * 49
    sums = (windows.box_sum(a, 3), windows.box_sum(b, 3))
    out = np.empty((px.size, 12), np.float32)
    want = ref.match_curves(a, b, px, py, 2, 12, -1, 3, thr, adjusted, sx=sx, sy=sy)
    search = curves.make_search(2, 12, -1, 3, thr, adjusted, sx, sy)
    curves.match_curves_shiftable(a, b, *sums, px, py, search, out)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(want))
    np.testing.assert_allclose(out[~np.isnan(out)], want[~np.isnan(want)], rtol=1e-5, atol=1e-3)
    if sy == 0:
        on_strip = np.empty_like(out)
        strip_kernel(path)(a, b, *sums, px, py, 2, 12, -1, 3, sx, thr, adjusted, on_strip)
        np.testing.assert_array_equal(np.isnan(on_strip), np.isnan(want))
        np.testing.assert_allclose(
            on_strip[~np.isnan(on_strip)], want[~np.isnan(want)], rtol=1e-4, atol=1e-2
        )
        # searching right-image features in the left image (x + d)
        strip_r = np.empty_like(out)
        strip_kernel(path)(b, a, *sums[::-1], px, py, 2, 12, 1, 3, sx, thr, adjusted, strip_r)
        want_r = ref.match_curves(b, a, px, py, 2, 12, 1, 3, thr, adjusted, sx=sx)
        np.testing.assert_array_equal(np.isnan(strip_r), np.isnan(want_r))
        np.testing.assert_allclose(
            strip_r[~np.isnan(strip_r)], want_r[~np.isnan(want_r)], rtol=1e-4, atol=1e-2
        )
        # sliding shifted-window sums (features whose windows touch unknown pixels: direct)
        for src, dst, sg, sm, w in ((a, b, -1, sums, want), (b, a, 1, sums[::-1], want_r)):
            slid = np.empty_like(out)
            strip_kernel(path)(src, dst, *sm, px, py, 2, 12, sg, 3, sx, thr, adjusted, slid, True)
            np.testing.assert_array_equal(np.isnan(slid), np.isnan(w))
            np.testing.assert_allclose(slid[~np.isnan(slid)], w[~np.isnan(w)], rtol=1e-4, atol=1e-2)


def test_match_curves_right_to_left_and_true_shift_is_best():
    a, b = _pair("textured")
    px, py = np.array([20, 30, 50]), np.array([10, 20, 30])
    out = np.empty((3, 12), np.float32)
    # right-image features searched in the left image at x + d
    match_curves(
        b, a, windows.box_sum(b, 3), windows.box_sum(a, 3), px, py, 0, 12, 1, 3, 0.0, True, out
    )
    want = ref.match_curves(b, a, px, py, 0, 12, 1, 3, 0.0, True)
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-3)
    assert (np.nanargmin(out, axis=1) == 5).all()
    assert np.nanmin(out, axis=1).max() < 1e-3  # the brightness offset is removed


@pytest.mark.parametrize("kind", ["textured", "nan", "flat"])
def test_match_volume_2d(kind):
    a, b = _pair(kind)
    b = np.roll(b, 1, axis=0)
    px, py = FEATURES
    thr = 0.1 * 255 * 49
    out = np.empty((px.size, 10, 5), np.float32)
    sums = (windows.box_sum(a, 3), windows.box_sum(b, 3))
    search = curves.make_search(0, 10, -1, 3, thr, True)
    curves.match_volume_2d(a, b, *sums, px, py, search, 2, out)
    want = ref.match_volume_2d(a, b, px, py, 0, 10, -1, 3, 2, thr, True)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(want))
    np.testing.assert_allclose(out[~np.isnan(out)], want[~np.isnan(want)], rtol=1e-5, atol=1e-3)


def _curves(n_d=30):
    """Curves of n_d positions (>= 12): >= 16 go through the vector peak scan, shorter ones not."""
    rng = np.random.default_rng(11)
    c = rng.uniform(5, 100, (6, n_d)).astype(np.float32)
    c[1, :] = np.nan  # nothing computed
    c[2, ::3] = np.nan  # gaps (pre-rejected positions)
    c[3, :] = 7.0  # a flat curve: plateau
    c[4, 10] = 0.0  # one sharp peak
    c[5, [0, n_d - 1]] = 1.0  # minima on both ends of the search
    return c


@pytest.mark.parametrize(
    "K,cscale,min_p,subpixel,null,merge",
    [
        (4, 2.0, 0.02, True, -1.0, 0),
        (1, 0.5, 0.0, False, -1.0, 0),
        (4, 50.0, 0.1, True, -1.0, 0),
        (4, 2.0, 0.0, True, 20.0, 0),
        (3, 4.0, 0.05, True, 1.0, 2),
        (4, 30.0, 0.0, True, -1.0, 3),
    ],
)
@pytest.mark.parametrize("rel", [-1.0, 1.0])
@pytest.mark.parametrize("n_d", [30, 12, 16, 47])
@pytest.mark.parametrize("outlier", [0.0, 0.05])
@pytest.mark.parametrize("path", PATHS)
def test_extract_peaks(path, K, cscale, min_p, subpixel, null, merge, rel, n_d, outlier):
    c = _curves(n_d)
    F = c.shape[0]
    d = np.empty((F, K), np.float32)
    w = np.empty((F, K), np.float32)
    m = np.empty((F, K), np.float32)
    npk = np.empty(F, np.int32)
    if rel > 0:
        cscale = cscale / 20.0  # dimensionless: C = cscale * (m_best + rel)
    kept = peaks_kernel(path)(
        c, 3, K, cscale, min_p, subpixel, d, w, m, npk, null, merge, rel, 0.0, 0.5, 0.0, outlier
    )
    want = ref.extract_peaks(c, 3, K, cscale, min_p, subpixel, null, merge, rel, outlier_p=outlier)
    for i, (ds, ws, ms, n) in enumerate(want):
        assert kept[i] == len(ds)
        assert npk[i] == n
        np.testing.assert_allclose(d[i, : len(ds)], ds, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(w[i, : len(ds)], ws, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(m[i, : len(ds)], ms, rtol=1e-6)
        assert np.isnan(d[i, len(ds) :]).all() and (w[i, len(ds) :] == 0).all()
    assert kept[1] == 0
    # curve 4's sharp peak (under a wide Cscale and a high min_p, its scaled weight may drop out)
    assert kept[4] or outlier > 0
    if kept[4]:
        assert d[4, 0] == pytest.approx(13.0, abs=0.5)
    # the outlier mass stays out of every curve's hypotheses
    assert (w.sum(axis=1) <= 1.0 - outlier + 1e-6).all()
    if merge:  # folded peaks: hypotheses lie more than merge_px apart
        for i in range(F):
            ds = d[i, : kept[i]]
            gaps = [abs(ds[a] - ds[b]) for a in range(ds.size) for b in range(a)]
            assert all(g > merge - 1 for g in gaps)
    if (
        cscale <= 2.0 and null < 0 and rel < 0
    ):  # a sharp peak dominates when Cscale is small against the gap
        assert w[4, 0] > 0.9 * (1.0 - outlier)


@pytest.mark.parametrize(
    "ratio,margin,max_best", [(1.5, 0.5, 0.0), (1.2, 0.0, 40.0), (0.0, 0.5, 20.0)]
)
@pytest.mark.parametrize("merge", [0, 2])
@pytest.mark.parametrize("n_d", [30, 12])
@pytest.mark.parametrize("path", PATHS)
def test_extract_peaks_selection(path, ratio, margin, max_best, merge, n_d):
    c = _curves(n_d)
    c[0, 5] = 1.0  # a clear best, a distinct second minimum
    c[0, n_d - 3] = 2.0
    c[3, :] = 30.0  # a poor, flat curve
    F = c.shape[0]
    d = np.empty((F, 4), np.float32)
    w = np.empty((F, 4), np.float32)
    m = np.empty((F, 4), np.float32)
    npk = np.empty(F, np.int32)
    args = (2.0, 0.02, True)
    kept = peaks_kernel(path)(
        c, 3, 4, *args, d, w, m, npk, 20.0, merge, -1.0, ratio, margin, max_best
    )
    want = ref.extract_peaks(c, 3, 4, *args, 20.0, merge, -1.0, ratio, margin, max_best)
    for i, (ds, ws, _, n) in enumerate(want):
        if n < 0:  # dropped by the selection
            assert kept[i] == -1 and npk[i] == -1 - n
            assert np.isnan(d[i]).all() and (w[i] == 0).all()
        else:
            assert kept[i] == len(ds) and npk[i] == n
            np.testing.assert_allclose(d[i, : len(ds)], ds, rtol=1e-6, atol=1e-5)
            np.testing.assert_allclose(w[i, : len(ds)], ws, rtol=1e-5, atol=1e-7)
    assert kept[1] == 0  # nothing computed: no peak, not a selection drop
    if ratio == 1.5:
        assert kept[0] >= 1  # 2.0 >= 1.5 * 1.0 + 0.5
    if max_best == 20.0:
        assert kept[3] == -1


@pytest.mark.parametrize("n_d", [16, 17, 31, 48, 64, 170])
@pytest.mark.parametrize("merge", [0, 2, 5])
@pytest.mark.parametrize("ratio,max_best", [(1.5, 15.0), (1.1, 0.0), (0.0, 12.0)])
@pytest.mark.parametrize("path", PATHS)
def test_extract_peaks_selection_many_curves(path, n_d, merge, ratio, max_best):
    """The selection made from the chunks' masks before the peaks are listed: random-walk curves
    (many minima, near ties, plateaus, NaN runs, minima on the ends and on the chunk seams)."""
    rng = np.random.default_rng(n_d * 31 + merge)
    F = 400
    c = np.cumsum(rng.normal(0, 2, (F, n_d)), axis=1) + rng.uniform(5, 30, (F, 1))
    c = np.round(np.abs(c) * 2) / 2  # half grey levels: ties and plateaus
    c[rng.random((F, n_d)) < 0.1] = np.nan
    c[::7, : n_d // 3] = np.nan  # a search that starts outside the image
    c[::11, 15] = 0.0  # a minimum on the first chunk's last lane
    c[::13, n_d - 1] = 0.0  # and on the last position
    c[::17] = 8.0  # flat
    c = c.astype(np.float32)
    args = (2.0, 0.02, True)
    K = 4
    d, w, m = (np.empty((F, K), np.float32) for _ in range(3))
    npk = np.empty(F, np.int32)
    kept = peaks_kernel(path)(c, 3, K, *args, d, w, m, npk, 20.0, merge, -1.0, ratio, 0.5, max_best)
    want = ref.extract_peaks(c, 3, K, *args, 20.0, merge, -1.0, ratio, 0.5, max_best)
    n_dropped = 0
    for i, (ds, ws, _, n) in enumerate(want):
        if n < 0:
            n_dropped += 1
            assert kept[i] == -1 and npk[i] == -1 - n, i
            assert np.isnan(d[i]).all() and (w[i] == 0).all()
        else:
            assert kept[i] == len(ds) and npk[i] == n, i
            np.testing.assert_allclose(d[i, : len(ds)], ds, rtol=1e-6, atol=1e-5)
            np.testing.assert_allclose(w[i, : len(ds)], ws, rtol=1e-5, atol=1e-7)
    assert 0 < n_dropped < F  # both outcomes are exercised


@pytest.mark.parametrize("shift", [0.0, -50.0])
@pytest.mark.parametrize("path", PATHS)
def test_extract_peaks_lists_every_peak_that_can_weigh(path, shift):
    """Only the peaks that can get a weight are listed (a float32 bound over the exact test);
    negative curves (not the correlator's) are listed whole. Both against the reference."""
    rng = np.random.default_rng(3)
    c = (np.cumsum(rng.normal(0, 3, (300, 48)), axis=1) ** 2 / 20 + shift).astype(np.float32)
    c[::5, 20:30] = np.nan
    F, K = c.shape[0], 4
    d, w, m = (np.empty((F, K), np.float32) for _ in range(3))
    npk = np.empty(F, np.int32)
    kept = peaks_kernel(path)(c, 3, K, 0.15, 0.02, True, d, w, m, npk, 30.0, 2, 1.0)
    want = ref.extract_peaks(c, 3, K, 0.15, 0.02, True, 30.0, 2, 1.0)
    for i, (ds, ws, _, n) in enumerate(want):
        assert kept[i] == len(ds) and npk[i] == n, i
        np.testing.assert_allclose(d[i, : len(ds)], ds, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(w[i, : len(ds)], ws, rtol=1e-5, atol=1e-7)
    if shift == 0.0:
        assert (kept > 1).any()  # second hypotheses are exercised


@pytest.mark.parametrize("subpixel", [True, False])
def test_curve_argmin_is_the_first_hypothesis(subpixel):
    c = _curves()
    F = c.shape[0]
    got = np.empty(F)
    peaks.curve_argmin(c, 3, subpixel, got)
    want = ref.extract_peaks(c, 3, 1, 1.0, 0.0, subpixel)
    for i, (ds, _, _, _) in enumerate(want):
        if ds:
            assert got[i] == pytest.approx(ds[0], abs=1e-5)
        else:
            assert np.isnan(got[i])


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "saturated"])
@pytest.mark.parametrize("sign,sx", [(-1, 0), (-1, 3), (1, 0), (1, 2)])
@pytest.mark.parametrize("path", PATHS)
def test_strip_best_positions_give_curve_argmin(path, kind, sign, sx):
    """The lowest position the strip correlator tracks while writing each curve, turned into a
    disparity, equals curve_argmin over the written curve (ties: the first position)."""
    a, b = _pair(kind)
    src, dst = (a, b) if sign < 0 else (b, a)
    sums = (windows.box_sum(src, 3), windows.box_sum(dst, 3))
    px, py = FEATURES
    out = np.empty((px.size, 12), np.float32)
    best_k = np.empty(px.size, np.int64)
    strip_kernel(path)(
        src, dst, *sums, px, py, 2, 12, sign, 3, sx, 0.1 * 255 * 49, True, out, True, best_k
    )
    for subpixel in (True, False):
        got = np.empty(px.size)
        want = np.empty(px.size)
        peaks.argmin_disparity(out, best_k, 2, subpixel, got)
        peaks.curve_argmin(out, 2, subpixel, want)
        np.testing.assert_array_equal(got, want)
    assert ((best_k >= 0) == np.isfinite(out).any(axis=1)).all()


@pytest.mark.parametrize("path", PATHS)
def test_strip_best_positions_on_a_rendered_pair(path):
    """The same over an office pair's thousands of curves (float images, the ties and borders that
    real data holds; this frame once caught a tracked minimum that differed from the stored one),
    both search directions, centred and shifted windows."""
    from stereogrid.camera import open_source

    frame = open_source("sim:office", seed=1)[3]
    a, b = (np.asarray(im, np.float32) for im in (frame.left, frame.right))
    ys, xs = np.mgrid[2 : a.shape[0] - 2 : 5, 2 : a.shape[1] - 2 : 5]
    px, py = xs.ravel().astype(np.int64), ys.ravel().astype(np.int64)
    sums = (windows.box_sum(a, 3), windows.box_sum(b, 3))
    for sign, sx in ((-1, 0), (1, 0), (-1, 3)):
        _best_positions_match(path, a, b, sums, px, py, 4, 170, sign, 3, sx)
    # the defaults' 9 x 9 windows on the interest grid (runs of features 4 and 8 px apart)
    ys, xs = np.mgrid[5 : a.shape[0] - 5 : 4, 9 : a.shape[1] - 9 : 4]
    keep = np.random.default_rng(4).random(xs.shape) < 0.6
    px, py = xs[keep].astype(np.int64), ys[keep].astype(np.int64)
    sums = (windows.box_sum_rows(a, 4, np.unique(py)), windows.box_sum_rows(b, 4, np.unique(py)))
    for sign, sx in ((-1, 4), (1, 0)):
        got = _best_positions_match(path, a, b, sums, px, py, 9, 48, sign, 4, sx)
        assert np.isfinite(got).mean() > 0.9


def _best_positions_match(path, a, b, sums, px, py, d_lo, n_d, sign, h, sx):
    """The strip kernel's tracked best positions as disparities equal curve_argmin's over the
    curves it wrote; returns them."""
    src, dst, sm = (a, b, sums) if sign < 0 else (b, a, sums[::-1])
    out = np.empty((px.size, n_d), np.float32)
    best_k = np.empty(px.size, np.int64)
    thr = 0.1 * 255 * (2 * h + 1) ** 2
    strip_kernel(path)(src, dst, *sm, px, py, d_lo, n_d, sign, h, sx, thr, True, out, True, best_k)
    got = np.empty(px.size)
    want = np.empty(px.size)
    peaks.argmin_disparity(out, best_k, d_lo, True, got)
    peaks.curve_argmin(out, d_lo, True, want)
    np.testing.assert_array_equal(got, want)
    return got


def _wide_pair(kind: str):
    left = _textured(30, 240, seed=11)
    right = np.roll(left, -9, axis=1) + 7
    if kind == "nan":
        left[12:15, 100:104] = np.nan
        right[14:18, 60:66] = np.nan
        right[:, 200:203] = np.nan
    elif kind == "flat":  # every candidate ties: the lowest k must win
        left[:] = 77
        right[:] = 77
    elif kind == "saturated":
        left = np.clip(left * 3, 0, 255)
        right = np.clip(right * 3, 0, 255)
    elif kind == "bright":  # a band whose window means differ: whole chunks pre-rejected
        right[:, 90:180] += 60
    return left.astype(np.float32), right.astype(np.float32)


WIDE_FEATURES = (  # long searches (>= 16 candidates: the vector paths), clipped ones, borders
    np.array([120, 230, 40, 3, 239, 100, 150, 70, 15, 200, 64]),
    np.array([15, 15, 10, 15, 20, 13, 3, 26, 12, 16, 27]),
)


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "saturated", "bright"])
@pytest.mark.parametrize("n_d", [16, 37, 70])
# 7 x 7 and 9 x 9, centred and shifted by h (unrolled), the other sizes (the general chunks)
@pytest.mark.parametrize("h,sx", [(3, 0), (3, 3), (4, 0), (4, 4), (2, 0), (2, 2), (3, 1)])
@pytest.mark.parametrize("sign", [-1, 1])
@pytest.mark.parametrize("path", PATHS)
def test_match_curves_strip_long_searches(path, kind, n_d, h, sx, sign):
    a, b = _wide_pair(kind)
    src, dst = (a, b) if sign < 0 else (b, a)
    px, py = WIDE_FEATURES
    thr = 0.1 * 255 * (2 * h + 1) ** 2
    sums = (windows.box_sum(src, h), windows.box_sum(dst, h))
    for adjusted, slide in ((True, True), (False, True), (True, False)):
        want = ref.match_curves(src, dst, px, py, 2, n_d, sign, h, thr, adjusted, sx=sx)
        got = np.empty((px.size, n_d), np.float32)
        best_k = np.empty(px.size, np.int64)
        counts = strip_kernel(path)(
            src, dst, *sums, px, py, 2, n_d, sign, h, sx, thr, adjusted, got, slide, best_k
        )
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-4, atol=1e-2)
        # the lowest value's first position, from the curve the kernel wrote
        first = [int(np.nanargmin(r)) if np.isfinite(r).any() else -1 for r in got]
        np.testing.assert_array_equal(best_k, first)
        if sx == 0:  # the same counts as the plain correlator
            plain = np.empty_like(got)
            want_counts = match_curves(
                src, dst, *sums, px, py, 2, n_d, sign, h, thr, adjusted, plain
            )
            assert tuple(counts) == tuple(want_counts)
        # float32 window sums (exact for these integer images) give the same curves
        got32 = np.empty_like(got)
        sums32 = tuple(x.astype(np.float32) for x in sums)
        strip_kernel(path)(
            src, dst, *sums32, px, py, 2, n_d, sign, h, sx, thr, adjusted, got32, slide
        )
        np.testing.assert_array_equal(got32, got)
    assert np.isfinite(got).sum() > (0 if kind == "nan" else 40)


RUN_FEATURES = (  # rows of features 4 and 8 px apart (runs), 12 apart (no run), a run of 8 and
    # one of 13 (split), runs into the NaN hole and past the search's room at the right border
    np.array([20, 24, 28, 32, 36, 44, 52, 56, 68, 72, 20, 24, 96, 100, 104, 108, 206, 214, 218,
              222, 226, 230, 60, 68, 76, 84, 88, 120, 124, 132, 136, 140, 148,
              *range(100, 152, 4)]),
    np.array([15, 15, 15, 15, 15, 15, 15, 15, 15, 15, 16, 16, 13, 13, 13, 13, 20, 20, 20,
              20, 20, 20, 22, 22, 22, 22, 22, 18, 18, 18, 18, 18, 18, *[24] * 13]),
)  # fmt: skip


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "bright", "fractional"])
@pytest.mark.parametrize("n_d", [16, 37, 70])
@pytest.mark.parametrize("sign", [-1, 1])
@pytest.mark.parametrize("sx", [4, 0])  # the search's shifted windows, the back-check's centred
@pytest.mark.parametrize("path", PATHS)
def test_match_curves_strip_runs(path, kind, n_d, sign, sx):
    """Features of a row 4 or 8 px apart go through the 9 x 9 window's chunks together,
    sharing window columns: the same curves, best positions and counts as one at a time (to the
    bit, fractional grey levels included: no reassociation differs between the two), and the
    reference's curves."""
    if kind == "fractional":  # remapped images: sums that float32 rounds
        a, b = (im * np.float32(0.7317) + np.float32(0.123) for im in _wide_pair("textured"))
    else:
        a, b = _wide_pair(kind)
    src, dst = (a, b) if sign < 0 else (b, a)
    px, py = RUN_FEATURES
    thr = 0.1 * 255 * 81
    sums = (windows.box_sum(src, 4), windows.box_sum(dst, 4))
    for adjusted in (True, False):
        # a sentinel the kernel must overwrite everywhere (NaN where nothing is computed)
        got, alone = (np.full((px.size, n_d), -5.0, np.float32) for _ in range(2))
        k_got, k_alone = (np.empty(px.size, np.int64) for _ in range(2))
        counts = strip_kernel(path)(
            src, dst, *sums, px, py, 2, n_d, sign, 4, sx, thr, adjusted, got, True, k_got, True
        )
        counts_alone = strip_kernel(path)(
            src, dst, *sums, px, py, 2, n_d, sign, 4, sx, thr, adjusted, alone, True, k_alone,
            False,
        )  # fmt: skip
        np.testing.assert_array_equal(got, alone)
        np.testing.assert_array_equal(k_got, k_alone)
        assert tuple(counts) == tuple(counts_alone)
        want = ref.match_curves(src, dst, px, py, 2, n_d, sign, 4, thr, adjusted, sx=sx)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=1e-4, atol=1e-2)
    assert np.isfinite(got).sum() > (0 if kind == "nan" else 100)


def _assert_twin_values(got, want):
    """The twins do the vector code's float32 operations in its order: the same bits where the
    target has FMA (the twins' multiply-adds then fuse as the vector code's explicit ones do);
    without it, the unfused products round once more (a relative 1e-5 covers that)."""
    if "fma" in simd.target_features() or not simd.is_x86():
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("kind", ["textured", "nan", "flat", "bright", "fractional"])
@pytest.mark.parametrize("h,sx", [(3, 0), (3, 3), (4, 0), (4, 4), (2, 2), (3, 1), (2, 0)])
@pytest.mark.parametrize("sign", [-1, 1])
def test_strip_twin_gives_the_vector_values(kind, h, sx, sign):
    """match_curves_strip's portable twin against the vector kernel: curves, best positions and
    counts, every chunk kind (unrolled, runs, general centred and shifted, sliding or not, the
    scalar tail of short searches)."""
    if kind == "fractional":
        a, b = (im * np.float32(0.7317) + np.float32(0.123) for im in _wide_pair("textured"))
    else:
        a, b = _wide_pair(kind)
    src, dst = (a, b) if sign < 0 else (b, a)
    px = np.concatenate([RUN_FEATURES[0], WIDE_FEATURES[0]])
    py = np.concatenate([RUN_FEATURES[1], WIDE_FEATURES[1]])
    thr = 0.1 * 255 * (2 * h + 1) ** 2
    sums = (windows.box_sum(src, h), windows.box_sum(dst, h))
    for n_d, adjusted, slide in ((37, True, True), (70, False, False), (12, True, True)):
        got, want = (np.full((px.size, n_d), -5.0, np.float32) for _ in PATHS)
        k_got, k_want = (np.empty(px.size, np.int64) for _ in PATHS)
        args = (src, dst, *sums, px, py, 2, n_d, sign, h, sx, thr, adjusted)
        counts = strip_kernel("portable")(*args, got, slide, k_got)
        want_counts = strip_kernel("vector")(*args, want, slide, k_want)
        _assert_twin_values(got, want)
        np.testing.assert_array_equal(k_got, k_want)
        assert tuple(counts) == tuple(want_counts)


def test_strip_twin_on_a_rendered_pair():
    """The same on an office pair's interest-grid features with the defaults' 9 x 9 windows (the
    search shifted by 4, the back-check centred), float images."""
    from stereogrid.camera import open_source

    frame = open_source("sim:office", seed=1)[3]
    a, b = (np.asarray(im, np.float32) for im in (frame.left, frame.right))
    ys, xs = np.mgrid[5 : a.shape[0] - 5 : 4, 9 : a.shape[1] - 9 : 4]
    keep = np.random.default_rng(4).random(xs.shape) < 0.6
    px, py = xs[keep].astype(np.int64), ys[keep].astype(np.int64)
    rows = np.unique(py)
    sums = (windows.box_sum_rows(a, 4, rows), windows.box_sum_rows(b, 4, rows))
    for sign, sx in ((-1, 4), (1, 0)):
        src, dst, sm = (a, b, sums) if sign < 0 else (b, a, sums[::-1])
        out = {p: np.empty((px.size, 48), np.float32) for p in PATHS}
        best = {p: np.empty(px.size, np.int64) for p in PATHS}
        search = (9, 48, sign, 4, sx, 0.1 * 255 * 81, True)
        counts = {
            p: strip_kernel(p)(src, dst, *sm, px, py, *search, out[p], True, best[p]) for p in PATHS
        }
        _assert_twin_values(out["portable"], out["vector"])
        np.testing.assert_array_equal(best["portable"], best["vector"])
        assert tuple(counts["portable"]) == tuple(counts["vector"])
        assert np.isfinite(out["vector"]).mean() > 0.5


@pytest.mark.parametrize("n_d", [16, 31, 48, 170])
def test_extract_peaks_twin_gives_the_vector_values(n_d):
    """extract_peaks' portable twin against the vector kernel, to the bit (the lanes only compare
    and pick values): random-walk curves with ties, plateaus, NaN runs, inf, selection on and
    off."""
    rng = np.random.default_rng(n_d)
    F, K = 300, 4
    c = np.cumsum(rng.normal(0, 2, (F, n_d)), axis=1) + rng.uniform(5, 30, (F, 1))
    c = (np.round(np.abs(c) * 2) / 2).astype(np.float32)
    c[rng.random((F, n_d)) < 0.1] = np.nan
    c[::9, n_d // 2] = np.inf
    c[::17] = 8.0
    for rule in (
        (2.0, 0.02, True, 20.0, 2, -1.0, 1.5, 0.5, 15.0),
        (0.15, 0.0, False, 30.0, 0, 1.0),
    ):
        got = [np.empty((F, K), np.float32) for _ in range(3)] + [np.empty(F, np.int32)]
        want = [np.empty_like(x) for x in got]
        kept = peaks_kernel("portable")(c, 3, K, *rule[:3], *got, *rule[3:])
        want_kept = peaks_kernel("vector")(c, 3, K, *rule[:3], *want, *rule[3:])
        np.testing.assert_array_equal(kept, want_kept)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("h,sx", [(3, 0), (3, 3), (4, 0), (4, 4)])
@pytest.mark.parametrize("path", PATHS)
def test_match_curves_strip_no_features(path, h, sx):
    a, b = _wide_pair("textured")
    sums = (windows.box_sum(a, h), windows.box_sum(b, h))
    none = np.zeros(0, np.int64)
    out = np.empty((0, 40), np.float32)
    best_k = np.empty(0, np.int64)
    counts = strip_kernel(path)(
        a, b, *sums, none, none, 2, 40, -1, h, sx, 0.0, True, out, True, best_k
    )
    assert tuple(counts) == (0, 0, 0)


@pytest.mark.parametrize("kind", ["ordinary", "hostile", "empty", "no_right"])
def test_gather_hypotheses(kind):
    rng = np.random.default_rng(3)
    sizes = {"ordinary": (30, 20), "hostile": (25, 40), "empty": (0, 0), "no_right": (12, 0)}
    K = 4
    sides = []
    for F in sizes[kind]:
        d = rng.uniform(0.5, 60, (F, K)).astype(np.float32)
        d[rng.random((F, K)) < 0.5] = np.nan  # unused slots
        if kind == "hostile" and F:
            d[0] = np.nan  # a feature without hypotheses
            d[1, 1:] = np.inf  # not a disparity: left out like NaN
            d[2] = np.float32(1e-30)
        w = rng.random((F, K)).astype(np.float32)
        m = rng.random((F, K)).astype(np.float32) * 20
        px = rng.integers(0, 640, (F, 2)).astype(np.int32)
        if kind == "hostile" and F:
            px[3] = (0, 0)
            px[4] = (2**24 - 1, 479)  # beyond float32's exact integers once d is added
        sides += [d, w, m, px]
    got = hypotheses.gather_hypotheses(*sides)
    want = ref.gather_hypotheses(*sides)
    dtypes = (np.uint32, np.float32, np.float32, np.float32, np.float32, np.uint8)
    for g, w_, dt in zip(got, want, dtypes, strict=True):
        assert g.dtype == dt
        np.testing.assert_array_equal(g, w_.astype(dt))
    assert got[0].size == np.isfinite(np.concatenate([sides[0], sides[4]])).sum()


@pytest.mark.parametrize("kind", ["ordinary", "hostile", "empty"])
def test_triangulate_rows(kind):
    rng = np.random.default_rng(5)
    n = 0 if kind == "empty" else 200
    px = rng.uniform(0, 640, (n, 2))
    d = rng.uniform(0.2, 80, n)
    if kind == "hostile":
        d[::7] = np.nan
        d[1::7] = 0.0
        d[2::7] = -3.0
        d[3::7] = 1.0  # the far bound at d - 1 = 0: inf
        d[4::7] = 1e-300  # a huge depth
        px[5::7, 0] = np.nan
        px[6::11, 1] = np.inf
    T = np.eye(4)
    c, s_ = np.cos(0.4), np.sin(0.4)
    T[:3, :3] = [[c, -s_, 0], [s_, c, 0], [0, 0, 1]]
    T[:3, 3] = [1.0, -2.0, 0.5]
    got = triangulate.triangulate_rows(px, d, 500.0, 510.0, 320.0, 240.0, 0.12, T)
    want = ref.triangulate_rows(px, d, 500.0, 510.0, 320.0, 240.0, 0.12, T)
    np.testing.assert_array_equal(got[0], want[0])
    for g, w in zip(got[1:], want[1:], strict=True):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=1e-12)
    if kind == "hostile":
        assert 0 < len(got[0]) < n and np.isinf(got[3][:, 1]).any()


def _remap_maps(kind, H=48, W=72, seed=3):
    """(map_x, map_y) float32 of a kind: the identity, a lens (radial-tangential, rotated), a
    strong barrel (rows curving over several source rows), maps leaving the image, NaN entries,
    random points, a 2 x zoom (32-pixel spans overflow), huge values."""
    import cv2

    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    rng = np.random.default_rng(seed)
    if kind == "identity":
        return xs, ys
    if kind in ("lens", "barrel"):
        K = np.array([[W * 0.7, 0, W / 2], [0, W * 0.7, H / 2], [0, 0, 1]])
        D = np.array([-0.28, 0.07, 2e-4, 2e-5]) if kind == "lens" else np.array([-0.9, 0.5, 0, 0])
        R = cv2.Rodrigues(np.array([0.01, -0.02, 0.05]))[0]
        return cv2.initUndistortRectifyMap(K, D, R, K, (W, H), cv2.CV_32FC1)
    if kind == "outside":
        return xs * 1.3 - 9.5, ys * 1.2 - 4.25
    if kind == "nan":
        mx, my = xs + 0.3, ys + 0.6
        mx[rng.random(mx.shape) < 0.1] = np.nan
        my[rng.random(my.shape) < 0.1] = np.nan
        return mx, my
    if kind == "random":
        return (
            rng.uniform(-2, W + 1, (H, W)).astype(np.float32),
            rng.uniform(-2, H + 1, (H, W)).astype(np.float32),
        )
    if kind == "zoom":
        return xs * 2.1 + 0.5, ys * 0.5 + 3.2
    if kind == "huge":
        mx, my = xs + 0.25, ys.copy()
        mx[::3] = 3e38
        my[:, ::5] = -3e38
        mx[1, 1] = np.inf
        return mx, my
    raise ValueError(kind)


REMAP_KINDS = ["identity", "lens", "barrel", "outside", "nan", "random", "zoom", "huge"]


# The permute kernel's twin everywhere, the kernel itself where the target has AVX-512F (elsewhere
# test_remap_avx512_kernel_compiles_for_an_avx512_target builds it); both through the driver's
# span chunks and its pixel-by-pixel edge path.
REMAP_PATHS = ["portable", *(["avx512"] if simd.has_avx512() else [])]


def _remap(path, img, mx, my):
    """The remap kernel of a path on fresh maps, into an output filled with a sentinel."""
    H, W = img.shape
    out = np.full(mx.shape, -1.0, np.float32)
    kernel = remap.remap_bilinear_avx512 if path == "avx512" else remap.remap_bilinear_portable
    kernel(img, mx, my, remap.remap_spans(mx, my, W, H), out)
    return out


@pytest.mark.parametrize("path", REMAP_PATHS)
@pytest.mark.parametrize("kind", REMAP_KINDS)
@pytest.mark.parametrize("name,img", IMAGES, ids=[n for n, _ in IMAGES])
def test_remap_bilinear(path, kind, name, img):
    H, W = img.shape
    for size in ((48, 72), (37, 131), (3, 16)):  # whole chunks, a partial chunk, one chunk row
        mx, my = _remap_maps(kind, *size)
        with np.errstate(over="ignore"):  # "huge": +-3e38 overflows to +-inf, also hostile
            mx = mx * np.float32(W / size[1])
            my = my * np.float32(H / size[0])
        np.testing.assert_array_equal(_remap(path, img, mx, my), ref.remap_bilinear(img, mx, my))


@pytest.mark.parametrize("path", REMAP_PATHS)
@pytest.mark.parametrize("kind", REMAP_KINDS)
def test_remap_bilinear_reads_uint8(path, kind):
    """A uint8 source (camera images) gives its float32 copy's values, to the bit, with the
    saturated 0 and 255 included."""
    rng = np.random.default_rng(11)
    img = rng.integers(0, 256, (40, 90)).astype(np.uint8)
    img[:4] = 255
    img[-4:] = 0
    for size in ((48, 72), (37, 131)):
        mx, my = _remap_maps(kind, *size)
        with np.errstate(over="ignore"):
            mx = mx * np.float32(90 / size[1])
            my = my * np.float32(40 / size[0])
        want = ref.remap_bilinear(img.astype(np.float32), mx, my)
        np.testing.assert_array_equal(_remap(path, img, mx, my), want)
        assert np.isfinite(want).any() or kind == "random"


def test_remap_avx512_kernel_compiles_for_an_avx512_target(tmp_path):
    """The permute kernel (and its per-pixel edge path) builds to AVX-512 code on any x86 host:
    compiled, not run, for skylake-avx512 in a fresh process with an empty numba cache (cached
    code has no assembly to inspect; the intrinsics' LLVM names are checked by the llvmlite in
    use)."""
    import os
    import subprocess
    import sys

    if not simd.is_x86():
        pytest.skip("the permute kernel is x86 code")
    code = (
        "import numba\n"
        "import numpy as np\n"
        "from stereogrid.stereo._kernels import remap\n"
        "mx, my = (np.zeros((4, 40), np.float32) for _ in range(2))\n"
        "spans = numba.typeof(remap.remap_spans(mx, my, 40, 8))\n"
        "f2 = numba.typeof(mx)\n"
        "for src in (f2, numba.typeof(np.zeros((8, 40), np.uint8))):\n"
        "    remap.remap_bilinear_avx512.compile((src, f2, f2, spans, f2))\n"
        "asm = next(iter(remap.remap_bilinear_avx512.inspect_asm().values()))\n"
        "print('vpermi2ps' in asm or 'vpermt2ps' in asm)\n"
    )
    env = {**os.environ, "NUMBA_CPU_NAME": "skylake-avx512", "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "True"


def test_remap_twin_reads_where_the_permutes_do():
    """The twin reads each tap where the permutes pick it, so spans that do not hold their
    chunk's taps give wrong values on the twin as on the vector kernel (the tests against the
    reference catch a span error on any host), the same wrong values where both run."""
    H, W = 24, 80
    img = _textured(H, W, seed=3)
    mx, my = _remap_maps("lens", 20, 64)
    spans = remap.remap_spans(mx, my, W, H)
    assert (spans.rows > 0).any()
    bad = remap.RemapSpans(np.minimum(spans.x + 8, W - 32), spans.y, spans.rows)  # still inside
    got = {}
    for path in REMAP_PATHS:
        out = np.full(mx.shape, -1.0, np.float32)
        kernel = remap.remap_bilinear_avx512 if path == "avx512" else remap.remap_bilinear_portable
        kernel(img, mx, my, bad, out)
        got[path] = out
    want = ref.remap_bilinear(img, mx, my)
    assert not np.array_equal(got["portable"], want, equal_nan=True)
    for out in got.values():
        np.testing.assert_array_equal(out, got["portable"])


def test_remap_spans_cover_their_chunks():
    """Where a span is given, every valid tap of its chunk lies inside it and the span inside
    the image; the lens maps take the permutes almost everywhere, the strong barrel's 4-row spans
    included; random points never."""
    W, H = 72, 48
    for kind in REMAP_KINDS:
        mx, my = _remap_maps(kind, H, W)
        sx, sy, rows = remap.remap_spans(mx, my, W, H)
        for r, ch in zip(*np.nonzero(rows), strict=True):
            x = np.floor(mx[r, ch * 16 : ch * 16 + 16])
            y = np.floor(my[r, ch * 16 : ch * 16 + 16])
            ok = (x >= 0) & (y >= 0) & (x <= W - 2) & (y <= H - 2)
            assert 0 <= sx[r, ch] <= W - 32 and 0 <= sy[r, ch] <= H - rows[r, ch]
            assert (x[ok] >= sx[r, ch]).all() and (x[ok] + 1 <= sx[r, ch] + 31).all()
            assert (y[ok] >= sy[r, ch]).all() and (y[ok] + 1 <= sy[r, ch] + rows[r, ch] - 1).all()
        if kind in ("identity", "lens"):
            assert (rows[:, : W // 16] > 0).mean() > 0.95, kind
        if kind == "barrel":
            assert (rows == 4).any() and (rows == 3).any()
        if kind == "identity":  # every lane on the same two source rows
            assert (rows[:, : W // 16] == 2).all()
        if kind == "random":
            assert (rows == 0).all()
        assert (rows[:, W // 16 :] == 0).all()  # the partial chunk: pixel by pixel
    tiny = remap.remap_spans(*_remap_maps("identity", 3, 40), 40, 3)
    assert (tiny[2] == 0).all()  # fewer than 4 source rows: no span


@pytest.mark.parametrize("kind", ["ordinary", "hostile", "empty"])
def test_matched_best(kind):
    """The features with a hypothesis and their best disparity, against numpy: NaN / inf
    slots 0 carried as they are, negative counts (unselected) left out, no features."""
    rng = np.random.default_rng(8)
    F = 0 if kind == "empty" else 50
    count = rng.integers(-1, 4, F).astype(np.int32)
    disparity = rng.uniform(0, 60, (F, 4)).astype(np.float32)
    if kind == "hostile":
        disparity[:5, 0] = [np.nan, np.inf, -np.inf, 0.0, -3.5]
        count[:5] = 1
    got = hypotheses.matched_best(count, disparity)
    want = ref.matched_best(count, disparity)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)
    assert kind == "empty" or 0 < got[0].size < F


@pytest.mark.parametrize("kind", ["ordinary", "hostile", "empty"])
def test_back_check_pixels_and_drop(kind):
    """The left-right check's start pixels and verdict against numpy: rounding half to even,
    pixels leaving the image on either side, NaN / inf disparities, ties at the tolerance."""
    rng = np.random.default_rng(5)
    F, K, W = 60, 4, 50
    px = np.stack([rng.integers(0, W, F), rng.integers(0, 30, F)], axis=1).astype(np.int32)
    idx = np.sort(rng.choice(F, 0 if kind == "empty" else 40, replace=False)).astype(np.int64)
    d_best = rng.uniform(0, 30, idx.size).astype(np.float32)
    d_back = d_best.astype(np.float64) + rng.choice([0.0, 0.25, 0.5, 0.75, -0.5, -2.0], idx.size)
    if kind == "hostile":
        d_best[:6] = [2.5, 3.5, np.nan, np.inf, -np.inf, 60.0]  # halves, NaN, inf, far left
        d_back[6] = np.nan
        px[idx[7], 0] = 0
        d_best[7] = 0.4
    inside = None
    for sign in (-1, 1):
        got = hypotheses.back_check_pixels(px, idx, d_best, sign, W)
        want = ref.back_check_pixels(px, idx, d_best, sign, W)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        inside = got[2]
    if kind == "hostile":
        assert not inside[2:5].any()  # NaN / inf disparities never count as inside
    arrays = [rng.uniform(0, 1, (F, K)).astype(np.float32) for _ in range(3)]
    count = rng.integers(1, K + 1, F).astype(np.int32)
    mine = [a.copy() for a in arrays] + [count.copy()]
    theirs = [a.copy() for a in arrays] + [count.copy()]
    n = hypotheses.back_check_drop(d_back, d_best, inside, 0.5, idx, *mine)
    assert n == ref.back_check_drop(d_back, d_best, inside, 0.5, idx, *theirs)
    for g, w in zip(mine, theirs, strict=True):
        np.testing.assert_array_equal(g, w)
    if kind != "empty":
        assert 0 < n < idx.size
