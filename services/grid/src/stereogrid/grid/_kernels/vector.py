"""The hand-written LLVM operations of the grid's kernels (numba intrinsics, built from
stereogrid.simd.llvm's helpers). Each has a plain twin of the same name in portable, which gives
the same values; thin and fat build every kernel that calls them twice, once on each module.

row4: the fat kernel's commonest work is a row of 2-4 consecutive cells (the grid's last axis)
that all get one value where r2 * kr^2 < thr; row4 does such a row with four-lane vectors: the
same IEEE double operations in the same order as the scalar code (LLVM does not contract or
reorder them), and one vector load and store where the four cells lie in the grid row, else a
masked load and store (lanes past the row's end touch no memory, whatever lies there).

walk_lanes: LANES thin rays at once, one per vector lane (the layout in lanes): the traversal's
merge of the three axes' crossings becomes compares and selects (no branch to mispredict, as the
one-ray walk's does on about 40 % of cells), with the same IEEE expressions as the one-ray walk,
so every lane visits exactly the cells that walk visits, and updates them as it goes.

Only generic LLVM vector operations and intrinsics are emitted, lowered for whatever CPU numba
targets (NUMBA_CPU_NAME included); on x86 walk_lanes adds two pieces of inline assembly (the
clamp's conditional moves and an empty block that orders its memory).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.extending import intrinsic

from stereogrid import simd
from stereogrid.grid._kernels.lanes import (
    F_B,
    F_FS,
    F_INV,
    F_O,
    F_T,
    I_AHEAD,
    I_IDX,
    I_REM,
    I_SS,
    LANES,
)
from stereogrid.simd import llvm as sl


@intrinsic
def row4(typingctx, flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi, whole):
    """Cells flat[idx + m], m = 0..nk (nk < 4) of one row, the scalar loop's expressions per cell:
    wc = (fk0 + m) - gc, d = dab + wc * uc, r2 = (sab + wc * wc) - d * d; a cell with
    r2 * kr2 < thr gets value, saturated to [lo, hi]. Returns how many cells did.

    whole: the four cells idx..idx+3 all lie in the grid row (the caller's thread owns them).
    A masked load and store touch only the cells that change (nothing past the row's end); but
    AVX2 and NEON have no masked 16-bit load or store (LLVM splits them into a branch per lane),
    so on targets without AVX-512BW a whole row is loaded and stored as one vector, the cells
    outside the beam written back unchanged. (The target is part of numba's cache key.)"""
    f8, i4, i8 = types.float64, types.int32, types.int64
    sig = types.int64(flat, i8, f8, f8, f8, f8, f8, i8, f8, f8, i4, i4, i4, types.boolean)
    sl.require_c_contiguous("row4", flat)
    native_masks = "avx512bw" in simd.target_features()

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        _, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi, whole = args
        v4d = ir.VectorType(sl.F64, 4)
        v16 = ir.VectorType(sl.I16, 4)
        v32 = ir.VectorType(sl.I32, 4)

        def splat(x):
            return sl.splat(builder, x, 4)

        # fk0 + m is exact (half-integers), as the scalar loop's fk += 1.0 steps are.
        wc = builder.fsub(
            builder.fadd(splat(fk0), ir.Constant(v4d, [0.0, 1.0, 2.0, 3.0])), splat(gc)
        )
        lane = ir.Constant(ir.VectorType(sl.I64, 4), [0, 1, 2, 3])
        # Lanes past nk get wc * wc = inf: r2 = inf fails the test (kr2 > 0, thr finite).
        cw = builder.select(
            builder.icmp_signed("<=", lane, splat(nk)),
            builder.fmul(wc, wc),
            ir.Constant(v4d, [float("inf")] * 4),
        )
        dd = builder.fadd(splat(dab), builder.fmul(wc, splat(uc)))
        r2 = builder.fsub(builder.fadd(splat(sab), cw), builder.fmul(dd, dd))
        inside = builder.fcmp_ordered("<", builder.fmul(r2, splat(kr2)), splat(thr))
        ptr = sl.item_pointer(context, builder, signature.args[0], ary, [idx], v16)

        def updated(old):
            v = builder.add(builder.sext(old, v32), splat(value))
            return builder.trunc(sl.clamp(builder, v, splat(lo), splat(hi)), v16)

        def masked_row():
            old = sl.masked_load(builder, ptr, inside, ir.Constant(v16, None), 2)
            sl.masked_store(builder, updated(old), ptr, inside, 2)

        if native_masks:
            masked_row()
        else:
            with builder.if_else(sl.as_i1(builder, whole), likely=True) as (full, masked):
                with full:
                    old = builder.load(ptr, align=2)
                    builder.store(builder.select(inside, updated(old), old), ptr, align=2)
                with masked:
                    masked_row()
        return sl.ctpop(builder, sl.mask_bits(builder, inside))

    return sig, codegen


@intrinsic
def prefetch(typingctx, arr, idx):
    """Hint that arr[idx] will soon be written (llvm.prefetch: never faults, any idx)."""
    sig = types.void(arr, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        sl.prefetch(builder, builder.gep(ary.data, [args[1]]))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def add_clamped(typingctx, arr, idx, value, lo, hi):
    """arr[idx] = min(max(arr[idx] + value, lo), hi) for an int16 array, in int32, with no
    negative-index wraparound (idx is a valid flat index)."""
    i4 = types.int32
    sig = types.void(arr, types.int64, i4, i4, i4)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        _, idx, value, lo, hi = args
        ptr = builder.gep(ary.data, [idx])
        v = builder.add(builder.sext(builder.load(ptr, align=2), sl.I32), value)
        builder.store(builder.trunc(sl.clamp(builder, v, lo, hi), sl.I16), ptr, align=2)
        return context.get_dummy_value()

    return sig, codegen


def _make_walk_lanes(x86_asm: bool):
    """walk_lanes, with x86_asm its two pieces of x86 inline assembly (the clamp's conditional
    moves, the memory barrier), else only generic LLVM (what other targets get)."""

    @intrinsic
    def walk_lanes(typingctx, lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp):
        """Walk LANES rays at once until one of them reaches its last cell; every cell walked gets
        miss (saturated to [lo, hi]; with a grid-shaped, C-contiguous mark, trimmed first on
        its first touch this sensing, as add_forgetting does). Returns the bit mask of the lanes
        at their last cell.

        Per axis a (rows of lane_f): t of the next crossing (F_T + a), its plane (F_B + a), the
        origin (F_O + a), 1 / direction (F_INV + a), the plane step +-1 (F_FS + a); rows of
        lane_i: the cell index (I_IDX), its step along each axis (I_SS + a), the prefetch offset
        (I_AHEAD) and the crossings left (I_REM, all > 0). Cells are updated lane after lane, step
        after step."""
        i4, i8 = types.int32, types.int64
        sig = types.int64(lane_f, lane_i, flat, mark, i4, i4, i4, i8, i8)
        forgetting = mark.ndim == 3

        def codegen(context, builder, signature, args):
            fa, ia, ga, ma = (
                context.make_array(signature.args[n])(context, builder, args[n]) for n in range(4)
            )
            miss, lo, hi, keep, stamp = args[4:]
            i64, i32 = sl.I64, sl.I32
            vd = ir.VectorType(sl.F64, LANES)
            vi = ir.VectorType(i64, LANES)

            def at(data, r, vt):
                return builder.bitcast(
                    builder.gep(data, [ir.Constant(i64, r * LANES)]), vt.as_pointer()
                )

            def load(data, r, vt):
                return builder.load(at(data, r, vt), align=8)

            t0 = [load(fa.data, F_T + a, vd) for a in range(3)]
            b0 = [load(fa.data, F_B + a, vd) for a in range(3)]
            o = [load(fa.data, F_O + a, vd) for a in range(3)]
            inv = [load(fa.data, F_INV + a, vd) for a in range(3)]
            fs = [load(fa.data, F_FS + a, vd) for a in range(3)]
            idx0 = load(ia.data, I_IDX, vi)
            ss = [load(ia.data, I_SS + a, vi) for a in range(3)]
            ahead = load(ia.data, I_AHEAD, vi)
            rem0 = load(ia.data, I_REM, vi)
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
            # element extraction competes for one port (on x86 an empty assembly block that may
            # read the stores keeps LLVM from turning the loads back into extractions).
            builder.store(idx, builder.bitcast(cells, vi.as_pointer()), align=64)
            builder.store(
                builder.add(idx, ahead), builder.bitcast(aheads, vi.as_pointer()), align=64
            )
            if x86_asm:
                sl.compiler_barrier(builder, cells, aheads)
            for lane in range(LANES):
                k = ir.Constant(i64, lane)
                cell = builder.load(builder.gep(cells, [k]), align=8)
                ahead_cell = builder.load(builder.gep(aheads, [k]), align=8)
                sl.prefetch(builder, builder.gep(ga.data, [ahead_cell]))
                ptr = builder.gep(ga.data, [cell])
                v = builder.sext(builder.load(ptr, align=2), i32)
                if forgetting:
                    mptr = builder.gep(ma.data, [cell])
                    st = builder.trunc(stamp, mptr.type.pointee)  # the mark's width (uint8)
                    fresh = builder.icmp_unsigned("!=", builder.load(mptr), st)
                    builder.store(st, mptr)
                    # cells.decayed: |v| * keep >> 16 with v's sign
                    neg = builder.icmp_signed("<", v, ir.Constant(i32, 0))
                    mag = builder.sext(builder.select(neg, builder.neg(v), v), i64)
                    q = builder.trunc(
                        builder.ashr(builder.mul(mag, keep), ir.Constant(i64, 16)), i32
                    )
                    v = builder.select(fresh, builder.select(neg, builder.neg(q), q), v)
                # On x86 as two conditional moves: LLVM's x86 passes turn this short loop's clamp
                # selects into branches, which mispredict on cells near saturation.
                v = sl.clamp(builder, builder.add(v, miss), lo, hi, cmov=x86_asm)
                builder.store(builder.trunc(v, sl.I16), ptr, align=2)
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
            mask = sl.mask_bits(builder, ended)
            here = builder.block
            for a in range(3):
                t[a].add_incoming(t1[a], here)
                b[a].add_incoming(b1[a], here)
            idx.add_incoming(idx1, here)
            rem.add_incoming(rem1, here)
            builder.cbranch(builder.icmp_unsigned("!=", mask, ir.Constant(i64, 0)), done, body)

            builder.position_at_end(done)
            for a in range(3):
                builder.store(t1[a], at(fa.data, F_T + a, vd), align=8)
                builder.store(b1[a], at(fa.data, F_B + a, vd), align=8)
            builder.store(idx1, at(ia.data, I_IDX, vi), align=8)
            builder.store(rem1, at(ia.data, I_REM, vi), align=8)
            return mask

        return sig, codegen

    return walk_lanes


# The generic build runs on x86 too in the tests (the code other targets get).
walk_lanes = _make_walk_lanes(simd.is_x86())
walk_lanes_generic = _make_walk_lanes(False)


@intrinsic
def lowest_bit(typingctx, mask):
    """The index of mask's lowest set bit (mask != 0)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return sl.cttz(builder, args[0])

    return sig, codegen
