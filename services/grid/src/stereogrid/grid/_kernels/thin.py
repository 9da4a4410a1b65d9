"""Thin rays: one cell wide, each cell the ray crosses updated once (traverse's exact walk).

Plain points rays (miss along, hit at the end; thin_points) walk LANES at a time in vector
lanes (lanes, vector.walk_lanes), in an order of their own; every miss of a call comes before its
hits, so that order cannot change the result. Sensor-model rays (thin_model) go one at a time,
each cell taking the pattern's value at its centre's distance along the ray.

Each kernel is built twice from one source: on vector's hand-written operations (thin_points,
thin_model) and on their plain twins (thin_points_portable, thin_model_portable); the two give
the same grids. Arguments are arguments' records (Cells, PointRays, ModelRays) and the slab.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stereogrid.grid._kernels import portable, vector
from stereogrid.grid._kernels.cells import add_forgetting, add_plain
from stereogrid.grid._kernels.lanes import (
    F_ROWS,
    I_IDX,
    I_REM,
    I_ROWS,
    LANES,
    lane_finish,
    lane_load,
)
from stereogrid.grid._kernels.plan import ORDER_MIN, ray_order
from stereogrid.grid._kernels.traverse import INF, ahead_offset, origin_starts, ray_start


def _build(ops):
    """(thin_points, thin_model) over ops, the module of the low-level operations (vector or
    portable)."""

    # No jitted function of this closure may be called from another one: numba's cache key of
    # a closure pickles its cells, and a dispatcher pickles with a uuid new in every process, so
    # the caller would never be found in the cache and would compile again at every start
    # (10-20 s of a restarted grid's start-up, and a new cache entry each time).

    @njit(cache=True, nogil=True)
    def thin_points(cells, rays, x_lo, x_hi):
        """Plain thin rays (PointRays) into the slab [x_lo, x_hi) of cells.grid; returns the
        number of cell updates. Every visited cell but the last gets rays.miss; the last gets
        rays.hit when the ray ends inside the grid (and hit_ok), else the miss. LANES rays walk
        at once (walk_lanes); a lane that ends takes the next ray. All misses come first, then
        the hits, so the order in which cells are reached does not matter (saturating additions
        of one sign commute). With a 3D mark (forgetting), a cell's old evidence is trimmed on
        its first touch this sensing."""
        grid, mark, lo, hi, keep, stamp = cells
        g0s, g1s, hit_ok, miss, hit = rays
        forgetting = mark.ndim == 3
        nx, ny, nz = grid.shape
        flat = grid.reshape(-1)
        mflat = mark.reshape(-1)
        stx = ny * nz
        sty = nz
        n = g1s.shape[0]
        updates = 0
        one_origin = g0s.shape[0] == 1
        o_in, starts = origin_starts(g0s, nx, ny, nz)
        hits = np.empty(n, np.int64)  # cells that get the hit, after every miss
        n_hits = 0
        lane_f = np.empty(F_ROWS * LANES)
        lane_i = np.empty(I_ROWS * LANES, np.int64)
        lane_hit = np.zeros(LANES, np.bool_)  # the lane's last cell gets the hit
        free = np.empty(LANES, np.int64)  # lanes without a ray
        for lane in range(LANES):
            free[lane] = LANES - 1 - lane
        n_free = LANES
        order = ray_order(g0s, g1s) if n >= ORDER_MIN else np.arange(n)
        q = 0
        while True:
            # Fill the free lanes with the next rays that have crossings to walk.
            while n_free > 0 and q < n:
                r = order[q]
                q += 1
                ro = 0 if one_origin else r
                ox = g0s[ro, 0]
                oy = g0s[ro, 1]
                oz = g0s[ro, 2]
                ex = g1s[r, 0]
                ey = g1s[r, 1]
                ez = g1s[r, 2]
                ok_hit = hit_ok[r]
                if ex == ox and ey == oy and ez == oz:
                    # A zero-length ray: a hit in its own cell.
                    ci = math.floor(ox)
                    cj = math.floor(oy)
                    ck = math.floor(oz)
                    inside = 0 <= ci < nx and 0 <= cj < ny and 0 <= ck < nz
                    if ok_hit and inside and x_lo <= ci < x_hi:
                        hits[n_hits] = ci * stx + cj * sty + ck
                        n_hits += 1
                        updates += 1
                    continue
                ok, i, j, k, steps, hit_here, dx, dy, dz, invx, invy, invz = ray_start(
                    ox, oy, oz, ex, ey, ez, nx, ny, nz, x_lo, x_hi, o_in, starts
                )
                if not ok:
                    continue
                updates += steps + 1
                idx = i * stx + j * sty + k
                if steps == 0:
                    if hit_here and ok_hit:
                        hits[n_hits] = idx
                        n_hits += 1
                    else:
                        if forgetting:
                            add_forgetting(flat, mflat, idx, miss, lo, hi, keep, stamp)
                        else:
                            ops.add_clamped(flat, idx, miss, lo, hi)
                    continue
                n_free -= 1
                lane = free[n_free]
                lane_load(
                    lane_f, lane_i, lane, idx, i, j, k, ox, oy, oz, dx, dy, dz, invx, invy, invz,
                    stx, sty,
                )  # fmt: skip
                lane_i[I_REM * LANES + lane] = steps
                lane_hit[lane] = hit_here and ok_hit
            if n_free > 0:
                break  # out of rays: the busy lanes finish one by one below
            # Walk every lane until one reaches its last cell (the cells walked get the miss).
            ended = ops.walk_lanes(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp)
            while ended != 0:
                lane = ops.lowest_bit(ended)
                ended &= ended - 1
                last = lane_i[I_IDX * LANES + lane]
                if lane_hit[lane]:
                    hits[n_hits] = last
                    n_hits += 1
                else:
                    if forgetting:
                        add_forgetting(flat, mflat, last, miss, lo, hi, keep, stamp)
                    else:
                        ops.add_clamped(flat, last, miss, lo, hi)
                free[n_free] = lane
                n_free += 1
        busy = np.ones(LANES, np.bool_)
        busy[free[:n_free]] = False
        for lane in range(LANES):
            if busy[lane]:
                steps = lane_i[I_REM * LANES + lane]
                last = lane_finish(
                    flat, mflat, lane_f, lane_i, lane, steps, miss, lo, hi, keep, stamp,
                    forgetting,
                )  # fmt: skip
                if lane_hit[lane]:
                    hits[n_hits] = last
                    n_hits += 1
                else:
                    if forgetting:
                        add_forgetting(flat, mflat, last, miss, lo, hi, keep, stamp)
                    else:
                        ops.add_clamped(flat, last, miss, lo, hi)
        for h in range(n_hits):
            if forgetting:
                add_forgetting(flat, mflat, hits[h], hit, lo, hi, keep, stamp)
            else:
                ops.add_clamped(flat, hits[h], hit, lo, hi)
        return updates

    @njit(cache=True, nogil=True)
    def thin_model(cells, rays, table, x_lo, x_hi):
        """Sensor-model thin rays (ModelRays) into the slab [x_lo, x_hi) of cells.grid; returns
        the number of cell updates. A cell whose centre projects to distance d >= 0 along the
        ray gets table[level, row_start + floor(d * kd)] inside the ray's row, ray after ray."""
        grid, mark, lo, hi, keep, stamp = cells
        g0s = rays.g0s
        g1s = rays.g1s
        dirs = rays.dirs
        lvl = rays.level
        row_start = rays.row_start
        row_len = rays.row_len
        kd = rays.kd
        # Forgetting is decided by mark's type (3D: one stamp per cell; 1D: none), so each case
        # compiles to its own loop without a per-cell branch.
        forgetting = mark.ndim == 3
        nx, ny, nz = grid.shape
        flat = grid.reshape(-1)
        mflat = mark.reshape(-1)
        stx = ny * nz
        sty = nz
        updates = 0
        one_origin = g0s.shape[0] == 1  # one origin (1, 3) for every ray
        # One origin inside the grid: every ray starts at t = 0 in a cell that depends only on the
        # sign of its step along each axis (what _index_at gives there), found once here.
        o_in, starts = origin_starts(g0s, nx, ny, nz)
        for r in range(g1s.shape[0]):
            ro = 0 if one_origin else r
            ox = g0s[ro, 0]
            oy = g0s[ro, 1]
            oz = g0s[ro, 2]
            if g1s[r, 0] == ox and g1s[r, 1] == oy and g1s[r, 2] == oz:
                continue  # a zero-length ray has no direction to project on
            ok, i, j, k, steps, _, dx, dy, dz, invx, invy, invz = ray_start(
                ox, oy, oz, g1s[r, 0], g1s[r, 1], g1s[r, 2], nx, ny, nz, x_lo, x_hi, o_in, starts
            )
            if not ok:
                continue
            sx = 1 if dx > 0.0 else -1
            sy = 1 if dy > 0.0 else -1
            sz = 1 if dz > 0.0 else -1
            # Next crossing of each axis: plane c + 1 going up, plane c going down.
            bx = i + (1 if dx > 0.0 else 0)
            by = j + (1 if dy > 0.0 else 0)
            bz = k + (1 if dz > 0.0 else 0)
            tx = (bx - ox) * invx if dx != 0.0 else INF
            ty = (by - oy) * invy if dy != 0.0 else INF
            tz = (bz - oz) * invz if dz != 0.0 else INF
            idx = i * stx + j * sty + k
            ssx = sx * stx
            ssy = sy * sty
            ahead = ahead_offset(dx, dy, dz, stx, sty)
            ux = dirs[r, 0]
            uy = dirs[r, 1]
            uz = dirs[r, 2]
            rs = row_start[r]
            rl = row_len[r]
            kr = kd[r]
            q = lvl[r]
            ci = i
            cj = j
            ck = k
            # each axis's term of the centre's projection, recomputed (same expression) only
            # when that axis steps
            px = (ci + 0.5 - ox) * ux
            py = (cj + 0.5 - oy) * uy
            pz = (ck + 0.5 - oz) * uz
            for s in range(steps + 1):
                ops.prefetch(flat, idx + ahead)
                dd = px + py + pz
                if dd >= 0.0:
                    db = int(dd * kr)  # floor, dd >= 0
                    if db < rl:
                        value = table[q, rs + db]
                        if value != 0:
                            if forgetting:
                                add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp)
                            else:
                                add_plain(flat, mflat, idx, value, lo, hi, keep, stamp)
                            updates += 1
                if s == steps:
                    break
                if tx <= ty and tx <= tz:
                    idx += ssx
                    ci += sx
                    bx += sx
                    tx = (bx - ox) * invx
                    px = (ci + 0.5 - ox) * ux
                elif ty <= tz:
                    idx += ssy
                    cj += sy
                    by += sy
                    ty = (by - oy) * invy
                    py = (cj + 0.5 - oy) * uy
                else:
                    idx += sz
                    ck += sz
                    bz += sz
                    tz = (bz - oz) * invz
                    pz = (ck + 0.5 - oz) * uz
        return updates

    return thin_points, thin_model


thin_points, thin_model = _build(vector)
thin_points_portable, thin_model_portable = _build(portable)
POINTS = {"vector": thin_points, "portable": thin_points_portable}
MODEL = {"vector": thin_model, "portable": thin_model_portable}
