"""Ray planning: each sensor-model ray's table row, stretch and bins per cell (plan_rays), and
the order the kernels walk a call's rays in (ray_order)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Rays are walked in an order that keeps the cells being written in fewer cache lines: by
# azimuth about the grid's last axis (a run of cells along it shares a line), in bins of 5.6
# degrees, in their own order within a bin (on the bench's stereo cloud the points kernel is
# 5-15 % faster than in raster order, and no slower on a shuffled cloud).
ORDER_BINS, ORDER_MIN = 64, 2048
ORIGIN = np.zeros((1, 3))


@njit(cache=True, nogil=True)
def ray_order(g0s, g1s):
    """A permutation of the rays (g1s, from g0s (N, 3) or one (1, 3) origin): a stable counting
    sort by azimuth bin (of the diamond angle of (dx, dy), in [0, 4))."""
    n = g1s.shape[0]
    key = np.empty(n, np.int64)
    count = np.zeros(ORDER_BINS + 1, np.int64)
    for r in range(n):
        ro = 0 if g0s.shape[0] == 1 else r
        dx = g1s[r, 0] - g0s[ro, 0]
        dy = g1s[r, 1] - g0s[ro, 1]
        h = abs(dx) + abs(dy)
        if h == 0.0:
            da = 0.0
        elif dy >= 0.0:
            da = dy / h if dx >= 0.0 else 1.0 - dx / h
        else:
            da = 2.0 - dy / h if dx < 0.0 else 3.0 + dx / h
        k = min(int(da * (ORDER_BINS / 4.0)), ORDER_BINS - 1)
        key[r] = k
        count[k + 1] += 1
    for k in range(ORDER_BINS):
        count[k + 1] += count[k]
    order = np.empty(n, np.int64)
    for r in range(n):
        k = key[r]
        order[count[k]] = r
        count[k] += 1
    return order


@njit(cache=True, nogil=True)
def plan_rays(
    origins,
    endpoints,
    weights,
    disparities,
    levels,
    max_disparity,
    nominal_range_m,
    row_start_t,
    row_len_t,
    r_prefix,
    r_bins_per_cell,
    grid_origin,
    cell_size,
):
    """One pass of grid.plan_model_rays (the same expressions): per kept ray its cell-unit origin,
    unit direction, pattern length, table row, d and r bins per cell, largest radius and level.
    Rays with no evidence (level 0, disparity past the model's, zero length, or a disparity more
    than 4x off its endpoint's range) are left out; returns the arrays trimmed to the kept rays."""
    n = endpoints.shape[0]
    g0 = np.empty((n, 3))
    dirs = np.empty((n, 3))
    lengths = np.empty(n)
    row_start = np.empty(n, np.int64)
    row_len = np.empty(n, np.int64)
    kd = np.empty(n)
    kr = np.empty(n)
    r_ray = np.empty(n)
    level = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        D = max(1, np.int64(np.rint(disparities[i])))
        q = np.int64(np.rint(weights[i] * (levels - 1)))
        vx = endpoints[i, 0] - origins[i, 0]
        vy = endpoints[i, 1] - origins[i, 1]
        vz = endpoints[i, 2] - origins[i, 2]
        dist = math.sqrt(vx * vx + vy * vy + vz * vz)
        if not (q > 0 and max_disparity >= D and dist > 0):
            continue
        stretch = dist / nominal_range_m[D]
        if not (stretch > 0.25 and stretch < 4.0):
            continue
        g0[m, 0] = (origins[i, 0] - grid_origin[0]) / cell_size
        g0[m, 1] = (origins[i, 1] - grid_origin[1]) / cell_size
        g0[m, 2] = (origins[i, 2] - grid_origin[2]) / cell_size
        dirs[m, 0] = vx / dist
        dirs[m, 1] = vy / dist
        dirs[m, 2] = vz / dist
        rl = row_len_t[D]
        rs = row_start_t[D]
        row_len[m] = rl
        row_start[m] = rs
        lengths[m] = rl * stretch
        kd[m] = 1.0 / stretch
        k = r_bins_per_cell / stretch
        kr[m] = k
        r_ray[m] = r_prefix[rs + rl - 1] / k
        level[m] = q
        m += 1
    return (
        g0[:m].copy(), dirs[:m].copy(), lengths[:m].copy(), row_start[:m].copy(),
        row_len[:m].copy(), kd[:m].copy(), kr[:m].copy(), r_ray[:m].copy(), level[:m].copy(),
    )  # fmt: skip
