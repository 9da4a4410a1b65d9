"""The left-right check's kernels and the hypotheses' gathering into rows."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def matched_best(count, disparity):
    """The features with a hypothesis (count > 0), ascending (int64), and their best one's
    disparity (slot 0, float32): where the left-right check starts."""
    n = 0
    for i in range(count.shape[0]):
        n += 1 if count[i] > 0 else 0
    idx = np.empty(n, np.int64)
    d = np.empty(n, np.float32)
    j = 0
    for i in range(count.shape[0]):
        if count[i] > 0:
            idx[j] = i
            d[j] = disparity[i, 0]
            j += 1
    return idx, d


@njit(cache=True)
def back_check_pixels(px, idx, d_best, sign, W):
    """The left-right check's start pixels: for the features px[idx] (x, y) with best disparity
    d_best (float32), xb = x + sign * round(d_best) (numpy's round half to even), or x itself
    where that leaves the 0 .. W - 1 columns or d_best is not finite (inside False). Returns
    (xb, y, inside)."""
    n = idx.shape[0]
    xb = np.empty(n, np.int64)
    y = np.empty(n, np.int64)
    inside = np.empty(n, np.bool_)
    for j in range(n):
        x = np.int64(px[idx[j], 0])
        d = d_best[j]
        finite = abs(d) <= 1e15  # NaN and inf fail; a finite d converts without overflow
        v = x + sign * np.int64(np.round(d)) if finite else x
        ok = finite & (v >= 0) & (v < W)
        inside[j] = ok
        xb[j] = v if ok else x
        y[j] = px[idx[j], 1]
    return xb, y, inside


@njit(cache=True)
def back_check_drop(d_back, d_best, inside, tol, idx, disparity, weight, measure, count):
    """The left-right check's verdict: feature idx[j] keeps its hypotheses when inside[j] and
    |d_back[j] - d_best[j]| <= tol (NaN fails); the others' rows are cleared in place (d, m NaN,
    w 0, count 0). Returns the number dropped."""
    dropped = 0
    K = disparity.shape[1]
    for j in range(idx.shape[0]):
        if inside[j] and abs(d_back[j] - np.float64(d_best[j])) <= tol:
            continue
        i = idx[j]
        for s in range(K):
            disparity[i, s] = np.nan
            weight[i, s] = 0.0
            measure[i, s] = np.nan
        count[i] = 0
        dropped += 1
    return dropped


@njit(cache=True)
def gather_hypotheses(d_l, w_l, m_l, px_l, d_r, w_r, m_r, px_r):
    """The hypotheses of both images' features as rows: the (F, K) slots holding a finite
    disparity, the left image's features first, each feature's in slot order (np.nonzero's
    order over the stacked arrays). Returns feature_id (uint32, its row among the stacked
    features), feature_px ((N, 2) float32: the rectified left-image pixel, x + d for a right-image
    feature), disparity, weight, measure (float32) and rank (uint8, the slot)."""
    F_l, K = d_l.shape
    F_r = d_r.shape[0]
    n = 0
    for i in range(F_l):
        for k in range(K):
            n += 1 if math.isfinite(d_l[i, k]) else 0
    for i in range(F_r):
        for k in range(K):
            n += 1 if math.isfinite(d_r[i, k]) else 0
    fid = np.empty(n, np.uint32)
    fpx = np.empty((n, 2), np.float32)
    disp = np.empty(n, np.float32)
    wgt = np.empty(n, np.float32)
    meas = np.empty(n, np.float32)
    rank = np.empty(n, np.uint8)
    j = 0
    for side in range(2):
        d, w, m, px = (d_l, w_l, m_l, px_l) if side == 0 else (d_r, w_r, m_r, px_r)
        for i in range(d.shape[0]):
            for k in range(K):
                v = d[i, k]
                if not math.isfinite(v):
                    continue
                fid[j] = i + (F_l if side else 0)
                x = np.float32(px[i, 0])
                fpx[j, 0] = x + v if side else x
                fpx[j, 1] = np.float32(px[i, 1])
                disp[j] = v
                wgt[j] = w[i, k]
                meas[j] = m[i, k]
                rank[j] = k
                j += 1
    return fid, fpx, disp, wgt, meas, rank
