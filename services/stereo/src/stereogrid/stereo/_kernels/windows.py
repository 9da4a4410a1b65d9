"""Sliding window sums (the correlator's pre-rejection and means adjustment)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def box_sum(img, h):
    """Sum over the (2h+1) x (2h+1) window centred on each pixel, by sliding sums.

    float64 (H, W); NaN where the window leaves the image or holds a NaN pixel.
    """
    H, W = img.shape
    out = np.full((H, W), np.nan)
    side = 2 * h + 1
    if side > H or side > W:
        return out
    col = np.zeros(W)  # vertical window sums of the current row
    bad = np.zeros(W, dtype=np.int32)  # NaN pixels inside them
    for y in range(side):
        for x in range(W):
            v = img[y, x]
            if math.isnan(v):
                bad[x] += 1
            else:
                col[x] += v
    for y in range(h, H - h):
        if y > h:
            for x in range(W):
                v_in = img[y + h, x]
                v_out = img[y - h - 1, x]
                if math.isnan(v_in):
                    bad[x] += 1
                else:
                    col[x] += v_in
                if math.isnan(v_out):
                    bad[x] -= 1
                else:
                    col[x] -= v_out
        s = 0.0
        nb = 0
        for x in range(side):
            s += col[x]
            nb += bad[x]
        if nb == 0:
            out[y, h] = s
        for x in range(h + 1, W - h):
            s += col[x + h] - col[x - h - 1]
            nb += bad[x + h] - bad[x - h - 1]
            if nb == 0:
                out[y, x] = s
    return out


@njit(cache=True, inline="always")
def _mark_rows(on, px):
    for j in range(px.shape[0]):
        y = px[j, 1]
        if 0 <= y < on.shape[0]:
            on[y] = True


@njit(cache=True)
def feature_rows(px_a, px_b, H):
    """The distinct rows 0 .. H - 1 holding a feature of px_a or px_b ((F, 2) (x, y)), ascending
    (int64): the rows box_sum_rows sums. Rows outside the image (given features) are left out."""
    on = np.zeros(H, np.bool_)
    _mark_rows(on, px_a)
    _mark_rows(on, px_b)
    rows = np.empty(H, np.int64)
    n = 0
    for y in range(H):
        rows[n] = y
        n += 1 if on[y] else 0
    return rows[:n].copy()


@njit(cache=True)
def box_sum_rows(img, h, rows):
    """box_sum on the listed rows only: the correlator needs the sums on the feature rows alone.

    rows: int64 row indices (any order, repeats allowed). Listed rows hold box_sum's values (NaN
    where undefined); the other rows are left uninitialised and must not be read.

    Each window sum is added up from its 2h+1 column sums in vector loops rather than slid along
    the row (a running sum's chain of dependent additions was most of the time); a NaN pixel
    makes exactly the sums of the windows holding it NaN. The same values for integer images.

    float32 (H, W): the sums are added in float64 and stored rounded to float32, the precision
    the correlator reads them in (half the memory to write and read).
    """
    H, W = img.shape
    out = np.empty((H, W), dtype=np.float32)
    side = 2 * h + 1
    for j in range(rows.shape[0]):
        y = rows[j]
        if 0 <= y < H:
            out[y, :] = np.nan
    if side > H or side > W:
        return out
    n = W - 2 * h  # windows along a row
    col = np.empty(W)
    done = np.zeros(H, dtype=np.bool_)
    for j in range(rows.shape[0]):
        y = rows[j]
        if y < h or y >= H - h or done[y]:
            continue
        done[y] = True
        o = out[y, h : W - h]
        if side == 9:  # the default window: each sum one expression (the loop's order)
            # the column sums in two passes of 5 and 4 rows (one loop over the ten rows took
            # longer: 93 against 86 us for an office image's 119 rows)
            r0, r1, r2, r3, r4 = img[y - 4], img[y - 3], img[y - 2], img[y - 1], img[y]
            for x in range(W):
                col[x] = (((np.float64(r0[x]) + r1[x]) + r2[x]) + r3[x]) + r4[x]
            r5, r6, r7, r8 = img[y + 1], img[y + 2], img[y + 3], img[y + 4]
            for x in range(W):
                col[x] = (((col[x] + r5[x]) + r6[x]) + r7[x]) + r8[x]
            for x in range(n):
                v = col[x] + col[x + 1]
                v = (((v + col[x + 2]) + col[x + 3]) + col[x + 4]) + col[x + 5]
                o[x] = ((v + col[x + 6]) + col[x + 7]) + col[x + 8]
            continue
        first = img[y - h]
        for x in range(W):
            col[x] = first[x]
        for r in range(y - h + 1, y + h + 1):
            row = img[r]
            for x in range(W):
                col[x] += row[x]
        for x in range(n):
            v = col[x]
            for q in range(1, side):
                v += col[x + q]
            o[x] = v
    return out
