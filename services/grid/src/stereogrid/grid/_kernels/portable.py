"""The plain twins of vector's LLVM operations: the same names, arguments and values, in plain
@njit code that any target compiles (what STEREOGRID_SIMD=off runs, and the only path where
the hand-written one cannot be built). Each does vector's operations in the same order with the
same IEEE expressions, so the kernels built on either module give identical grids."""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.grid._kernels.cells import add_cell
from stereogrid.grid._kernels.lanes import I_IDX, I_REM, LANES, lane_step


@njit(cache=True, nogil=True, inline="always")
def clamp(v, lo, hi):
    """min(max(v, lo), hi)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True, nogil=True, inline="always")
def row4(flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi):
    """vector.row4: cells flat[idx + m], m = 0..nk (nk < 4), each with r2 * kr2 < thr gets value
    (saturated to [lo, hi]); returns how many did."""
    n = 0
    for m in range(nk + 1):
        wc = (fk0 + float(m)) - gc
        dd = dab + wc * uc
        r2 = (sab + wc * wc) - dd * dd
        if r2 * kr2 < thr:
            flat[idx + m] = clamp(np.int32(flat[idx + m]) + value, lo, hi)
            n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def prefetch(arr, idx):
    """vector.prefetch is a hint only: nothing to do."""


@njit(cache=True, nogil=True, inline="always")
def add_clamped(arr, idx, value, lo, hi):
    """vector.add_clamped: arr[idx] = min(max(arr[idx] + value, lo), hi), in int32."""
    arr[idx] = clamp(np.int32(arr[idx]) + value, lo, hi)


@njit(cache=True, nogil=True)
def walk_lanes(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp):
    """vector.walk_lanes: every step updates each lane's cell (lane after lane) and moves every
    lane on by one crossing, until a lane has no crossing left; returns the bit mask of those."""
    forgetting = mark.ndim == 3
    mflat = mark.reshape(-1)
    while True:
        for lane in range(LANES):
            cell = lane_i[I_IDX * LANES + lane]
            add_cell(flat, mflat, cell, miss, lo, hi, keep, stamp, forgetting)
        mask = 0
        for lane in range(LANES):
            lane_step(lane_f, lane_i, lane)
            rem = lane_i[I_REM * LANES + lane] - 1
            lane_i[I_REM * LANES + lane] = rem
            if rem == 0:
                mask |= 1 << lane
        if mask != 0:
            return mask


@njit(cache=True, nogil=True, inline="always")
def lowest_bit(mask):
    """vector.lowest_bit: the index of mask's lowest set bit (mask != 0)."""
    b = 0
    while (mask >> b) & 1 == 0:
        b += 1
    return b
