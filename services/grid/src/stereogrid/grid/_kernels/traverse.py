"""One thin ray's exact voxel traversal (Amanatides & Woo) and its set-up.

Boundary crossings of axis a happen at t_a(b) = (b - g0_a) * inv_a for integer planes b (computed
fresh, never accumulated); events are merged in t order with ties broken x, then y, then z. A
traversal restarted at a slab boundary recomputes the state the full traversal has there, with
the same formula.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INF = np.inf

# A ray's cells are mostly a plane apart (the grid's first axis is its slowest, and rays run
# along it), one cache line each, in a stride the hardware prefetchers do not follow: the thin
# kernels prefetch the cell this many steps ahead along the ray.
AHEAD_THIN = 16


@njit(cache=True, nogil=True, inline="always")
def index_at(g0, d, inv, t, n, inclusive):
    """Cell index on one axis at ray parameter t, having applied the crossings before t.

    inclusive: crossings at exactly t count as done (the start of a traversal); otherwise only
    crossings strictly before t (a restart at another axis's crossing, which wins ties).
    """
    p = g0 + t * d
    if d > 0.0:
        b = math.floor(p)
        if inclusive:
            while (b + 1 - g0) * inv <= t:
                b += 1
            while (b - g0) * inv > t:
                b -= 1
        else:
            while (b + 1 - g0) * inv < t:
                b += 1
            while (b - g0) * inv >= t:
                b -= 1
        c = b
    elif d < 0.0:
        b = math.floor(p) + 1
        if inclusive:
            while (b - 1 - g0) * inv <= t:
                b -= 1
            while (b - g0) * inv > t:
                b += 1
        else:
            while (b - 1 - g0) * inv < t:
                b -= 1
            while (b - g0) * inv >= t:
                b += 1
        c = b - 1
    else:
        c = math.floor(g0)
    if c < 0:
        c = 0
    elif c >= n:
        c = n - 1
    return c


@njit(cache=True, nogil=True, inline="always")
def start_cells(g0, n):
    """(index_at(g0, d, 1/d, 0, n, True) for d > 0 (and d = 0), the same for d < 0), for g0
    inside [0, n): the cell holding g0, or going down from exactly a boundary, the one below."""
    up = math.floor(g0)
    dn = up - 1 if up == g0 else up
    if dn < 0:
        dn = 0
    return up, dn


@njit(cache=True, nogil=True, inline="always")
def origin_starts(g0s, nx, ny, nz):
    """(o_in, starts): whether g0s is one origin (1, 3) inside the grid, and then start_cells of
    it along x, y and z as one 6-tuple (zeros otherwise)."""
    o_in = g0s.shape[0] == 1 and 0.0 <= g0s[0, 0] < nx and 0.0 <= g0s[0, 1] < ny
    o_in = o_in and 0.0 <= g0s[0, 2] < nz
    if not o_in:
        return False, (0, 0, 0, 0, 0, 0)
    return True, (
        start_cells(g0s[0, 0], nx) + start_cells(g0s[0, 1], ny) + start_cells(g0s[0, 2], nz)
    )


@njit(cache=True, nogil=True, inline="always")
def clip_axis(g0, d, inv, n, t0, t1):
    """Clip [t0, t1] to the slab [0, n] of one axis (inv = 1 / d); returns (t0, t1), t0 > t1
    when missed."""
    if d == 0.0:
        if g0 < 0.0 or g0 >= n:
            return 1.0, 0.0
        return t0, t1
    ta = (0.0 - g0) * inv
    tb = (n - g0) * inv
    if ta > tb:
        ta, tb = tb, ta
    if ta > t0:
        t0 = ta
    if tb < t1:
        t1 = tb
    return t0, t1


@njit(cache=True, nogil=True, inline="always")
def segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz):
    """(1/dx, 1/dy, 1/dz (0 for a zero component), t0, t1): the part of the segment
    o + t d, t in [0, 1], inside the grid; t0 >= t1 when it misses."""
    invx = 1.0 / dx if dx != 0.0 else 0.0
    invy = 1.0 / dy if dy != 0.0 else 0.0
    invz = 1.0 / dz if dz != 0.0 else 0.0
    t0, t1 = clip_axis(ox, dx, invx, nx, 0.0, 1.0)
    t0, t1 = clip_axis(oy, dy, invy, ny, t0, t1)
    t0, t1 = clip_axis(oz, dz, invz, nz, t0, t1)
    return invx, invy, invz, t0, t1


@njit(cache=True, nogil=True, inline="always")
def next_t(g0, d, inv, c):
    if d > 0.0:
        return (c + 1 - g0) * inv
    if d < 0.0:
        return (c - g0) * inv
    return INF


@njit(cache=True, nogil=True)
def ray_start(ox, oy, oz, ex, ey, ez, nx, ny, nz, x_lo, x_hi, o_in, starts):
    """Where thin ray (ox, oy, oz) -> (ex, ey, ez) (cell units, not of length zero) starts inside
    the slab [x_lo, x_hi): (ok, i, j, k, steps, hit_here, dx, dy, dz, invx, invy, invz). ok is
    False when it misses the slab; steps is the number of crossings to its last cell in the slab;
    hit_here says that cell holds its endpoint (inside the grid, not cut by the slab). With o_in
    (the one origin is inside the grid) starts holds start_cells' pairs for x, y and z."""
    dx = ex - ox
    dy = ey - oy
    dz = ez - oz
    invx, invy, invz, t0, t1 = segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz)
    if t0 >= t1:
        return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
    # The endpoint's own cell is the last only when the grid did not cut the ray short.
    ends_inside = t1 == 1.0
    if ends_inside:
        ends_inside = 0.0 <= ex < nx and 0.0 <= ey < ny and 0.0 <= ez < nz
    at_origin = o_in and t0 == 0.0
    i_up, i_dn, j_up, j_dn, k_up, k_dn = starts
    i = (i_dn if dx < 0.0 else i_up) if at_origin else index_at(ox, dx, invx, t0, nx, True)
    if i < x_lo or i >= x_hi:
        # Restart where the full traversal enters this slab, if it does.
        if dx > 0.0 and i < x_lo:
            ts = (x_lo - ox) * invx
            i = x_lo
        elif dx < 0.0 and i >= x_hi:
            ts = (x_hi - ox) * invx
            i = x_hi - 1
        else:
            return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
        if ts >= t1:
            return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
        j = index_at(oy, dy, invy, ts, ny, False)
        k = index_at(oz, dz, invz, ts, nz, False)
    elif at_origin:
        j = j_dn if dy < 0.0 else j_up
        k = k_dn if dz < 0.0 else k_up
    else:
        j = index_at(oy, dy, invy, t0, ny, True)
        k = index_at(oz, dz, invz, t0, nz, True)
    # Where the traversal stops: at t1, or where it leaves the slab (an x crossing, which
    # wins ties, so y and z count only their crossings strictly before it).
    te = t1
    last_here = True
    if dx > 0.0 and x_hi < nx:
        tl = (x_hi - ox) * invx
        if tl < t1:
            te = tl
            last_here = False
    elif dx < 0.0 and x_lo > 0:
        tl = (x_lo - ox) * invx
        if tl < t1:
            te = tl
            last_here = False
    ie = index_at(ox, dx, invx, te, nx, False) if last_here else (x_hi - 1 if dx > 0.0 else x_lo)
    je = index_at(oy, dy, invy, te, ny, False)
    ke = index_at(oz, dz, invz, te, nz, False)
    steps = abs(ie - i) + abs(je - j) + abs(ke - k)
    return True, i, j, k, steps, last_here and ends_inside, dx, dy, dz, invx, invy, invz


