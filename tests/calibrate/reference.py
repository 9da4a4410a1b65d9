"""Plain numpy (and scipy.ndimage) references of the calibrate kernels."""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage


def disc(r: float) -> np.ndarray:
    R = math.floor(r)
    y, x = np.mgrid[-R : R + 1, -R : R + 1]
    return (x * x + y * y <= r * r).astype(np.float64)


def ref_spotness(img, radii, inner_frac, outer_frac, gap_steps, outer_steps):
    """Spotness by correlating the image with disc masks (zeros beyond the image)."""
    img = np.asarray(img, dtype=np.float64)
    ones = np.ones_like(img)
    sums, sqs, cnts = [], [], []
    for r in radii:
        m = disc(r)
        sums.append(ndimage.correlate(img, m, mode="constant", cval=0.0))
        sqs.append(ndimage.correlate(img * img, m, mode="constant", cval=0.0))
        cnts.append(ndimage.correlate(ones, m, mode="constant", cval=0.0))
    best = np.full(img.shape, -np.inf)
    best_r = np.zeros(img.shape)
    for k in range(len(radii) - outer_steps):
        o, g = k + outer_steps, k + gap_steps
        mi = sums[k] / cnts[k]
        vi = np.maximum(sqs[k] / cnts[k] - mi * mi, 0)
        no = cnts[o] - cnts[g]
        mo = (sums[o] - sums[g]) / no
        vo = np.maximum((sqs[o] - sqs[g]) / no - mo * mo, 0)
        s = (mo - mi) - inner_frac * np.sqrt(vi) - outer_frac * np.sqrt(vo)
        better = s > best
        best = np.where(better, s, best)
        best_r = np.where(better, radii[k], best_r)
    return best, best_r


def ref_local_maxima(score, radius, min_score, min_sep):
    H, W = score.shape
    out = []
    for y in range(H):
        for x in range(W):
            s = score[y, x]
            if not s > min_score:
                continue
            rr = max(min_sep, math.floor(0.5 * radius[y, x]))
            win = score[max(0, y - rr) : y + rr + 1, max(0, x - rr) : x + rr + 1]
            if win.max() > s:
                continue
            # ties: the first in raster order wins
            ys, xs = np.nonzero(win == s)
            first = (ys[0] + max(0, y - rr), xs[0] + max(0, x - rr))
            if first == (y, x):
                out.append((x, y))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def ref_refine(img, x0, y0, fg, bg, grow):
    """Weighted centroid over the 4-connected dark blob at (x0, y0), grown by `grow` pixels."""
    img = np.asarray(img, dtype=np.float64)
    thr = 0.5 * (fg + bg)
    lab, _ = ndimage.label(img <= thr)  # 4-connectivity by default
    blob = lab == lab[y0, x0]
    grown = ndimage.binary_dilation(blob, structure=np.ones((2 * grow + 1, 2 * grow + 1)))
    w = np.clip((bg - img) / (bg - fg), 0, 1) * grown
    ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return (w * xs).sum() / w.sum(), (w * ys).sum() / w.sum(), int(blob.sum())


def ref_radial_inverse(u, v, ax, ay, aspect, coeffs, roll, s0x, s0y):
    """Pattern coordinates by bisection on the radial polynomial (monotonic branch)."""
    du, dv = u - ax, (v - ay) / aspect
    R = np.hypot(du, dv)

    def poly(r):
        return sum(c * r ** (i + 1) for i, c in enumerate(coeffs))

    lo, hi = np.zeros_like(R), np.full_like(R, 1.0)
    while np.any(poly(hi) < R):
        hi = np.where(poly(hi) < R, hi * 2, hi)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        small = poly(mid) < R
        lo, hi = np.where(small, mid, lo), np.where(small, hi, mid)
    rho = 0.5 * (lo + hi)
    ang = np.arctan2(dv, du) - roll
    return s0x + rho * np.cos(ang), s0y + rho * np.sin(ang)
