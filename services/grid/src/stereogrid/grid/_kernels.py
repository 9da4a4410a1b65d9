"""Private numba kernels behind stereogrid.grid's validated public API.

Geometry is in cell units: a point g = (x - origin) / cell_size, so cell (i, j, k) spans
[i, i+1) x [j, j+1) x [k, k+1) and its centre is (i + 0.5, j + 0.5, k + 0.5).

Every kernel takes a slab [x_lo, x_hi) of the grid's first axis and touches only cells inside it.
A thread per slab, each going through all rays in their order, gives every cell the same sequence of
saturating additions as one thread over the whole grid: results are identical for any thread count
and any slab boundaries.

Thin rays: exact voxel traversal (Amanatides & Woo). Boundary crossings of axis a happen at
t_a(b) = (b - g0_a) * inv_a for integer planes b (computed fresh, never accumulated), events are
merged in t order with ties broken x, then y, then z; a traversal restarted at a slab boundary
recomputes the state the full traversal has there, with the same formula.

Fat rays: a sweep over the cell planes perpendicular to the ray's dominant axis (the one that
makes the sections of the evidence cylinder least eccentric). On each plane only the rows and
columns inside the section's ellipse, bounded by the model's per-distance radius profile, are
visited; each visited cell's (d, r) is computed exactly from its centre and looked up in the model's
(d, r) table. Most planes lie inside one run of d bins whose evidence does not depend on r (the
model's runs, `model.run_tables`): there a cell needs only its r2 against the run's profile, and the
table lookups, the d bin and the square root drop out of the inner loop (same expressions, same
results).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

INF = np.inf


# ---------------------------------------------------------------- a four-cell vector row
#
# The fat kernel's commonest work is a row of 2-4 consecutive cells (the grid's last axis) that
# all get one value where r2 * kr^2 < thr. _row4 does such a row with four-lane vectors: the same
# IEEE double operations in the same order as the scalar code (LLVM does not contract or reorder
# them), and a masked load and store, so that only the cells inside are read or written (lanes
# past the row's end touch no memory, whatever lies there).

_I32 = ir.IntType(32)


def _lanes(builder, values):
    v = ir.Constant(ir.VectorType(values[0].type, len(values)), ir.Undefined)
    for i, x in enumerate(values):
        v = builder.insert_element(v, x, ir.Constant(_I32, i))
    return v


def _declare(builder, name, fnty):
    try:
        return builder.module.get_global(name)
    except KeyError:
        return ir.Function(builder.module, fnty, name=name)


@intrinsic
def _row4(typingctx, flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi):
    """Cells flat[idx + m], m = 0..nk (nk < 4) of one row, the scalar loop's expressions per cell:
    wc = (fk0 + m) - gc, d = dab + wc * uc, r2 = (sab + wc * wc) - d * d; a cell with
    r2 * kr2 < thr gets value, saturated to [lo, hi]. Returns how many cells did."""
    f8, i4, i8 = types.float64, types.int32, types.int64
    sig = types.int64(flat, i8, f8, f8, f8, f8, f8, i8, f8, f8, i4, i4, i4)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        _, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi = args
        v4d = ir.VectorType(ir.DoubleType(), 4)
        v16 = ir.VectorType(ir.IntType(16), 4)
        v32 = ir.VectorType(_I32, 4)
        v1 = ir.VectorType(ir.IntType(1), 4)

        def splat(x):
            return _lanes(builder, [x] * 4)

        # fk0 + m is exact (half-integers), as the scalar loop's fk += 1.0 steps are.
        wc = builder.fsub(
            builder.fadd(splat(fk0), ir.Constant(v4d, [0.0, 1.0, 2.0, 3.0])), splat(gc)
        )
        lane = ir.Constant(ir.VectorType(ir.IntType(64), 4), [0, 1, 2, 3])
        # Lanes past nk get wc * wc = inf: r2 = inf fails the test (kr2 > 0, thr finite).
        cw = builder.select(
            builder.icmp_signed("<=", lane, splat(nk)),
            builder.fmul(wc, wc),
            ir.Constant(v4d, [float("inf")] * 4),
        )
        dd = builder.fadd(splat(dab), builder.fmul(wc, splat(uc)))
        r2 = builder.fsub(builder.fadd(splat(sab), cw), builder.fmul(dd, dd))
        inside = builder.fcmp_ordered("<", builder.fmul(r2, splat(kr2)), splat(thr))
        load = _declare(
            builder, "llvm.masked.load.v4i16.p0",
            ir.FunctionType(v16, [v16.as_pointer(), _I32, v1, v16]),
        )  # fmt: skip
        store = _declare(
            builder, "llvm.masked.store.v4i16.p0",
            ir.FunctionType(ir.VoidType(), [v16, v16.as_pointer(), _I32, v1]),
        )  # fmt: skip
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), v16.as_pointer())
        align = ir.Constant(_I32, 2)
        old = builder.call(load, [ptr, align, inside, ir.Constant(v16, None)])
        v = builder.add(builder.sext(old, v32), splat(value))
        lo4, hi4 = splat(lo), splat(hi)
        v = builder.select(builder.icmp_signed("<", v, lo4), lo4, v)
        v = builder.select(builder.icmp_signed(">", v, hi4), hi4, v)
        builder.call(store, [builder.trunc(v, v16), ptr, align, inside])
        ctpop = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(4)])
        n = builder.call(ctpop, [builder.bitcast(inside, ir.IntType(4))])
        return builder.zext(n, ir.IntType(64))

    return sig, codegen


@intrinsic
def _prefetch(typingctx, arr, idx):
    """Hint that arr[idx] will soon be written (llvm.prefetch: never faults, any idx)."""
    sig = types.void(arr, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        i8p = ir.IntType(8).as_pointer()
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), i8p)
        fn = _declare(
            builder, "llvm.prefetch.p0", ir.FunctionType(ir.VoidType(), [i8p, _I32, _I32, _I32])
        )
        # write, high locality, data cache
        builder.call(fn, [ptr, ir.Constant(_I32, 1), ir.Constant(_I32, 3), ir.Constant(_I32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _add_clamped(typingctx, arr, idx, value, lo, hi):
    """arr[idx] = min(max(arr[idx] + value, lo), hi) for an int16 array, in int32, with no
    negative-index wraparound (idx is a valid flat index)."""
    i4 = types.int32
    sig = types.void(arr, types.int64, i4, i4, i4)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        _, idx, value, lo, hi = args
        ptr = builder.gep(ary.data, [idx])
        v = builder.add(builder.sext(builder.load(ptr, align=2), _I32), value)
        v = builder.select(builder.icmp_signed("<", v, lo), lo, v)
        v = builder.select(builder.icmp_signed(">", v, hi), hi, v)
        builder.store(builder.trunc(v, ir.IntType(16)), ptr, align=2)
        return context.get_dummy_value()

    return sig, codegen


# A ray's cells are mostly a plane apart (the grid's first axis is its slowest, and rays run
# along it), one cache line each, in a stride the hardware prefetchers do not follow: the kernels
# prefetch the cells this many steps ahead along the ray.
_AHEAD_THIN = 16
_AHEAD_FAT = 12


# ---------------------------------------------------------------- cell update


@njit(cache=True, nogil=True, inline="always")
def _decayed(v, keep):
    """v with a proportion trimmed: |v| * keep / 65536 rounded toward zero (keep < 65536)."""
    if v >= 0:
        return (v * keep) >> 16
    return -(((-v) * keep) >> 16)


# ---------------------------------------------------------------- thin-ray traversal state


@njit(cache=True, nogil=True, inline="always")
def _index_at(g0, d, inv, t, n, inclusive):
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
def _start_cells(g0, n):
    """(_index_at(g0, d, 1/d, 0, n, True) for d > 0 (and d = 0), the same for d < 0), for g0
    inside [0, n): the cell holding g0, or going down from exactly a boundary, the one below."""
    up = math.floor(g0)
    dn = up - 1 if up == g0 else up
    if dn < 0:
        dn = 0
    return up, dn


@njit(cache=True, nogil=True, inline="always")
def _clip(g0, d, inv, n, t0, t1):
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
def _next_t(g0, d, inv, c):
    if d > 0.0:
        return (c + 1 - g0) * inv
    if d < 0.0:
        return (c - g0) * inv
    return INF


# ---------------------------------------------------------------- thin rays


@njit(cache=True, nogil=True, inline="always")
def add_plain(flat, mflat, idx, value, lo, hi, keep, stamp):
    """Saturating add (no forgetting)."""
    v = np.int32(flat[idx]) + value
    if v < lo:
        v = lo
    elif v > hi:
        v = hi
    flat[idx] = v


@njit(cache=True, nogil=True, inline="always")
def add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp):
    """Saturating add after trimming the cell's old evidence on its first touch this sensing."""
    v = np.int32(flat[idx])
    if mflat[idx] != stamp:
        mflat[idx] = stamp
        v = _decayed(v, keep)
    v += value
    if v < lo:
        v = lo
    elif v > hi:
        v = hi
    flat[idx] = v


