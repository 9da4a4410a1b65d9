"""Forgetting's passes over the whole grid: the decay of the cells a sensing did not touch (or of
every cell), and the blur toward the six face neighbours."""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.grid._kernels.cells import decayed


@njit(cache=True, nogil=True)
def decay_unmarked(grid, mark, stamp, keep, x_lo, x_hi):
    """Trim every cell not marked in this sensing (mark != stamp); returns cells changed."""
    _, ny, nz = grid.shape
    changed = 0
    for i in range(x_lo, x_hi):
        for j in range(ny):
            for k in range(nz):
                v = np.int32(grid[i, j, k])
                if v != 0 and mark[i, j, k] != stamp:
                    nv = decayed(v, keep)
                    if nv != v:
                        grid[i, j, k] = nv
                        changed += 1
    return changed


@njit(cache=True, nogil=True)
def decay_all(grid, keep, x_lo, x_hi):
    _, ny, nz = grid.shape
    for i in range(x_lo, x_hi):
        for j in range(ny):
            for k in range(nz):
                v = np.int32(grid[i, j, k])
                if v != 0:
                    grid[i, j, k] = decayed(v, keep)


@njit(cache=True, nogil=True)
def blur6(src, dst, weight, x_lo, x_hi):
    """dst = src blended toward the mean of its 6 face neighbours (missing ones count as the cell
    itself): v + (mean - v) * weight / 65536, rounded toward v."""
    nx, ny, nz = src.shape
    for i in range(x_lo, x_hi):
        for j in range(ny):
            for k in range(nz):
                v = np.int32(src[i, j, k])
                s = np.int32(0)
                s += np.int32(src[i - 1, j, k]) if i > 0 else v
                s += np.int32(src[i + 1, j, k]) if i < nx - 1 else v
                s += np.int32(src[i, j - 1, k]) if j > 0 else v
                s += np.int32(src[i, j + 1, k]) if j < ny - 1 else v
                s += np.int32(src[i, j, k - 1]) if k > 0 else v
                s += np.int32(src[i, j, k + 1]) if k < nz - 1 else v
                diff = np.int64(s) - 6 * np.int64(v)  # 6 * (mean - v)
                step = (
                    diff * weight // (6 * 65536)
                    if diff >= 0
                    else -((-diff) * weight // (6 * 65536))
                )
                dst[i, j, k] = v + step
