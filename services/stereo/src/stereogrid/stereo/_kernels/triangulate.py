"""Triangulation of the hypotheses."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def triangulate_rows(px, d, fx, fy, cx, cy, baseline, T_wl):
    """Each hypothesis (pixel px (N, 2), disparity d (N,)) as a point of the left rectified
    camera, x = (u - cx) z / fx, y = (v - cy) z / fy, z = fx b / d, moved into the world by T_wl
    (4 x 4); and its depth at d + 1 and d - 1 px (inf where d - 1 <= 0).

    Rows without a finite positive disparity or a finite pixel are left out. Returns (kept row
    indices, endpoints (M, 3), depth (M,), depth bounds (M, 2)), float64.
    """
    N = d.shape[0]
    keep = np.empty(N, dtype=np.int64)
    m = 0
    for i in range(N):
        u = px[i, 0]
        v = px[i, 1]
        di = d[i]
        if math.isfinite(di) and di > 0.0 and math.isfinite(u) and math.isfinite(v):
            keep[m] = i
            m += 1
    keep = keep[:m]
    ends = np.empty((m, 3))
    depth = np.empty(m)
    bounds = np.empty((m, 2))
    fb = fx * baseline
    for j in range(m):
        i = keep[j]
        di = float(d[i])
        z = fb / di
        x = (float(px[i, 0]) - cx) * z / fx
        y = (float(px[i, 1]) - cy) * z / fy
        for r in range(3):
            ends[j, r] = T_wl[r, 0] * x + T_wl[r, 1] * y + T_wl[r, 2] * z + T_wl[r, 3]
        depth[j] = z
        bounds[j, 0] = fb / (di + 1.0)
        bounds[j, 1] = fb / max(di - 1.0, 1e-12) if di > 1.0 else np.inf
    return keep, ends, depth, bounds
