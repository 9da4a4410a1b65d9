"""Private numba kernels behind stereogrid.grid's validated public API.

Geometry is in cell units: a point g = (x - origin) / cell_size, so cell (i, j, k) spans
[i, i+1) x [j, j+1) x [k, k+1) and its centre is (i + 0.5, j + 0.5, k + 0.5).

Every kernel takes a slab [x_lo, x_hi) of the grid's first axis and touches only cells inside it.
A thread per slab, each going through all rays in the same order (the kernel's own, which depends
on the rays alone), gives every cell the same sequence of saturating additions as one thread over
the whole grid: results are identical for any thread count and any slab boundaries.

Thin rays: exact voxel traversal (Amanatides & Woo). Boundary crossings of axis a happen at
t_a(b) = (b - g0_a) * inv_a for integer planes b (computed fresh, never accumulated), events are
merged in t order with ties broken x, then y, then z; a traversal restarted at a slab boundary
recomputes the state the full traversal has there, with the same formula. Plain points rays
(miss along, hit at the end) walk sixteen at a time in vector lanes, in an order of their own;
every miss of a call comes before its hits, so that order cannot change the result.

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
import platform

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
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


# ---------------------------------------------------------------- thin rays in lanes
#
# The points kernel walks LANES rays at once, one per vector lane: the traversal's merge of the
# three axes' crossings becomes compares and selects (no branch to mispredict, as the one-ray
# walk's does on about 40 % of cells), with the same IEEE expressions as the one-ray walk, so
# every lane visits exactly the cells that walk visits, and updates them as it goes.

LANES = 16
# lane state rows (LANES values each): lane_f (float64) and lane_i (int64)
_F_T, _F_B, _F_O, _F_INV, _F_FS, _F_ROWS = 0, 3, 6, 9, 12, 15
_I_IDX, _I_SS, _I_AHEAD, _I_REM, _I_ROWS = 0, 1, 4, 5, 6
# t and plane of an axis the ray does not move along: a crossing that never comes
_NEVER = 1e300
_X86 = platform.machine().lower() in ("x86_64", "amd64")
if _X86:
    llvm.initialize_native_asmparser()  # for _clamp's inline assembly


def _clamp(builder, v, lo, hi):
    """min(max(v, lo), hi) of i32 values. On x86 as two conditional moves in inline assembly:
    LLVM's x86 passes turn a short loop's clamps into branches, which mispredict on cells near
    saturation."""
    if _X86:
        fnty = ir.FunctionType(_I32, [_I32, _I32, _I32])
        code = "cmpl $1, $0; cmovll $1, $0; cmpl $2, $0; cmovgl $2, $0"
        return builder.asm(fnty, code, "=r,r,r,0,~{flags}", [lo, hi, v], False)
    v = builder.select(builder.icmp_signed("<", v, lo), lo, v)
    return builder.select(builder.icmp_signed(">", v, hi), hi, v)


@intrinsic
def _walk_lanes(typingctx, lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp):
    """Walk LANES rays at once until one of them reaches its last cell; every cell walked gets
    miss (saturated to [lo, hi]; with a grid-shaped, C-contiguous mark, trimmed first on its
    first touch this sensing, as add_forgetting does). Returns the bit mask of the lanes at their
    last cell.

    Per axis a (rows of lane_f): t of the next crossing (_F_T + a), its plane (_F_B + a), the
    origin (_F_O + a), 1 / direction (_F_INV + a), the plane step +-1 (_F_FS + a); rows of
    lane_i: the cell index (_I_IDX), its step along each axis (_I_SS + a), the prefetch offset
    (_I_AHEAD) and the crossings left (_I_REM, all > 0). Cells are updated lane after lane, step
    after step."""
    i4, i8 = types.int32, types.int64
    sig = types.int64(lane_f, lane_i, flat, mark, i4, i4, i4, i8, i8)
    forgetting = mark.ndim == 3

    def codegen(context, builder, signature, args):
        fa, ia, ga, ma = (
            context.make_array(signature.args[n])(context, builder, args[n]) for n in range(4)
        )
        miss, lo, hi, keep, stamp = args[4:]
        i64 = ir.IntType(64)
        i16 = ir.IntType(16)
        vd = ir.VectorType(ir.DoubleType(), LANES)
        vi = ir.VectorType(i64, LANES)
        i8p = ir.IntType(8).as_pointer()
        prefetch = _declare(
            builder, "llvm.prefetch.p0", ir.FunctionType(ir.VoidType(), [i8p, _I32, _I32, _I32])
        )

        def at(data, r, vt):
            return builder.bitcast(
                builder.gep(data, [ir.Constant(i64, r * LANES)]), vt.as_pointer()
            )

        def load(data, r, vt):
            return builder.load(at(data, r, vt), align=8)

        t0 = [load(fa.data, _F_T + a, vd) for a in range(3)]
        b0 = [load(fa.data, _F_B + a, vd) for a in range(3)]
        o = [load(fa.data, _F_O + a, vd) for a in range(3)]
        inv = [load(fa.data, _F_INV + a, vd) for a in range(3)]
        fs = [load(fa.data, _F_FS + a, vd) for a in range(3)]
        idx0 = load(ia.data, _I_IDX, vi)
        ss = [load(ia.data, _I_SS + a, vi) for a in range(3)]
        ahead = load(ia.data, _I_AHEAD, vi)
        rem0 = load(ia.data, _I_REM, vi)
        one = ir.Constant(vi, [1] * LANES)
        zero = ir.Constant(vi, [0] * LANES)
        # (in the function's entry block: the intrinsic is called in a loop)
        cells = cgutils.alloca_once(builder, i64, size=LANES)
        cells.align = 64
        aheads = cgutils.alloca_once(builder, i64, size=LANES)
        aheads.align = 64
        entry = builder.block
        body = builder.append_basic_block("lanes.body")
        done = builder.append_basic_block("lanes.done")
        builder.branch(body)

        builder.position_at_end(body)
        t = [builder.phi(vd) for _ in range(3)]
        b = [builder.phi(vd) for _ in range(3)]
        idx = builder.phi(vi)
        rem = builder.phi(vi)
        for a in range(3):
            t[a].add_incoming(t0[a], entry)
            b[a].add_incoming(b0[a], entry)
        idx.add_incoming(idx0, entry)
        rem.add_incoming(rem0, entry)
        # The lanes' cells go through memory to scalar registers: loads are cheap, and vector
        # element extraction competes for one port (on x86 an empty assembly block that may read
        # the stores keeps LLVM from turning the loads back into extractions).
        builder.store(idx, builder.bitcast(cells, vi.as_pointer()), align=64)
        builder.store(builder.add(idx, ahead), builder.bitcast(aheads, vi.as_pointer()), align=64)
        if _X86:
            builder.asm(ir.FunctionType(ir.VoidType(), [cells.type, aheads.type]), "",
                        "r,r,~{memory}", [cells, aheads], True)  # fmt: skip
        for lane in range(LANES):
            k = ir.Constant(i64, lane)
            cell = builder.load(builder.gep(cells, [k]), align=8)
            ahead_cell = builder.load(builder.gep(aheads, [k]), align=8)
            builder.call(
                prefetch,
                [builder.bitcast(builder.gep(ga.data, [ahead_cell]), i8p), ir.Constant(_I32, 1),
                 ir.Constant(_I32, 3), ir.Constant(_I32, 1)],
            )  # fmt: skip
            ptr = builder.gep(ga.data, [cell])
            v = builder.sext(builder.load(ptr, align=2), _I32)
            if forgetting:
                mptr = builder.gep(ma.data, [cell])
                st = builder.trunc(stamp, mptr.type.pointee)  # the mark's width (uint8)
                fresh = builder.icmp_unsigned("!=", builder.load(mptr), st)
                builder.store(st, mptr)
                # _decayed: |v| * keep >> 16 with v's sign
                neg = builder.icmp_signed("<", v, ir.Constant(_I32, 0))
                mag = builder.sext(builder.select(neg, builder.neg(v), v), i64)
                q = builder.trunc(builder.ashr(builder.mul(mag, keep), ir.Constant(i64, 16)), _I32)
                v = builder.select(fresh, builder.select(neg, builder.neg(q), q), v)
            v = _clamp(builder, builder.add(v, miss), lo, hi)
            builder.store(builder.trunc(v, i16), ptr, align=2)
        # the one-ray walk's order: x when tx <= ty and tx <= tz, else y when ty <= tz, else z
        x_first = builder.and_(
            builder.fcmp_ordered("<=", t[0], t[1]), builder.fcmp_ordered("<=", t[0], t[2])
        )
        y_le_z = builder.fcmp_ordered("<=", t[1], t[2])
        not_x = builder.not_(x_first)
        step = (x_first, builder.and_(not_x, y_le_z), builder.and_(not_x, builder.not_(y_le_z)))
        idx1 = builder.add(
            idx, builder.select(step[0], ss[0], builder.select(step[1], ss[1], ss[2]))
        )
        t1, b1 = [], []
        for a in range(3):
            nb = builder.fadd(b[a], fs[a])
            nt = builder.fmul(builder.fsub(nb, o[a]), inv[a])
            b1.append(builder.select(step[a], nb, b[a]))
            t1.append(builder.select(step[a], nt, t[a]))
        rem1 = builder.sub(rem, one)
        ended = builder.icmp_signed("==", rem1, zero)
        mask = builder.zext(builder.bitcast(ended, ir.IntType(LANES)), i64)
        here = builder.block
        for a in range(3):
            t[a].add_incoming(t1[a], here)
            b[a].add_incoming(b1[a], here)
        idx.add_incoming(idx1, here)
        rem.add_incoming(rem1, here)
        builder.cbranch(builder.icmp_unsigned("!=", mask, ir.Constant(i64, 0)), done, body)

        builder.position_at_end(done)
        for a in range(3):
            builder.store(t1[a], at(fa.data, _F_T + a, vd), align=8)
            builder.store(b1[a], at(fa.data, _F_B + a, vd), align=8)
        builder.store(idx1, at(ia.data, _I_IDX, vi), align=8)
        builder.store(rem1, at(ia.data, _I_REM, vi), align=8)
        return mask

    return sig, codegen


@intrinsic
def _lowest_bit(typingctx, mask):
    """The index of mask's lowest set bit (mask != 0)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        cttz = builder.module.declare_intrinsic(
            "llvm.cttz", [i64], ir.FunctionType(i64, [i64, ir.IntType(1)])
        )
        return builder.call(cttz, [args[0], ir.Constant(ir.IntType(1), 1)])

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
def _origin_starts(g0s, nx, ny, nz):
    """(o_in, starts): whether g0s is one origin (1, 3) inside the grid, and then _start_cells of
    it along x, y and z as one 6-tuple (zeros otherwise)."""
    o_in = g0s.shape[0] == 1 and 0.0 <= g0s[0, 0] < nx and 0.0 <= g0s[0, 1] < ny
    o_in = o_in and 0.0 <= g0s[0, 2] < nz
    if not o_in:
        return False, (0, 0, 0, 0, 0, 0)
    return True, (
        _start_cells(g0s[0, 0], nx) + _start_cells(g0s[0, 1], ny) + _start_cells(g0s[0, 2], nz)
    )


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
def _segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz):
    """(1/dx, 1/dy, 1/dz (0 for a zero component), t0, t1): the part of the segment
    o + t d, t in [0, 1], inside the grid; t0 >= t1 when it misses."""
    invx = 1.0 / dx if dx != 0.0 else 0.0
    invy = 1.0 / dy if dy != 0.0 else 0.0
    invz = 1.0 / dz if dz != 0.0 else 0.0
    t0, t1 = _clip(ox, dx, invx, nx, 0.0, 1.0)
    t0, t1 = _clip(oy, dy, invy, ny, t0, t1)
    t0, t1 = _clip(oz, dz, invz, nz, t0, t1)
    return invx, invy, invz, t0, t1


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
def _ray_start(ox, oy, oz, ex, ey, ez, nx, ny, nz, x_lo, x_hi, o_in, starts):
    """Where thin ray (ox, oy, oz) -> (ex, ey, ez) (cell units, not of length zero) starts inside
    the slab [x_lo, x_hi): (ok, i, j, k, steps, hit_here, dx, dy, dz, invx, invy, invz). ok is
    False when it misses the slab; steps is the number of crossings to its last cell in the slab;
    hit_here says that cell holds its endpoint (inside the grid, not cut by the slab). With o_in
    (the one origin is inside the grid) starts holds _start_cells' pairs for x, y and z."""
    dx = ex - ox
    dy = ey - oy
    dz = ez - oz
    invx, invy, invz, t0, t1 = _segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz)
    if t0 >= t1:
        return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
    # The endpoint's own cell is the last only when the grid did not cut the ray short.
    ends_inside = t1 == 1.0
    if ends_inside:
        ends_inside = 0.0 <= ex < nx and 0.0 <= ey < ny and 0.0 <= ez < nz
    at_origin = o_in and t0 == 0.0
    i_up, i_dn, j_up, j_dn, k_up, k_dn = starts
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
            return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
        if ts >= t1:
            return False, 0, 0, 0, 0, False, dx, dy, dz, invx, invy, invz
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
    ie = _index_at(ox, dx, invx, te, nx, False) if last_here else (x_hi - 1 if dx > 0.0 else x_lo)
    je = _index_at(oy, dy, invy, te, ny, False)
    ke = _index_at(oz, dz, invz, te, nz, False)
    steps = abs(ie - i) + abs(je - j) + abs(ke - k)
    return True, i, j, k, steps, last_here and ends_inside, dx, dy, dz, invx, invy, invz