@njit(cache=True, nogil=True)
def _walk_points(
    flat,
    idx,
    steps,
    miss,
    lo,
    hi,
    ahead,
    tx,
    ty,
    tz,
    bx,
    by,
    bz,
    ox,
    oy,
    oz,
    invx,
    invy,
    invz,
    fsx,
    fsy,
    fsz,
    ssx,
    ssy,
    sz,
):
    """thin_rays' traversal in points mode without forgetting: `steps` cells from idx get miss;
    returns the last cell's index. Its own function, with the plane indices as floats (exact
    integers), so that the loop's few values stay in registers."""
    for _ in range(steps):
        _prefetch(flat, idx + ahead)
        _add_clamped(flat, idx, miss, lo, hi)
        if tx <= ty and tx <= tz:
            idx += ssx
            bx += fsx
            tx = (bx - ox) * invx
        elif ty <= tz:
            idx += ssy
            by += fsy
            ty = (by - oy) * invy
        else:
            idx += sz
            bz += fsz
            tz = (bz - oz) * invz
    return idx


@njit(cache=True, nogil=True)
def thin_rays(
    grid,
    mark,
    g0s,
    g1s,
    mode,
    values,
    lo,
    hi,
    keep,
    stamp,
    x_lo,
    x_hi,
    # mode 0 (points): values = [miss, hit]; hit_ok[r] says whether the last cell may get the hit.
    hit_ok,
    # mode 1 (model): per ray a level, a row of table1 (levels x d bins) and a bin scale.
    table1,
    lvl,
    row_start,
    row_len,
    kd,
    dirs,
):
    """Throw thin rays g0 -> g1 (cell units; g0 (N, 3), or (1, 3): one origin for all rays);
    returns the number of cell updates made.

    With a 3D mark (forgetting), a cell's old evidence is trimmed on its first touch this sensing.

    Mode 0: every visited cell but the last gets values[0]; the last gets values[1] when the ray
    ends inside the grid (and hit_ok), else values[0]. Mode 1: a cell whose centre projects to
    distance d >= 0 along the ray gets table1[lvl, row_start + floor(d * kd)] inside the row.
    """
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
    o_in = one_origin and 0.0 <= g0s[0, 0] < nx and 0.0 <= g0s[0, 1] < ny and 0.0 <= g0s[0, 2] < nz
    i_up, i_dn = _start_cells(g0s[0, 0], nx) if o_in else (0, 0)
    j_up, j_dn = _start_cells(g0s[0, 1], ny) if o_in else (0, 0)
    k_up, k_dn = _start_cells(g0s[0, 2], nz) if o_in else (0, 0)
    for r in range(g1s.shape[0]):
        ro = 0 if one_origin else r
        ox = g0s[ro, 0]
        oy = g0s[ro, 1]
        oz = g0s[ro, 2]
        dx = g1s[r, 0] - ox
        dy = g1s[r, 1] - oy
        dz = g1s[r, 2] - oz
        if dx == 0.0 and dy == 0.0 and dz == 0.0:
            # A zero-length ray: only its own cell, and only in points mode (a hit there).
            if mode == 0 and hit_ok[r]:
                ci = math.floor(ox)
                cj = math.floor(oy)
                ck = math.floor(oz)
                if 0 <= ci < nx and 0 <= cj < ny and 0 <= ck < nz and x_lo <= ci < x_hi:
                    if forgetting:
                        add_forgetting(
                            flat, mflat, ci * stx + cj * sty + ck, values[1], lo, hi, keep, stamp
                        )
                    else:
                        add_plain(
                            flat, mflat, ci * stx + cj * sty + ck, values[1], lo, hi, keep, stamp
                        )
                    updates += 1
            continue
        invx = 1.0 / dx if dx != 0.0 else 0.0
        invy = 1.0 / dy if dy != 0.0 else 0.0
        invz = 1.0 / dz if dz != 0.0 else 0.0
        t0, t1 = _clip(ox, dx, invx, nx, 0.0, 1.0)
        t0, t1 = _clip(oy, dy, invy, ny, t0, t1)
        t0, t1 = _clip(oz, dz, invz, nz, t0, t1)
        if t0 >= t1:
            continue
        # The endpoint's own cell gets the hit only when the grid did not cut the ray short.
        ends_inside = t1 == 1.0
        if ends_inside:
            ends_inside = 0.0 <= g1s[r, 0] < nx and 0.0 <= g1s[r, 1] < ny and 0.0 <= g1s[r, 2] < nz
        at_origin = o_in and t0 == 0.0
        i = (i_dn if dx < 0.0 else i_up) if at_origin else _index_at(ox, dx, invx, t0, nx, True)
        if i < x_lo or i >= x_hi:
            # Restart where the full traversal enters this slab, if it does.
            if dx > 0.0 and i < x_lo:
                ts = (x_lo - ox) * invx
                i = x_lo
            elif dx < 0.0 and i >= x_hi:
                ts = (x_hi - ox) * invx
                i = x_hi - 1
            else:
                continue
            if ts >= t1:
                continue
            j = _index_at(oy, dy, invy, ts, ny, False)
            k = _index_at(oz, dz, invz, ts, nz, False)
        elif at_origin:
            j = j_dn if dy < 0.0 else j_up
            k = k_dn if dz < 0.0 else k_up
        else:
            j = _index_at(oy, dy, invy, t0, ny, True)
            k = _index_at(oz, dz, invz, t0, nz, True)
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
        ie = (
            _index_at(ox, dx, invx, te, nx, False)
            if last_here
            else (x_hi - 1 if dx > 0.0 else x_lo)
        )
        je = _index_at(oy, dy, invy, te, ny, False)
        ke = _index_at(oz, dz, invz, te, nz, False)
        steps = abs(ie - i) + abs(je - j) + abs(ke - k)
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
        # The cell _AHEAD_THIN steps further along the ray's dominant axis (for prefetching).
        ka = _AHEAD_THIN / max(abs(dx), abs(dy), abs(dz))
        ahead = round(dx * ka) * stx + round(dy * ka) * sty + round(dz * ka)
        if mode == 0 and not forgetting:
            idx = _walk_points(
                flat, idx, steps, np.int32(values[0]), np.int32(lo), np.int32(hi), ahead, tx, ty,
                tz, float(bx), float(by), float(bz), ox, oy, oz, invx, invy, invz, float(sx),
                float(sy), float(sz), ssx, ssy, sz,
            )  # fmt: skip
            value = values[1] if (last_here and ends_inside and hit_ok[r]) else values[0]
            add_plain(flat, mflat, idx, value, lo, hi, keep, stamp)
            updates += steps + 1
        elif mode == 0:
            miss = values[0]
            for _ in range(steps):
                _prefetch(flat, idx + ahead)
                if forgetting:
                    add_forgetting(flat, mflat, idx, miss, lo, hi, keep, stamp)
                else:
                    add_plain(flat, mflat, idx, miss, lo, hi, keep, stamp)
                if tx <= ty and tx <= tz:
                    idx += ssx
                    bx += sx
                    tx = (bx - ox) * invx
                elif ty <= tz:
                    idx += ssy
                    by += sy
                    ty = (by - oy) * invy
                else:
                    idx += sz
                    bz += sz
                    tz = (bz - oz) * invz
            value = values[1] if (last_here and ends_inside and hit_ok[r]) else miss
            if forgetting:
                add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp)
            else:
                add_plain(flat, mflat, idx, value, lo, hi, keep, stamp)
            updates += steps + 1
        else:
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
                _prefetch(flat, idx + ahead)
                dd = px + py + pz
                if dd >= 0.0:
                    db = int(dd * kr)  # floor, dd >= 0
                    if db < rl:
                        value = table1[q, rs + db]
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
    invx = 1.0 / dx if dx != 0.0 else 0.0
    invy = 1.0 / dy if dy != 0.0 else 0.0
    invz = 1.0 / dz if dz != 0.0 else 0.0
    t0, t1 = _clip(ox, dx, invx, nx, 0.0, 1.0)
    t0, t1 = _clip(oy, dy, invy, ny, t0, t1)
    t0, t1 = _clip(oz, dz, invz, nz, t0, t1)
    if t0 >= t1:
        return 0
    i = _index_at(ox, dx, invx, t0, nx, True)
    j = _index_at(oy, dy, invy, t0, ny, True)
    k = _index_at(oz, dz, invz, t0, nz, True)
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    sz = 1 if dz > 0.0 else -1
    tx = _next_t(ox, dx, invx, i)
    ty = _next_t(oy, dy, invy, j)
    tz = _next_t(oz, dz, invz, k)
    n = 0
    while n < out.shape[0]:
        out[n, 0], out[n, 1], out[n, 2] = i, j, k
        n += 1
        if tx <= ty and tx <= tz:
            if tx >= t1:
                break
            i += sx
            tx = _next_t(ox, dx, invx, i)
        elif ty <= tz:
            if ty >= t1:
                break
            j += sy
            ty = _next_t(oy, dy, invy, j)
        else:
            if tz >= t1:
                break
            k += sz
            tz = _next_t(oz, dz, invz, k)
    return n


