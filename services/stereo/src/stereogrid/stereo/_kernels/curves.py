"""The plain correlators (the report's centred window, its 2D variant, shiftable windows) and the
structured search every correlator takes."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


class Search(NamedTuple):
    """One correlator search: each feature's (2h+1)^2 window compared with the windows at x + sign
    * d, d = d_lo .. d_lo + n_d - 1, of the other image; windows whose sums differ by more than
    thr_sum are pre-rejected (thr_sum > 0); the measure is means-adjusted (adjusted) or the plain
    SSD. sx, sy: the window shifts (match_curves_shiftable; match_curves_strip: sx, sy 0); slide,
    runs: match_curves_strip's options. Build it with make_search(), which gives every field the type
    the compiled kernels take."""

    d_lo: int
    n_d: int
    sign: int
    h: int
    thr_sum: float
    adjusted: bool
    sx: int = 0
    sy: int = 0
    slide: bool = False
    runs: bool = True


def make_search(
    d_lo, n_d, sign, h, thr_sum, adjusted, sx=0, sy=0, slide=False, runs=True
) -> Search:
    """A Search of Python ints, floats and bools (one compiled specialisation)."""
    return Search(
        int(d_lo), int(n_d), int(sign), int(h), float(thr_sum), bool(adjusted), int(sx), int(sy),
        bool(slide), bool(runs),
    )  # fmt: skip


@njit(cache=True)
def match_curves(src, dst, sum_src, sum_dst, px, py, search, out):
    """Match curve of each feature over disparities d_lo .. d_lo + n_d - 1.

    The feature's (2h+1)^2 window at (px[i], py[i]) in src is compared with the window at
    (px[i] + sign * d, py[i]) in dst. out[i, k] (float32) = measure / n for d = d_lo + k:
    adjusted: sum (a-b)^2 - (sum a - sum b)^2 / n; else sum (a-b)^2. NaN where not computed:
    window outside dst, unknown pixels, or window sums differing by more than thr_sum (when
    thr_sum > 0). Returns (computed, rejected by means, outside).
    """
    d_lo, n_d, sign, h, thr_sum, adjusted = search[:6]
    H, W = dst.shape
    n = float((2 * h + 1) * (2 * h + 1))
    computed = 0
    rejected = 0
    outside = 0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            out[i, k] = np.nan
        if y < h or y >= H - h or x < h or x >= src.shape[1] - h:
            outside += n_d
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < h or xb >= W - h:
                outside += 1
                continue
            sb = sum_dst[y, xb]
            if math.isnan(sb):
                continue
            if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                rejected += 1
                continue
            ssd = 0.0
            for dy in range(-h, h + 1):
                for dx in range(-h, h + 1):
                    diff = src[y + dy, x + dx] - dst[y + dy, xb + dx]
                    ssd += diff * diff
            if adjusted:
                ds = sa - sb
                ssd -= ds * ds / n
                if ssd < 0.0:
                    ssd = 0.0
            out[i, k] = ssd / n
            computed += 1
    return computed, rejected, outside


@njit(cache=True)
def match_volume_2d(src, dst, sum_src, sum_dst, px, py, search, max_dy, out):
    """The 2D correlator: out[i, k, j] = measure / n at disparity d_lo + k, vertical offset
    j - max_dy (the dst window sits max_dy rows lower for j = 2 max_dy). NaN where not computed.
    """
    d_lo, n_d, sign, h, thr_sum, adjusted = search[:6]
    H, W = dst.shape
    n = float((2 * h + 1) * (2 * h + 1))
    ndy = 2 * max_dy + 1
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            for j in range(ndy):
                out[i, k, j] = np.nan
        if y < h or y >= src.shape[0] - h or x < h or x >= src.shape[1] - h:
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < h or xb >= W - h:
                continue
            for j in range(ndy):
                yb = y + j - max_dy
                if yb < h or yb >= H - h:
                    continue
                sb = sum_dst[yb, xb]
                if math.isnan(sb):
                    continue
                if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                    continue
                ssd = 0.0
                for dy in range(-h, h + 1):
                    for dx in range(-h, h + 1):
                        diff = src[y + dy, x + dx] - dst[yb + dy, xb + dx]
                        ssd += diff * diff
                if adjusted:
                    ds = sa - sb
                    ssd -= ds * ds / n
                    if ssd < 0.0:
                        ssd = 0.0
                out[i, k, j] = ssd / n


@njit(cache=True)
def match_curves_shiftable(src, dst, sum_src, sum_dst, px, py, search, out):
    """As match_curves, but each position's measure is the best over the windows of side 2h+1
    that contain the feature pixel, offset by -sx .. sx columns and -sy .. sy rows (shiftable
    windows: a window need not straddle a depth edge). Pre-rejection uses the centred windows;
    windows holding a NaN pixel are skipped.
    """
    d_lo, n_d, sign, h, thr_sum, adjusted = search[:6]
    sx, sy = search.sx, search.sy
    H, W = dst.shape
    ws = 2 * h + 1
    n = float(ws * ws)
    rx = h + sx
    ry = h + sy
    cols = 2 * rx + 1
    rows = 2 * ry + 1
    dif = np.empty((rows, cols))
    colq = np.empty(cols)
    cold = np.empty(cols)
    computed = 0
    rejected = 0
    outside = 0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            out[i, k] = np.nan
        if y < ry or y >= H - ry or x < rx or x >= src.shape[1] - rx:
            outside += n_d
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < rx or xb >= W - rx:
                outside += 1
                continue
            sb = sum_dst[y, xb]
            if math.isnan(sb):
                continue
            if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                rejected += 1
                continue
            for dy in range(rows):
                for dx in range(cols):
                    dif[dy, dx] = src[y - ry + dy, x - rx + dx] - dst[y - ry + dy, xb - rx + dx]
            best = np.inf
            for oy in range(2 * sy + 1):
                for c in range(cols):
                    q = 0.0
                    e = 0.0
                    for rr in range(oy, oy + ws):
                        v = dif[rr, c]
                        q += v * v
                        e += v
                    colq[c] = q
                    cold[c] = e
                for ox in range(2 * sx + 1):
                    q = 0.0
                    e = 0.0
                    for c in range(ox, ox + ws):
                        q += colq[c]
                        e += cold[c]
                    m = q - e * e / n if adjusted else q
                    if m < best:
                        best = m
            if best == np.inf:
                continue
            if best < 0.0:
                best = 0.0
            out[i, k] = best / n
            computed += 1
    return computed, rejected, outside