@njit(cache=True, nogil=True, inline="always")
def _ahead(dx, dy, dz, stx, sty):
    """The flat offset of the cell _AHEAD_THIN steps further along the ray's dominant axis."""
    ka = _AHEAD_THIN / max(abs(dx), abs(dy), abs(dz))
    return round(dx * ka) * stx + round(dy * ka) * sty + round(dz * ka)


@njit(cache=True, nogil=True, inline="always")
def _miss(flat, mflat, idx, miss, lo, hi, keep, stamp, forgetting):
    if forgetting:
        add_forgetting(flat, mflat, idx, miss, lo, hi, keep, stamp)
    else:
        _add_clamped(flat, idx, miss, lo, hi)


@njit(cache=True, nogil=True, inline="always")
def _lane_load(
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
            lane_f[_F_T * LANES + r] = (b - o) * inv
            lane_f[_F_B * LANES + r] = b
            lane_f[_F_O * LANES + r] = o
            lane_f[_F_INV * LANES + r] = inv
            lane_f[_F_FS * LANES + r] = 1.0 if d > 0.0 else -1.0
            lane_i[_I_SS * LANES + r] = stride if d > 0.0 else -stride
        else:
            lane_f[_F_T * LANES + r] = _NEVER
            lane_f[_F_B * LANES + r] = _NEVER
            lane_f[_F_O * LANES + r] = 0.0
            lane_f[_F_INV * LANES + r] = 1.0
            lane_f[_F_FS * LANES + r] = 0.0
            lane_i[_I_SS * LANES + r] = 0
    lane_i[_I_IDX * LANES + lane] = idx
    lane_i[_I_AHEAD * LANES + lane] = _ahead(dx, dy, dz, stx, sty)


@njit(cache=True, nogil=True, inline="always")
def _lane_finish(flat, mflat, lane_f, lane_i, lane, steps, miss, lo, hi, keep, stamp, forgetting):
    """The one-ray walk of lane `lane`'s last `steps` crossings (misses); returns its last cell."""
    idx = lane_i[_I_IDX * LANES + lane]
    tx = lane_f[_F_T * LANES + lane]
    ty = lane_f[(_F_T + 1) * LANES + lane]
    tz = lane_f[(_F_T + 2) * LANES + lane]
    for _ in range(steps):
        _miss(flat, mflat, idx, miss, lo, hi, keep, stamp, forgetting)
        a = 0 if (tx <= ty and tx <= tz) else (1 if ty <= tz else 2)
        r = a * LANES + lane
        idx += lane_i[_I_SS * LANES + r]
        b = lane_f[_F_B * LANES + r] + lane_f[_F_FS * LANES + r]
        lane_f[_F_B * LANES + r] = b
        t = (b - lane_f[_F_O * LANES + r]) * lane_f[_F_INV * LANES + r]
        if a == 0:
            tx = t
        elif a == 1:
            ty = t
        else:
            tz = t
    return idx


# Rays are walked in an order that keeps the cells being written in fewer cache lines: by
# azimuth about the grid's last axis (a run of cells along it shares a line), in bins of 5.6
# degrees, in their own order within a bin (on the bench's stereo cloud the points kernel is
# 5-15 % faster than in raster order, and no slower on a shuffled cloud).
_ORDER_BINS, _ORDER_MIN = 64, 2048
_ORIGIN = np.zeros((1, 3))


@njit(cache=True, nogil=True)
def _ray_order(g0s, g1s):
    """A permutation of the rays (g1s, from g0s (N, 3) or one (1, 3) origin): a stable counting
    sort by azimuth bin (of the diamond angle of (dx, dy), in [0, 4))."""
    n = g1s.shape[0]
    key = np.empty(n, np.int64)
    count = np.zeros(_ORDER_BINS + 1, np.int64)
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
        k = min(int(da * (_ORDER_BINS / 4.0)), _ORDER_BINS - 1)
        key[r] = k
        count[k + 1] += 1
    for k in range(_ORDER_BINS):
        count[k + 1] += count[k]
    order = np.empty(n, np.int64)
    for r in range(n):
        k = key[r]
        order[count[k]] = r
        count[k] += 1
    return order


@njit(cache=True, nogil=True)
def _thin_points(grid, mark, g0s, g1s, miss, hit, lo, hi, keep, stamp, x_lo, x_hi, hit_ok):
    """thin_rays' mode 0: LANES rays walk at once (_walk_lanes); a lane that ends takes the next
    ray. All misses come first, then the hits, so the order in which cells are reached does not
    matter (saturating additions of one sign commute)."""
    forgetting = mark.ndim == 3
    nx, ny, nz = grid.shape
    flat = grid.reshape(-1)
    mflat = mark.reshape(-1)
    stx = ny * nz
    sty = nz
    n = g1s.shape[0]
    updates = 0
    one_origin = g0s.shape[0] == 1
    o_in, starts = _origin_starts(g0s, nx, ny, nz)
    hits = np.empty(n, np.int64)  # cells that get the hit, after every miss
    n_hits = 0
    lane_f = np.empty(_F_ROWS * LANES)
    lane_i = np.empty(_I_ROWS * LANES, np.int64)
    lane_hit = np.zeros(LANES, np.bool_)  # the lane's last cell gets the hit
    free = np.empty(LANES, np.int64)  # lanes without a ray
    for lane in range(LANES):
        free[lane] = LANES - 1 - lane
    n_free = LANES
    order = _ray_order(g0s, g1s) if n >= _ORDER_MIN else np.arange(n)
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
                if ok_hit and 0 <= ci < nx and 0 <= cj < ny and 0 <= ck < nz and x_lo <= ci < x_hi:
                    hits[n_hits] = ci * stx + cj * sty + ck
                    n_hits += 1
                    updates += 1
                continue
            ok, i, j, k, steps, hit_here, dx, dy, dz, invx, invy, invz = _ray_start(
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
                    _miss(flat, mflat, idx, miss, lo, hi, keep, stamp, forgetting)
                continue
            n_free -= 1
            lane = free[n_free]
            _lane_load(
                lane_f,
                lane_i,
                lane,
                idx,
                i,
                j,
                k,
                ox,
                oy,
                oz,
                dx,
                dy,
                dz,
                invx,
                invy,
                invz,
                stx,
                sty,
            )
            lane_i[_I_REM * LANES + lane] = steps
            lane_hit[lane] = hit_here and ok_hit
        if n_free > 0:
            break  # out of rays: the busy lanes finish one by one below
        # Walk every lane until one reaches its last cell (the cells walked get the miss).
        ended = _walk_lanes(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp)
        while ended != 0:
            lane = _lowest_bit(ended)
            ended &= ended - 1
            last = lane_i[_I_IDX * LANES + lane]
            if lane_hit[lane]:
                hits[n_hits] = last
                n_hits += 1
            else:
                _miss(flat, mflat, last, miss, lo, hi, keep, stamp, forgetting)
            free[n_free] = lane
            n_free += 1
    busy = np.ones(LANES, np.bool_)
    busy[free[:n_free]] = False
    for lane in range(LANES):
        if busy[lane]:
            steps = lane_i[_I_REM * LANES + lane]
            last = _lane_finish(
                flat, mflat, lane_f, lane_i, lane, steps, miss, lo, hi, keep, stamp, forgetting
            )
            if lane_hit[lane]:
                hits[n_hits] = last
                n_hits += 1
            else:
                _miss(flat, mflat, last, miss, lo, hi, keep, stamp, forgetting)
    for h in range(n_hits):
        if forgetting:
            add_forgetting(flat, mflat, hits[h], hit, lo, hi, keep, stamp)
        else:
            _add_clamped(flat, hits[h], hit, lo, hi)
    return updates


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
    ends inside the grid (and hit_ok), else values[0]; every ray's misses come before any ray's
    hit. Mode 1: a cell whose centre projects to distance d >= 0 along the ray gets
    table1[lvl, row_start + floor(d * kd)] inside the row, ray after ray.
    """
    if mode == 0:
        return _thin_points(
            grid, mark, g0s, g1s, np.int32(values[0]), np.int32(values[1]), np.int32(lo),
            np.int32(hi), keep, stamp, x_lo, x_hi, hit_ok,
        )  # fmt: skip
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
    o_in, starts = _origin_starts(g0s, nx, ny, nz)
    for r in range(g1s.shape[0]):
        ro = 0 if one_origin else r
        ox = g0s[ro, 0]
        oy = g0s[ro, 1]
        oz = g0s[ro, 2]
        if g1s[r, 0] == ox and g1s[r, 1] == oy and g1s[r, 2] == oz:
            continue  # a zero-length ray has no direction to project on
        ok, i, j, k, steps, _, dx, dy, dz, invx, invy, invz = _ray_start(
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
        ahead = _ahead(dx, dy, dz, stx, sty)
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
    invx, invy, invz, t0, t1 = _segment_clip(ox, oy, oz, dx, dy, dz, nx, ny, nz)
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

    From _ORDER_MIN rays on, the rays go in _ray_order's azimuth order (on the bench's stereo
    cloud about 5 % faster than raster order); the order only shows where additions saturate.
    """
    # Forgetting is decided by mark's type (3D: one stamp per cell; 1D: none), so each case
    # compiles to its own loop without a per-cell branch.
    forgetting = mark.ndim == 3
    nx, ny, nz = grid.shape
    flat = grid.reshape(-1)
    mflat = mark.reshape(-1)
    updates = 0
    n = g0s.shape[0]
    # the rays in azimuth order, as the points kernel walks them (fewer cache lines in flight)
    order = _ray_order(_ORIGIN, dirs) if n >= _ORDER_MIN else np.arange(n)
    for q_ray in range(n):
        r = order[q_ray]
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
