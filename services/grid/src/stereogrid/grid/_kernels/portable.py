"""The plain twins of vector's LLVM operations: the same names, arguments and values, in plain
@njit code that any target compiles (what STEREOGRID_SIMD=off runs, and the only path where
the hand-written one cannot be built). Each does vector's operations in the same order with the
same IEEE expressions, so the kernels built on either module give identical grids."""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.grid._kernels.cells import add_cell
from stereogrid.grid._kernels.lanes import (
    F_B,
    F_FS,
    F_INV,
    F_O,
    F_T,
    I_IDX,
    I_REM,
    I_SS,
    LANES,
)


@njit(cache=True, nogil=True, inline="always")
def clamp(v, lo, hi):
    """min(max(v, lo), hi)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True, nogil=True, inline="always")
def row4(flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi, whole):
    """vector.row4: cells flat[idx + m], m = 0..nk (nk < 4), each with r2 * kr2 < thr gets value
    (saturated to [lo, hi]); returns how many did. (whole only says how vector may store.)"""
    n = 0
    for m in range(nk + 1):
        wc = (fk0 + float(m)) - gc
        dd = dab + wc * uc
        r2 = (sab + wc * wc) - dd * dd
        # branch-free: a cell outside the beam is written back unchanged
        inside = r2 * kr2 < thr
        old = np.int32(flat[idx + m])
        flat[idx + m] = clamp(old + value, lo, hi) if inside else old
        n += inside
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
    """vector.walk_lanes: every lane walks as many crossings as the lane with the fewest left
    (each cell walked gets miss), and the bit mask of the lanes with none left comes back.

    Lane after lane, each in scalar registers: the vector code goes step after step, lane after
    lane, but every update of a walk is the same (miss, after the first touch's trim), so a
    cell gets the same sequence of operations in either order."""
    forgetting = mark.ndim == 3
    mflat = mark.reshape(-1)
    k = lane_i[I_REM * LANES]
    for lane in range(1, LANES):
        k = min(k, lane_i[I_REM * LANES + lane])
    mask = 0
    for lane in range(LANES):
        tx = lane_f[F_T * LANES + lane]
        ty = lane_f[(F_T + 1) * LANES + lane]
        tz = lane_f[(F_T + 2) * LANES + lane]
        bx = lane_f[F_B * LANES + lane]
        by = lane_f[(F_B + 1) * LANES + lane]
        bz = lane_f[(F_B + 2) * LANES + lane]
        ox = lane_f[F_O * LANES + lane]
        oy = lane_f[(F_O + 1) * LANES + lane]
        oz = lane_f[(F_O + 2) * LANES + lane]
        invx = lane_f[F_INV * LANES + lane]
        invy = lane_f[(F_INV + 1) * LANES + lane]
        invz = lane_f[(F_INV + 2) * LANES + lane]
        fsx = lane_f[F_FS * LANES + lane]
        fsy = lane_f[(F_FS + 1) * LANES + lane]
        fsz = lane_f[(F_FS + 2) * LANES + lane]
        ssx = lane_i[I_SS * LANES + lane]
        ssy = lane_i[(I_SS + 1) * LANES + lane]
        ssz = lane_i[(I_SS + 2) * LANES + lane]
        idx = lane_i[I_IDX * LANES + lane]
        for _ in range(k):
            add_cell(flat, mflat, idx, miss, lo, hi, keep, stamp, forgetting)
            # the one-ray walk's order: x when tx <= ty and tx <= tz, else y when ty <= tz
            if tx <= ty and tx <= tz:
                idx += ssx
                bx += fsx
                tx = (bx - ox) * invx
            elif ty <= tz:
                idx += ssy
                by += fsy
                ty = (by - oy) * invy
            else:
                idx += ssz
                bz += fsz
                tz = (bz - oz) * invz
        lane_f[F_T * LANES + lane] = tx
        lane_f[(F_T + 1) * LANES + lane] = ty
        lane_f[(F_T + 2) * LANES + lane] = tz
        lane_f[F_B * LANES + lane] = bx
        lane_f[(F_B + 1) * LANES + lane] = by
        lane_f[(F_B + 2) * LANES + lane] = bz
        lane_i[I_IDX * LANES + lane] = idx
        rem = lane_i[I_REM * LANES + lane] - k
        lane_i[I_REM * LANES + lane] = rem
        if rem == 0:
            mask |= 1 << lane
    return mask


@njit(cache=True, nogil=True, inline="always")
def lowest_bit(mask):
    """vector.lowest_bit: the index of mask's lowest set bit (mask != 0)."""
    b = 0
    while (mask >> b) & 1 == 0:
        b += 1
    return b
