"""The interest operator's kernels: raw interest of the windows, high-pass, the windows kept."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def interest_raw(img, w, full, x_off=0, nx_max=-1):
    """Raw interest of each non-overlapping w x w window: (H // w, W // w) float64.

    Mean squared difference of adjacent pixels inside the window, horizontally (full=False) or the
    minimum over the horizontal, vertical and two diagonal directions (full=True). NaN when the
    window holds a NaN pixel.

    x_off, nx_max: the windows from column x_off on, at most nx_max of them (< 0: all), the same
    values as for the view img[:, x_off:] (whose strides cost the loops their vectors: 50 against
    31 us for the office's half image).
    """
    H, W = img.shape
    if x_off < 0:
        raise ValueError("interest_raw: x_off must not be negative")
    ny = H // w
    nx = max(W - x_off, 0) // w
    if nx_max >= 0:
        nx = min(nx, nx_max)
    out = np.full((ny, nx), np.nan)
    n_hv = w * (w - 1)
    n_dg = (w - 1) * (w - 1)
    if not full and w == 4:
        # the default: each window's three differences per row as one expression, its rows
        # added in order; the loop over the windows of a row reads them as strided vectors
        for by in range(ny):
            r0, r1, r2, r3 = img[4 * by], img[4 * by + 1], img[4 * by + 2], img[4 * by + 3]
            o = out[by]
            for bx in range(nx):
                x = x_off + 4 * bx
                acc = 0.0
                for row in (r0, r1, r2, r3):
                    d0 = row[x + 1] - row[x]
                    d1 = row[x + 2] - row[x + 1]
                    d2 = row[x + 3] - row[x + 2]
                    acc += (np.float64(d0 * d0) + np.float64(d1 * d1)) + np.float64(d2 * d2)
                o[bx] = acc / n_hv
        return out
    if not full and nx > 0:
        # row by row: the row's squared differences in one (vector) pass, then each window's
        # share of them; NaN pixels make their windows' sums NaN
        span = nx * w
        dsq = np.empty(span)
        acc = np.empty(nx)
        q = dsq.reshape(nx, w)  # q[bx, k]: the k-th difference of window bx
        for by in range(ny):
            acc[:] = 0.0
            for y in range(by * w, by * w + w):
                row = img[y, x_off : x_off + span]
                for x in range(span - 1):
                    d = row[x + 1] - row[x]
                    dsq[x] = d * d
                for bx in range(nx):
                    sh = 0.0
                    for k in range(w - 1):
                        sh += q[bx, k]
                    acc[bx] += sh
            for bx in range(nx):
                out[by, bx] = acc[bx] / n_hv
        return out
    for by in range(ny):
        y0 = by * w
        for bx in range(nx):
            x0 = x_off + bx * w
            sh = 0.0
            for y in range(y0, y0 + w):
                for x in range(x0, x0 + w - 1):
                    d = img[y, x + 1] - img[y, x]
                    sh += d * d
            if math.isnan(sh):
                continue
            if not full:
                out[by, bx] = sh / n_hv
                continue
            sv = 0.0
            sd1 = 0.0
            sd2 = 0.0
            for y in range(y0, y0 + w - 1):
                for x in range(x0, x0 + w):
                    d = img[y + 1, x] - img[y, x]
                    sv += d * d
                for x in range(x0, x0 + w - 1):
                    d1 = img[y + 1, x + 1] - img[y, x]
                    d2 = img[y + 1, x] - img[y, x + 1]
                    sd1 += d1 * d1
                    sd2 += d2 * d2
            v = sh / n_hv
            v = min(v, sv / n_hv)
            v = min(v, sd1 / n_dg)
            v = min(v, sd2 / n_dg)
            out[by, bx] = v
    return out


@njit(cache=True, inline="always")
def _highpass_at(raw, i, j):
    """highpass' value at window (i, j), any window (the edges' fewer neighbours included)."""
    ny, nx = raw.shape
    v = raw[i, j]
    if math.isnan(v):
        return np.nan
    s = 0.0
    n = 0
    for di in range(-1, 2):
        for dj in range(-1, 2):
            if di == 0 and dj == 0:
                continue
            ii = i + di
            jj = j + dj
            if 0 <= ii < ny and 0 <= jj < nx:
                u = raw[ii, jj]
                if not math.isnan(u):
                    s += u
                    n += 1
    return v - s / n if n > 0 else np.nan


@njit(cache=True)
def highpass(raw):
    """Each window's raw interest minus the mean of its (up to 8) finite neighbours.

    NaN where the window is NaN or has no finite neighbour.
    """
    ny, nx = raw.shape
    out = np.empty((ny, nx))
    for i in range(ny):
        if i == 0 or i == ny - 1 or nx < 3:
            for j in range(nx):
                out[i, j] = _highpass_at(raw, i, j)
            continue
        a, b, c = raw[i - 1], raw[i], raw[i + 1]
        o = out[i]
        o[0] = _highpass_at(raw, i, 0)
        o[nx - 1] = _highpass_at(raw, i, nx - 1)
        # inside: every neighbour exists; a NaN one adds 0.0 (no change: s is never -0.0) and
        # no count, branch-free, in _highpass_at's order (the same sums)
        for j in range(1, nx - 1):
            s = 0.0
            n = 0
            for u in (a[j - 1], a[j], a[j + 1], b[j - 1], b[j + 1], c[j - 1], c[j], c[j + 1]):
                known = u == u
                s += u if known else 0.0
                n += 1 if known else 0
            v = b[j]
            o[j] = v - s / n if (n > 0) & (v == v) else np.nan
    return out


@njit(cache=True)
def chosen_windows(raw, hp, min_raw, w, off, x_off, x_lo, x_hi):
    """The windows the interest operator keeps, in row-major order: high-pass > 0, raw interest
    >= min_raw and the centre pixel (bx * w + off + x_off, by * w + off) with x_lo <= x < x_hi.

    Returns (px (F, 2) int32, strength (F,) float32 high-pass, raw (F,) float32).
    """
    ny, nx = hp.shape
    n = 0
    for by in range(ny):
        for bx in range(nx):
            x = bx * w + off + x_off
            n += (
                1 if (hp[by, bx] > 0.0) & (raw[by, bx] >= min_raw) & (x_lo <= x) & (x < x_hi) else 0
            )
    px = np.empty((n, 2), dtype=np.int32)
    strength = np.empty(n, dtype=np.float32)
    rawv = np.empty(n, dtype=np.float32)
    j = 0
    for by in range(ny):
        for bx in range(nx):
            x = bx * w + off + x_off
            if (hp[by, bx] > 0.0) & (raw[by, bx] >= min_raw) & (x_lo <= x) & (x < x_hi):
                px[j, 0] = x
                px[j, 1] = by * w + off
                strength[j] = hp[by, bx]
                rawv[j] = raw[by, bx]
                j += 1
    return px, strength, rawv


@njit(cache=True)
def strong_windows(strength, factor):
    """strength >= factor * median(strength) (the interest operator's strong features); numpy's
    median (the two middle values' float32 mean for an even count)."""
    n = strength.shape[0]
    out = np.empty(n, np.bool_)
    if n == 0:
        return out
    t = factor * float(np.median(strength))
    for i in range(n):
        out[i] = strength[i] >= t
    return out
