"""Plain numpy references for the planner's kernels (slow, obvious, independent of the kernels'
data layout)."""

from __future__ import annotations

import math

import numpy as np


def occupancy_prims(boxes, cyls, pts):
    """Largest primitive probability holding each robot-frame point (N, 3)."""
    best = np.zeros(len(pts))
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    for b in boxes:
        inside = (b[0] <= x) & (x < b[3]) & (b[1] <= y) & (y < b[4]) & (b[2] <= z) & (z < b[5])
        best = np.where(inside, np.maximum(best, b[6]), best)
    for c in cyls:
        inside = ((x - c[0]) ** 2 + (y - c[1]) ** 2 <= c[3] ** 2) & (c[2] <= z) & (z < c[2] + c[4])
        best = np.where(inside, np.maximum(best, c[5]), best)
    return best


def rasterize(boxes, cyls, cs, nh, R, kz0, nzr, sxy, sz):
    """(nh, W, W, nzr) mean occupancy of each voxel's sub-samples (see _kernels.rasterize)."""
    W = 2 * R + 1
    a = np.arange(W)
    c = np.arange(nzr)
    u = (np.arange(sxy) + 0.5) / sxy
    w = (np.arange(sz) + 0.5) / sz
    # sub-sample coordinates in the anchor frame
    X = ((a[:, None] - R - 0.5) + u[None, :]).reshape(-1) * cs  # (W * sxy)
    Z = ((kz0 + c[:, None]) + w[None, :]).reshape(-1) * cs  # (nzr * sz)
    gx, gy, gz = np.meshgrid(X, X, Z, indexing="ij")
    out = np.zeros((nh, W, W, nzr))
    for h in range(nh):
        th = 2 * math.pi * h / nh
        xr = math.cos(th) * gx + math.sin(th) * gy
        yr = -math.sin(th) * gx + math.cos(th) * gy
        occ = occupancy_prims(boxes, cyls, np.stack([xr, yr, gz], -1).reshape(-1, 3))
        occ = occ.reshape(W, sxy, W, sxy, nzr, sz)
        out[h] = occ.mean(axis=(1, 3, 5))
    return out


def pose_log_free(p_eff, prior, dense_h, R, kz0, kg, i, j):
    """S = sum log(1 - p * r) over the voxels of one dense heading template (W, W, nzr) anchored
    at fine cell (i, j); prior outside the grid."""
    a, b, c = np.nonzero(dense_h > 0)
    r = dense_h[a, b, c].astype(np.float64)
    ci, cj, ck = i + a - R, j + b - R, kg + kz0 + c
    nx, ny, nz = p_eff.shape
    inside = (ci >= 0) & (cj >= 0) & (ck >= 0) & (ci < nx) & (cj < ny) & (ck < nz)
    p = np.full(len(r), prior, dtype=np.float64)
    p[inside] = p_eff[ci[inside], cj[inside], ck[inside]]
    with np.errstate(divide="ignore"):
        return float(np.log1p(-p * r).sum())


def heading_index(yaw, nh):
    return math.floor(yaw * nh / (2 * math.pi) + 0.5) % nh


def max_pool2(a):
    nx, ny = a.shape
    out = np.zeros(((nx + 1) // 2, (ny + 1) // 2), dtype=a.dtype)
    for di in (0, 1):
        for dj in (0, 1):
            sub = a[di::2, dj::2]
            out[: sub.shape[0], : sub.shape[1]] = np.maximum(
                out[: sub.shape[0], : sub.shape[1]], sub
            )
    return out