@njit(cache=True, nogil=True, inline="always")
def ahead_offset(dx, dy, dz, stx, sty):
    """The flat offset of the cell AHEAD_THIN steps further along the ray's dominant axis."""
    ka = AHEAD_THIN / max(abs(dx), abs(dy), abs(dz))
    return round(dx * ka) * stx + round(dy * ka) * sty + round(dz * ka)


@njit(cache=True, nogil=True)
def traverse_one(g0, g1, nx, ny, nz, out):
    """The cells one thin ray g0 -> g1 visits, in order, into out (K x 3); returns K."""
    ox, oy, oz = g0[0], g0[1], g0[2]
    dx, dy, dz = g1[0] - ox, g1[1] - oy, g1[2] - oz
    if dx == 0.0 and dy == 0.0 and dz == 0.0:
        ci, cj, ck = math.floor(ox), math.floor(oy), math.floor(oz)
        if 0 <= ci < nx and 0 <= cj < ny and 0 <= ck < nz:
            out[0, 0], out[0, 1], out[0, 2] = ci, cj, ck
            return 1
        return 0
    invx, invy, invz, t0, t1 = segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz)
    if t0 >= t1:
        return 0
    i = index_at(ox, dx, invx, t0, nx, True)
    j = index_at(oy, dy, invy, t0, ny, True)
    k = index_at(oz, dz, invz, t0, nz, True)
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    sz = 1 if dz > 0.0 else -1
    tx = next_t(ox, dx, invx, i)
    ty = next_t(oy, dy, invy, j)
    tz = next_t(oz, dz, invz, k)
    n = 0
    while n < out.shape[0]:
        out[n, 0], out[n, 1], out[n, 2] = i, j, k
        n += 1
        if tx <= ty and tx <= tz:
            if tx >= t1:
                break
            i += sx
            tx = next_t(ox, dx, invx, i)
        elif ty <= tz:
            if ty >= t1:
                break
            j += sy
            ty = next_t(oy, dy, invy, j)
        else:
            if tz >= t1:
                break
            k += sz
            tz = next_t(oz, dz, invz, k)
    return n
