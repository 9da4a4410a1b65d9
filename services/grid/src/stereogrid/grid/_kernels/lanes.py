"""The state of LANES thin rays walked at once, one per vector lane (thin.points' walk).

Per axis a, rows of lane_f (float64, LANES values a row): t of the next crossing (F_T + a), its
plane (F_B + a), the origin (F_O + a), 1 / direction (F_INV + a), the plane step +-1 (F_FS + a);
rows of lane_i (int64): the cell index (I_IDX), its step along each axis (I_SS + a), the prefetch
offset (I_AHEAD) and the crossings left (I_REM). The walk computes the same IEEE expressions as
the one-ray walk (traverse), so every lane visits exactly the cells that walk visits.
"""

from __future__ import annotations

from numba import njit

from stereogrid import simd
from stereogrid.grid._kernels.cells import add_cell
from stereogrid.grid._kernels.traverse import ahead_offset

# Sixteen where the target has AVX-512F (the walk's 15 rows of state: 30 of 32 zmm registers); eight
# elsewhere: sixteen float64 lanes are 4 ymm registers a row on AVX2, and the walk's state would
# spill (on the haswell target the bench cloud's thin rays go about 30 % faster with eight). The
# values do not depend on it (a walk's misses and a call's hits are each one value); the target
# is part of numba's cache key, so the cached kernels match.
LANES = 16 if simd.has_avx512() else 8
F_T, F_B, F_O, F_INV, F_FS, F_ROWS = 0, 3, 6, 9, 12, 15
I_IDX, I_SS, I_AHEAD, I_REM, I_ROWS = 0, 1, 4, 5, 6
# t and plane of an axis the ray does not move along: a crossing that never comes
NEVER = 1e300


@njit(cache=True, nogil=True, inline="always")
def lane_load(
    lane_f, lane_i, lane, idx, i, j, k, ox, oy, oz, dx, dy, dz, invx, invy, invz, stx, sty
):
    """Put a ray's traversal state at its first cell (i, j, k) = flat idx into lane `lane`."""
    for a in range(3):
        d = dx if a == 0 else (dy if a == 1 else dz)
        o = ox if a == 0 else (oy if a == 1 else oz)
        inv = invx if a == 0 else (invy if a == 1 else invz)
        c = i if a == 0 else (j if a == 1 else k)
        stride = stx if a == 0 else (sty if a == 1 else 1)
        r = a * LANES + lane
        if d != 0.0:
            # next crossing: plane c + 1 going up, plane c going down (t as the one-ray walk has it)
            b = c + 1 if d > 0.0 else c
            lane_f[F_T * LANES + r] = (b - o) * inv
            lane_f[F_B * LANES + r] = b
            lane_f[F_O * LANES + r] = o
            lane_f[F_INV * LANES + r] = inv
            lane_f[F_FS * LANES + r] = 1.0 if d > 0.0 else -1.0
            lane_i[I_SS * LANES + r] = stride if d > 0.0 else -stride
        else:
            lane_f[F_T * LANES + r] = NEVER
            lane_f[F_B * LANES + r] = NEVER
            lane_f[F_O * LANES + r] = 0.0
            lane_f[F_INV * LANES + r] = 1.0
            lane_f[F_FS * LANES + r] = 0.0
            lane_i[I_SS * LANES + r] = 0
    lane_i[I_IDX * LANES + lane] = idx
    lane_i[I_AHEAD * LANES + lane] = ahead_offset(dx, dy, dz, stx, sty)


@njit(cache=True, nogil=True, inline="always")
def lane_step(lane_f, lane_i, lane):
    """One crossing of lane `lane` (x when tx <= ty and tx <= tz, else y when ty <= tz, else z):
    its state moves to the next cell."""
    tx = lane_f[F_T * LANES + lane]
    ty = lane_f[(F_T + 1) * LANES + lane]
    tz = lane_f[(F_T + 2) * LANES + lane]
    a = 0 if (tx <= ty and tx <= tz) else (1 if ty <= tz else 2)
    r = a * LANES + lane
    lane_i[I_IDX * LANES + lane] += lane_i[I_SS * LANES + r]
    b = lane_f[F_B * LANES + r] + lane_f[F_FS * LANES + r]
    lane_f[F_B * LANES + r] = b
    lane_f[F_T * LANES + r] = (b - lane_f[F_O * LANES + r]) * lane_f[F_INV * LANES + r]


@njit(cache=True, nogil=True, inline="always")
def lane_finish(flat, mflat, lane_f, lane_i, lane, steps, miss, lo, hi, keep, stamp, forgetting):
    """The one-ray walk of lane `lane`'s last `steps` crossings (misses); returns its last cell."""
    for _ in range(steps):
        add_cell(flat, mflat, lane_i[I_IDX * LANES + lane], miss, lo, hi, keep, stamp, forgetting)
        lane_step(lane_f, lane_i, lane)
    return lane_i[I_IDX * LANES + lane]