# ---------------------------------------------------------------- fat rays


# floor(x) = int(x + _OFF) - _OFF for x > -_OFF and ceil(x) = _OFF - int(_OFF - x) for x < _OFF: one
# truncating conversion instead of a rounding and a conversion. Only used for conservative bounds
# (with margins far above the 2^-28 rounding of the offset), in grids shorter than _OFF.
_OFF = 1 << 24


@njit(cache=True, nogil=True, boundscheck=False)
def fat_rays(
    grid,
    mark,
    g0s,
    dirs,
    lengths,
    table2,
    lvl,
    nr_prof,
    r_prefix,
    prof_sq,
    flat_value,
    run_end,
    row_start,
    row_len,
    kd,
    kr,
    r_ray,
    lo,
    hi,
    keep,
    stamp,
    x_lo,
    x_hi,
):
    """Throw fat rays: origin g0s, unit direction dirs, a row of the (level, d, r) table per ray.

    With the ray's axes ordered (a, b, c) = dominant first (ties to the lower axis) and w = the
    cell centre minus g0 in that order: d = (wa*ua + wb*ub) + wc*uc, s = (wa*wa + wb*wb) + wc*wc,
    r2 = max(s - d*d, 0). The cell is in the beam when 0 <= d, db = floor(d * kd) < row_len and
    r2 * kr^2 < nr_prof[db]^2; it then gets table2[level, row_start + db, rb] with
    rb = min(floor(sqrt(r2 * kr^2)), nr_prof[db] - 1). r_prefix (running max of nr_prof along a
    row) and r_ray (the ray's largest radius, cells) bound the sweep.

    Fast path: on a plane whose candidate cells all have d bins inside one run of r-constant bins
    (run_end, model.run_tables), every cell's value is that run's flat_value and the test reduces
    to r2 * kr^2 < prof_sq; a run, once found, serves every following plane of the ray it covers
    (its planes' axis parameter lies in [seg_lo, seg_hi]). The same floating-point expressions
    decide each cell on both paths, so the results equal the general path's exactly.
    """
    # Forgetting is decided by mark's type (3D: one stamp per cell; 1D: none), so each case
    # compiles to its own loop without a per-cell branch.
    forgetting = mark.ndim == 3
    nx, ny, nz = grid.shape
    flat = grid.reshape(-1)
    mflat = mark.reshape(-1)
    updates = 0
    for r in range(g0s.shape[0]):
        ux = dirs[r, 0]
        uy = dirs[r, 1]
        uz = dirs[r, 2]
        ax = abs(ux)
        ay = abs(uy)
        az = abs(uz)
        # (a, b, c): the sweep axis first. Strides in cells of the flat C-order grid.
        if ax >= ay and ax >= az:
            ga, gb, gc = g0s[r, 0], g0s[r, 1], g0s[r, 2]
            ua, ub, uc = ux, uy, uz
            na, nb, nc = nx, ny, nz
            sa, sb, sc = ny * nz, nz, 1
            xaxis = 0
        elif ay >= az:
            ga, gb, gc = g0s[r, 1], g0s[r, 0], g0s[r, 2]
            ua, ub, uc = uy, ux, uz
            na, nb, nc = ny, nx, nz
            sa, sb, sc = nz, ny * nz, 1
            xaxis = 1
        else:
            ga, gb, gc = g0s[r, 2], g0s[r, 0], g0s[r, 1]
            ua, ub, uc = uz, ux, uy
            na, nb, nc = nz, nx, ny
            sa, sb, sc = 1, ny * nz, nz
            xaxis = 1
        aua = abs(ua)
        # The cell _AHEAD_FAT planes further along the ray (for prefetching).
        ka = _AHEAD_FAT / aua
        ahead = _AHEAD_FAT * (sa if ua > 0.0 else -sa) + round(ub * ka) * sb + round(uc * ka) * sc
        rs = row_start[r]
        rl = row_len[r]
        q = lvl[r]
        kdr = kd[r]
        krr = kr[r]
        kr2 = krr * krr
        length = lengths[r]
        rmax = r_ray[r] * (1.0 + 1e-9) + 1e-7
        sina = math.sqrt(max(0.0, 1.0 - ua * ua))
        h = rmax * sina / aua
        a0 = ga
        a1 = ga + ua * length
        amin = min(a0, a1) - rmax * sina - 1e-7
        amax = max(a0, a1) + rmax * sina + 1e-7
        p_lo = max(0, math.ceil(amin - 0.5))
        p_hi = min(na - 1, math.floor(amax - 0.5))
        b_lo_cap = 0
        b_hi_cap = nb - 1
        if xaxis == 0:
            p_lo = max(p_lo, x_lo)
            p_hi = min(p_hi, x_hi - 1)
        else:
            # x is the b axis in both other orderings
            b_lo_cap = x_lo
            b_hi_cap = min(b_hi_cap, x_hi - 1)
        # Half-extents of a plane's section ellipse per unit radius: sqrt(1 - u_c^2) / |u_a| along
        # b, sqrt(1 - u_b^2) / |u_a| along c.
        inv_ua = 1.0 / ua
        eb_scale = math.sqrt(max(0.0, 1.0 - uc * uc)) / aua
        ec_scale = math.sqrt(max(0.0, 1.0 - ub * ub)) / aua
        inv_kr = 1.0 / krr
        inv_kd = 1.0 / kdr
        # A candidate cell of plane p has its centre within (eb, ec) (+ margins) of the axis point,
        # whose d is tp, so its d lies within delta of tp.
        delta = (rmax * eb_scale + 1e-6) * abs(ub) + (rmax * ec_scale + 1e-6) * abs(uc) + 1e-6
        klo = 0.0
        khi = 0.0
        seg_lo = 1.0  # the current run serves planes with seg_lo <= tp <= seg_hi (none yet)
        seg_hi = 0.0
        thr = 0.0
        value = np.int32(0)
        eb = 0.0
        ec = 0.0
        eb_lo = eb_hi = ec_lo = ec_hi = 0.0
        # Planes in order of increasing tp (the order of planes within a ray does not matter:
        # each cell is visited once per ray), so that a run, once found, serves the planes after.
        p = p_lo if ua > 0.0 else p_hi
        pstep = 1 if ua > 0.0 else -1
        fp = p + 0.5
        fstep = float(pstep)
        p -= pstep
        for _ in range(p_hi - p_lo + 1):
            p += pstep
            wa = fp - ga  # == p + 0.5 - ga exactly (fp steps by 1.0 through half-integers)
            fp += fstep
            tp = wa * inv_ua
            if tp + h < 0.0 or tp - h >= length:
                continue
            uniform = seg_lo <= tp <= seg_hi
            if not uniform:
                klo = (tp - delta) * kdr - 1e-6
                khi = (tp + delta) * kdr + 1e-6
                if klo > 0.0 and khi < rl:
                    b0 = int(klo)
                    last = run_end[rs + b0] - rs
                    if int(khi) <= last:
                        uniform = True
                        seg_lo = tp
                        seg_hi = ((last + 1) - 2e-6) * inv_kd - delta
                        # r_prefix is non-decreasing along d: its value at the run's far end
                        # bounds every plane the run serves.
                        dbt = math.floor((seg_hi + h) * kdr)
                        if dbt >= rl:
                            dbt = rl - 1
                        R = (r_prefix[rs + dbt] * inv_kr) * (1.0 + 1e-9) + 1e-7
                        eb = R * eb_scale
                        ec = R * ec_scale
                        # Bound offsets for the truncating floor/ceil below.
                        eb_lo = (_OFF + 0.5 + 1e-6) + eb
                        eb_hi = (_OFF - 0.5 + 1e-6) + eb
                        ec_lo = (_OFF + 0.5 + 1e-6) + ec
                        ec_hi = (_OFF - 0.5 + 1e-6) + ec
                        thr = prof_sq[rs + b0]
                        value = np.int32(flat_value[q, rs + b0])
            if uniform:
                if value == 0:
                    continue
                qb = gb + tp * ub
                qc = gc + tp * uc
                # ceil(qb - eb - 0.5 - 1e-6) and floor(qb + eb - 0.5 + 1e-6), to within 1e-8.
                jb_lo = max(b_lo_cap, _OFF - int(eb_lo - qb))
                jb_hi = min(b_hi_cap, int(qb + eb_hi) - _OFF)
                kc_lo = max(0, _OFF - int(ec_lo - qc))
                kc_hi = min(nc - 1, int(qc + ec_hi) - _OFF)
                waua = wa * ua
                wawa = wa * wa
                fk0 = kc_lo + 0.5
                fj = jb_lo + 0.5
                base = p * sa + jb_lo * sb + kc_lo * sc
                nk = kc_hi - kc_lo
                if sc == 1 and nk < 4 and not forgetting:
                    # Rows of consecutive cells, four lanes at a time (the same expressions).
                    v32 = np.int32(value)
                    lo32 = np.int32(lo)
                    hi32 = np.int32(hi)
                    for _ in range(jb_lo, jb_hi + 1):
                        _prefetch(flat, base + ahead)
                        wb = fj - gb
                        fj += 1.0
                        updates += _row4(
                            flat, base, waua + wb * ub, wawa + wb * wb, fk0, gc, uc, nk, kr2,
                            thr, v32, lo32, hi32,
                        )  # fmt: skip
                        base += sb
                    continue
                for _ in range(jb_lo, jb_hi + 1):
                    wb = fj - gb
                    fj += 1.0
                    dab = waua + wb * ub
                    sab = wawa + wb * wb
                    fk = fk0
                    idx = base
                    base += sb
                    for _ in range(kc_lo, kc_hi + 1):
                        wc = fk - gc
                        fk += 1.0
                        dd = dab + wc * uc
                        r2 = (sab + wc * wc) - dd * dd  # r2 < 0 passes, as max(r2, 0) would
                        if forgetting:
                            if r2 * kr2 < thr:
                                add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp)
                                updates += 1
                        else:
                            # Branch-free: a cell outside the beam is written back unchanged.
                            inside = r2 * kr2 < thr
                            old = np.int32(flat[idx])
                            v = min(max(old + value, lo), hi)
                            flat[idx] = v if inside else old
                            updates += inside
                        idx += sc
                continue
            # Two runs: the plane's cells have d bins in two adjacent runs (d < 0 and bins past
            # the row's end count as runs without evidence); a cell is in the first when
            # d * kd < bnd, i.e. floor(d * kd) < bnd.
            two = False
            bnd = 0.0
            thr_a = 0.0
            thr_b = 0.0
            val_a = np.int32(0)
            val_b = np.int32(0)
            top = int(khi)  # the plane's highest d bin, when khi > 0
            if klo < 0.0:
                if khi > 0.0 and top < rl and top <= run_end[rs] - rs:
                    two = True
                    thr_b = prof_sq[rs]
                    val_b = np.int32(flat_value[q, rs])
            else:
                b0 = int(klo)
                e0 = run_end[rs + b0] - rs
                if e0 >= 0 and top > e0:
                    if e0 + 1 >= rl:
                        two = True
                    elif top < rl and top <= run_end[rs + e0 + 1] - rs:
                        two = True
                        thr_b = prof_sq[rs + e0 + 1]
                        val_b = np.int32(flat_value[q, rs + e0 + 1])
                    if two:
                        bnd = float(e0 + 1)
                        thr_a = prof_sq[rs + b0]
                        val_a = np.int32(flat_value[q, rs + b0])
            if two and (val_a != 0 or val_b != 0):
                # The section's bounds exactly as on the general path.
                dbt = math.floor((tp + h) * kdr)
                if dbt >= rl:
                    dbt = rl - 1
                if dbt < 0:
                    continue
                rp = r_prefix[rs + dbt]
                if rp == 0:
                    continue
                R = (rp * inv_kr) * (1.0 + 1e-9) + 1e-7
                qb = gb + tp * ub
                qc = gc + tp * uc
                ebp = R * eb_scale
                ecp = R * ec_scale
                jb_lo = max(b_lo_cap, math.ceil(qb - ebp - 0.5 - 1e-9))
                jb_hi = min(b_hi_cap, math.floor(qb + ebp - 0.5 + 1e-9))
                kc_lo = max(0, math.ceil(qc - ecp - 0.5 - 1e-9))
                kc_hi = min(nc - 1, math.floor(qc + ecp - 0.5 + 1e-9))
                waua = wa * ua
                wawa = wa * wa
                for jb in range(jb_lo, jb_hi + 1):
                    wb = jb + 0.5 - gb
                    dab = waua + wb * ub
                    sab = wawa + wb * wb
                    base = p * sa + jb * sb
                    for kc in range(kc_lo, kc_hi + 1):
                        wc = kc + 0.5 - gc
                        dd = dab + wc * uc
                        r2 = (sab + wc * wc) - dd * dd
                        in_a = dd * kdr < bnd
                        th = thr_a if in_a else thr_b
                        val = val_a if in_a else val_b
                        idx = base + kc * sc
                        if forgetting:
                            if r2 * kr2 < th and val != 0:
                                add_forgetting(flat, mflat, idx, val, lo, hi, keep, stamp)
                                updates += 1
                        else:
                            inside = (r2 * kr2 < th) & (val != 0)
                            old = np.int32(flat[idx])
                            v = min(max(old + val, lo), hi)
                            flat[idx] = v if inside else old
                            updates += inside
                continue
            if two:
                continue
            # General path: each cell's d bin, profile and r bin looked up.
            dbt = math.floor((tp + h) * kdr)
            if dbt >= rl:
                dbt = rl - 1
            if dbt < 0:
                continue
            rp = r_prefix[rs + dbt]
            if rp == 0:
                continue
            R = (rp * inv_kr) * (1.0 + 1e-9) + 1e-7
            qb = gb + tp * ub
            qc = gc + tp * uc
            ebp = R * eb_scale
            ecp = R * ec_scale
            jb_lo = max(b_lo_cap, math.ceil(qb - ebp - 0.5 - 1e-9))
            jb_hi = min(b_hi_cap, math.floor(qb + ebp - 0.5 + 1e-9))
            kc_lo = max(0, math.ceil(qc - ecp - 0.5 - 1e-9))
            kc_hi = min(nc - 1, math.floor(qc + ecp - 0.5 + 1e-9))
            waua = wa * ua
            wawa = wa * wa
            for jb in range(jb_lo, jb_hi + 1):
                wb = jb + 0.5 - gb
                dab = waua + wb * ub
                sab = wawa + wb * wb
                base = p * sa + jb * sb
                for kc in range(kc_lo, kc_hi + 1):
                    wc = kc + 0.5 - gc
                    dd = dab + wc * uc
                    if dd < 0.0:
                        continue
                    db = math.floor(dd * kdr)
                    if db >= rl:
                        continue
                    r2 = (sab + wc * wc) - dd * dd
                    if r2 < 0.0:
                        r2 = 0.0
                    np_ = nr_prof[rs + db]
                    x2 = r2 * kr2
                    if x2 >= np_ * np_:
                        continue
                    rb = int(math.sqrt(x2))
                    if rb >= np_:
                        rb = np_ - 1
                    val = np.int32(table2[q, rs + db, rb])
                    if val != 0:
                        if forgetting:
                            add_forgetting(flat, mflat, base + kc * sc, val, lo, hi, keep, stamp)
                        else:
                            add_plain(flat, mflat, base + kc * sc, val, lo, hi, keep, stamp)
                        updates += 1
    return updates


# ---------------------------------------------------------------- ray planning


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


# ---------------------------------------------------------------- forgetting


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
                    nv = _decayed(v, keep)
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
                    grid[i, j, k] = _decayed(v, keep)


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
