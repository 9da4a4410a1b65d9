"""peak_lanes' plain twins: the same names, arguments and values, lane by lane (no intrinsics)."""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.stereo._kernels.lanes import CHUNK


@njit(cache=True)
def peak_mask(curves, i, k0, D):
    """Bit m set where curves[i, k0 + m] (m < CHUNK, k0 + CHUNK <= D) is a peak (peak_lanes)."""
    bits = 0
    for m in range(CHUNK):
        k = k0 + m
        v = curves[i, k]
        lv = curves[i, k - 1] if k > 0 else np.float32(np.nan)
        rv = curves[i, k + 1] if k < D - 1 else np.float32(np.nan)
        ok = (v == v) & ((lv != lv) | (v < lv)) & ((rv != rv) | (v <= rv))
        bits |= (1 if ok else 0) << m
    return bits


@njit(cache=True)
def lowest_bit(m):
    """The position of m's lowest set bit (m != 0)."""
    k = 0
    while not (m >> k) & 1:
        k += 1
    return k


@njit(cache=True)
def bit_count(m):
    """The number of set bits of m (m >= 0)."""
    n = 0
    while m:
        m &= m - 1
        n += 1
    return n


@njit(cache=True)
def masked_min(curves, i, k0, mask):
    """The lowest of curves[i, k0 + m] over the lanes m set in mask (+inf when none), float32."""
    low = np.float32(np.inf)
    for m in range(CHUNK):
        v = curves[i, k0 + m]
        if (mask >> m) & 1 and v < low:
            low = v
    return low


@njit(cache=True)
def equal_mask(curves, i, k0, value):
    """Bit m set where curves[i, k0 + m] == value (float32; NaN never)."""
    bits = 0
    for m in range(CHUNK):
        bits |= (1 if curves[i, k0 + m] == value else 0) << m
    return bits


@njit(cache=True)
def less_mask(curves, i, k0, value):
    """Bit m set where curves[i, k0 + m] < value (float32; NaN never)."""
    bits = 0
    for m in range(CHUNK):
        bits |= (1 if curves[i, k0 + m] < value else 0) << m
    return bits
