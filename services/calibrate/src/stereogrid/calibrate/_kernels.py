# ruff: noqa: RUF046  (int() around math.floor keeps numba types explicit)
"""numba kernels of flatfish: the spot operator, the local-maximum catalogue, spot refinement.

Private: `spots.py` validates its inputs before calling these. Each kernel has a plain numpy
reference in tests/calibrate/test_kernels.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True)
def row_prefix(img):
    """(H, W+1) prefix sums of each row of img and of its squares."""
    H, W = img.shape
    p = np.zeros((H, W + 1))
    p2 = np.zeros((H, W + 1))
    for y in range(H):
        s = 0.0
        s2 = 0.0
        for x in range(W):
            v = img[y, x]
            s += v
            s2 += v * v
            p[y, x + 1] = s
            p2[y, x + 1] = s2
    return p, p2


@njit(cache=True, inline="always")
def _disc(p, p2, halfw, R, y, x, H, W):
    """Sum, sum of squares and count of the pixels of a disc (row half-widths halfw[0..R])
    centred at (x, y), skipping the part beyond the image (zero weight)."""
    s = 0.0
    s2 = 0.0
    n = 0
    y0 = max(0, y - R)
    y1 = min(H - 1, y + R)
    for yy in range(y0, y1 + 1):
        w = halfw[abs(yy - y)]
        lo = max(0, x - w)
        hi = min(W - 1, x + w)
        if hi >= lo:
            s += p[yy, hi + 1] - p[yy, lo]
            s2 += p2[yy, hi + 1] - p2[yy, lo]
            n += hi - lo + 1
    return s, s2, n


@njit(cache=True, parallel=True)
def spot_operator(img, radii, halfws, reach, inner_frac, outer_frac, gap, outer):
    """Spotness at every pixel over a ladder of disc radii.

    radii: (K,) disc radii; halfws: (K, Rmax+1) row half-widths of each disc; reach: (K,) the
    row reach floor(radius) of each disc. Hypothesis k uses disc k as the spot interior and
    disc outer[k] minus disc gap[k] as the surrounding annulus (indices into the ladder).
    score = annulus mean - interior mean - inner_frac * interior sd - outer_frac * annulus sd.
    Returns (spotness, best radius, interior mean, annulus mean), float64 (H, W) each; hypotheses
    are scored only for k with outer[k] >= 0.
    """
    H, W = img.shape
    p, p2 = row_prefix(img)
    K = radii.shape[0]
    best = np.full((H, W), -np.inf)
    best_r = np.zeros((H, W))
    m_in = np.zeros((H, W))
    m_out = np.zeros((H, W))
    for y in prange(H):
        sums = np.zeros(K)
        sq = np.zeros(K)
        cnt = np.zeros(K, dtype=np.int64)
        for x in range(W):
            for k in range(K):
                s, s2, n = _disc(p, p2, halfws[k], reach[k], y, x, H, W)
                sums[k] = s
                sq[k] = s2
                cnt[k] = n
            for k in range(K):
                o = outer[k]
                if o < 0:
                    continue
                g = gap[k]
                n_i = cnt[k]
                n_o = cnt[o] - cnt[g]
                if n_i < 1 or n_o < 1:
                    continue
                mi = sums[k] / n_i
                vi = max(sq[k] / n_i - mi * mi, 0.0)
                mo = (sums[o] - sums[g]) / n_o
                vo = max((sq[o] - sq[g]) / n_o - mo * mo, 0.0)
                score = (mo - mi) - inner_frac * math.sqrt(vi) - outer_frac * math.sqrt(vo)
                if score > best[y, x]:
                    best[y, x] = score
                    best_r[y, x] = radii[k]
                    m_in[y, x] = mi
                    m_out[y, x] = mo
    return best, best_r, m_in, m_out


@njit(cache=True)
def local_maxima(score, radius, min_score, min_sep):
    """(N, 2) int64 (x, y) of pixels whose score exceeds min_score and every other score within
    max(min_sep, radius/2) pixels (ties go to the first in raster order)."""
    H, W = score.shape
    out = np.empty((H * W // 4 + 1, 2), dtype=np.int64)
    n = 0
    for y in range(H):
        for x in range(W):
            s = score[y, x]
            if not s > min_score:
                continue
            rr = max(min_sep, int(math.floor(0.5 * radius[y, x])))
            ok = True
            for yy in range(max(0, y - rr), min(H - 1, y + rr) + 1):
                for xx in range(max(0, x - rr), min(W - 1, x + rr) + 1):
                    if yy == y and xx == x:
                        continue
                    t = score[yy, xx]
                    if t > s or (t == s and (yy < y or (yy == y and xx < x))):
                        ok = False
                        break
                if not ok:
                    break
            if ok and n < out.shape[0]:
                out[n, 0] = x
                out[n, 1] = y
                n += 1
    return out[:n]


@njit(cache=True)
def refine_spot(img, x0, y0, fg, bg, max_reach, grow):
    """Darkness-weighted centroid of the dark blob around (x0, y0).

    The blob is the 4-connected set of pixels darker than (fg + bg) / 2 reachable from (x0, y0)
    within max_reach pixels, grown by `grow` pixels; weights clip((bg - I) / (bg - fg), 0, 1).
    Returns (cx, cy, area, flags): flags bit 1 = blob touches the image border, bit 2 = blob
    reaches max_reach (merged or not a spot), bit 4 = no contrast.
    """
    H, W = img.shape
    if not bg - fg > 1e-6:
        return np.nan, np.nan, 0, 4
    thr = 0.5 * (fg + bg)
    size = 2 * max_reach + 1
    mark = np.zeros((size, size), dtype=np.uint8)
    stack = np.empty((size * size, 2), dtype=np.int64)
    flags = 0
    if img[y0, x0] > thr:
        return np.nan, np.nan, 0, 2
    top = 0
    stack[0, 0] = x0
    stack[0, 1] = y0
    top = 1
    mark[max_reach, max_reach] = 1
    area = 0
    while top > 0:
        top -= 1
        x = stack[top, 0]
        y = stack[top, 1]
        area += 1
        if x == 0 or y == 0 or x == W - 1 or y == H - 1:
            flags |= 1
        for d in range(4):
            xx = x + (1 if d == 0 else (-1 if d == 1 else 0))
            yy = y + (1 if d == 2 else (-1 if d == 3 else 0))
            if xx < 0 or yy < 0 or xx >= W or yy >= H:
                continue
            lx = xx - x0 + max_reach
            ly = yy - y0 + max_reach
            if lx < 0 or ly < 0 or lx >= size or ly >= size:
                flags |= 2
                continue
            if mark[ly, lx] == 0 and img[yy, xx] <= thr:
                mark[ly, lx] = 1
                stack[top, 0] = xx
                stack[top, 1] = yy
                top += 1
    # grow the blob by `grow` pixels (square dilation) and take the weighted centroid
    sw = 0.0
    sx = 0.0
    sy = 0.0
    span = bg - fg
    for ly in range(size):
        for lx in range(size):
            near = False
            for dy in range(-grow, grow + 1):
                yy = ly + dy
                if yy < 0 or yy >= size:
                    continue
                for dx in range(-grow, grow + 1):
                    xx = lx + dx
                    if xx < 0 or xx >= size:
                        continue
                    if mark[yy, xx]:
                        near = True
                        break
                if near:
                    break
            if not near:
                continue
            gx = lx - max_reach + x0
            gy = ly - max_reach + y0
            if gx < 0 or gy < 0 or gx >= W or gy >= H:
                continue
            w = (bg - img[gy, gx]) / span
            if w <= 0.0:
                continue
            if w > 1.0:
                w = 1.0
            sw += w
            sx += w * gx
            sy += w * gy
    if sw <= 0.0:
        return np.nan, np.nan, area, flags | 4
    return sx / sw, sy / sw, area, flags


@njit(cache=True)
def radial_inverse(u, v, ax, ay, aspect, coeffs, roll, s0x, s0y, iters):
    """Pattern (spot) coordinates of pixels under a flatfish radial fit.

    Pixel radius R = |(u - ax, (v - ay) / aspect)| = sum_i coeffs[i] rho^(i+1) is solved for the
    spot radius rho by Newton's method; the direction is turned by -roll. NaN where it fails.
    """
    H, W = u.shape
    sx = np.empty((H, W))
    sy = np.empty((H, W))
    n = coeffs.shape[0]
    cr = math.cos(roll)
    sr = math.sin(roll)
    for y in range(H):
        prev = -1.0
        for x in range(W):
            du = u[y, x] - ax
            dv = (v[y, x] - ay) / aspect
            R = math.sqrt(du * du + dv * dv)
            # start from the previous pixel's answer (neighbours differ little), else linear
            rho = prev if prev >= 0.0 else R / coeffs[0]
            for _ in range(iters):
                val = 0.0
                der = 0.0
                for i in range(n - 1, -1, -1):
                    val = (val + coeffs[i]) * rho
                    der = der * rho + (i + 1) * coeffs[i]
                if abs(der) < 1e-12:
                    break
                step = (val - R) / der
                rho -= step
                if abs(step) < 1e-12 * (1.0 + rho):
                    break
            val = 0.0
            der = 0.0
            for i in range(n - 1, -1, -1):
                val = (val + coeffs[i]) * rho
                der = der * rho + (i + 1) * coeffs[i]
            if not (abs(val - R) < 1e-6 * (1.0 + R)) or der <= 0.0 or rho < 0.0:
                sx[y, x] = np.nan
                sy[y, x] = np.nan
                prev = -1.0
                continue
            prev = rho
            if R > 1e-12:
                ux = du / R
                uy = dv / R
            else:
                ux = 0.0
                uy = 0.0
            # pixel direction → pattern direction: rotate by -roll
            ex = cr * ux + sr * uy
            ey = -sr * ux + cr * uy
            sx[y, x] = s0x + rho * ex
            sy[y, x] = s0y + rho * ey
    return sx, sy
