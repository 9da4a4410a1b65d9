"""match_curves_strip's lanes as vector code: CHUNK candidates of a feature's search at a time
(numba intrinsics over stereogrid.simd.llvm). strip_twins holds their plain twins.

Every chunk takes (strip, feat, plan, t0, first): its arrays (Strip: the images, their window
sums, the column sums colq, read by the general shifted chunk only, the curves out, the running
lowest per lane state, rows 0: value, 1: its k as float32, ties to the lower k), the feature
(Feature), the search (Plan), the chunk's first candidate t0 and its first lane not counted by
an earlier, overlapping chunk.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import types
from numba.core.errors import TypingError
from numba.core.extending import intrinsic

from stereogrid.simd import llvm
from stereogrid.stereo._kernels.lanes import CHUNK, RUN_STEP, fields, load_f32, load_row_f32


class Plan(NamedTuple):
    """A strip search, as its chunks read it (built once per call of match_curves_strip)."""

    n_d: int  # candidates per curve
    sign: int  # dst pixel x + sign * d
    h: int  # window half side
    sx: int  # shifts -sx .. sx
    thr: np.float32  # pre-rejection threshold (<= 0: none)
    inv_n: np.float32  # 1 / window pixels
    adjusted: bool  # means-adjusted measure
    track: bool  # keep each lane's running lowest in state


class Strip(NamedTuple):
    """The arrays a strip chunk reads and writes (C-contiguous)."""

    src: np.ndarray  # the feature's image
    dst: np.ndarray  # the image searched
    sum_src: np.ndarray  # their window sums (float32 or float64)
    sum_dst: np.ndarray
    colq: np.ndarray  # (columns, n_d) float32 column sums (the general shifted chunk's)
    out: np.ndarray  # (F, n_d) float32 curves
    state: np.ndarray  # (2, CHUNK) float32 running lowest per lane (runs: one per member)


class Feature(NamedTuple):
    """One feature's search, as its chunks read it."""

    i: int  # its row of out
    x: int
    y: int
    xs0: int  # the first valid candidate's centre column in dst
    t_lo: int  # the first valid candidate
    sa: np.float32  # its window's sum
    slide: bool  # the shifted chunk may slide its window sums (every window known)


def _require_rows(*arrays):
    llvm.require_c_contiguous("the strip correlator's vectors", *arrays)


def _check_structs(strip, feat, plan):
    if not (isinstance(strip, types.BaseTuple) and len(strip) == len(Strip._fields)):
        raise TypingError(f"a strip chunk's arrays must be a Strip, got {strip}")
    _require_rows(*strip.types)
    if not (isinstance(feat, types.BaseTuple) and len(feat) == len(Feature._fields)):
        raise TypingError(f"a strip chunk's feature must be a Feature, got {feat}")
    if not (isinstance(plan, types.BaseTuple) and len(plan) == len(Plan._fields)):
        raise TypingError(f"a strip chunk's plan must be a Plan, got {plan}")


def _strip(context, builder, ty, value):
    """Strip's array types and arrays, in its order (codegen)."""
    tys = list(ty.types)
    arrays = [
        context.make_array(t)(context, builder, v)
        for t, v in zip(tys, fields(builder, value, len(tys)), strict=True)
    ]
    return tys, arrays


def _feature(builder, value):
    """Feature's fields (codegen)."""
    return fields(builder, value, len(Feature._fields))


def _plan(builder, value):
    """Plan's fields (codegen)."""
    return fields(builder, value, len(Plan._fields))


@intrinsic
def column_chunk(typingctx, src, dst, colq, xs, y0, ws, base, c, t0):
    """colq[c, t0 + m] = sum over r < ws of (src[y0 + r, xs] - dst[y0 + r, base + t0 + m])^2,
    m < CHUNK, in float32, rows in order (the scalar loop's sum, fused multiply-adds)."""
    _require_rows(src, dst, colq)
    i8 = types.int64
    sig = types.void(src, dst, colq, i8, i8, i8, i8, i8, i8)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        s_ty, d_ty, q_ty = signature.args[:3]
        sa = context.make_array(s_ty)(context, builder, args[0])
        da = context.make_array(d_ty)(context, builder, args[1])
        qa = context.make_array(q_ty)(context, builder, args[2])
        _, _, _, xs, y0, ws, base, c, t0 = args
        f32 = ir.FloatType()
        vec = ir.VectorType(f32, CHUNK)
        fma = llvm.vector_fn(builder, f"llvm.fma.v{CHUNK}f32", vec, 3)
        acc = cgutils.alloca_once(builder, vec)
        builder.store(ir.Constant(vec, [0.0] * CHUNK), acc)
        col = builder.add(base, t0)
        with cgutils.for_range(builder, ws) as loop:
            y = builder.add(y0, loop.index)
            sp = cgutils.get_item_pointer(context, builder, s_ty, sa, [y, xs])
            dp = cgutils.get_item_pointer(context, builder, d_ty, da, [y, col])
            dv = builder.load(builder.bitcast(dp, vec.as_pointer()), align=4)
            v = builder.fsub(llvm.splat(builder, builder.load(sp), CHUNK), dv)
            builder.store(builder.call(fma, [v, v, builder.load(acc)]), acc)
        qp = cgutils.get_item_pointer(context, builder, q_ty, qa, [c, t0])
        builder.store(builder.load(acc), builder.bitcast(qp, vec.as_pointer()), align=4)
        return context.get_dummy_value()

    return sig, codegen


def _finish_chunk(context, builder, o_ty, oa_, s_ty, st_, b, sd, e, thr, inv_n, first, sign, t_lo,
                  t0, n_d, i, state_at=(), track=None):  # fmt: skip
    """The end of a chunk (codegen): from each candidate's lowest measure b (inf: none), its dst
    window's sum sd (NaN: unknown) and the feature's window sum minus it, e: the pre-rejection,
    the values (NaN where none), their store in out[i] in k order, the running lowest per lane in
    state (state[*state_at] when given: one feature's of several), and the counts
    (rejected << 32) | computed over the lanes m >= first."""
    from numba.core import cgutils

    L = CHUNK
    f32, i32, i64 = ir.FloatType(), ir.IntType(32), ir.IntType(64)
    vec = ir.VectorType(f32, L)
    fabs = llvm.vector_fn(builder, f"llvm.fabs.v{L}f32", vec, 1)
    zero = ir.Constant(vec, [0.0] * L)
    inf = ir.Constant(vec, [float("inf")] * L)

    def splat(v):
        return llvm.splat(builder, v, L)

    def vptr(aty, ary, inds, ety):
        p_ = cgutils.get_item_pointer(context, builder, aty, ary, inds)
        return builder.bitcast(p_, ir.VectorType(ety, L).as_pointer())

    known = builder.fcmp_ordered("==", sd, sd)
    thr_on = builder.fcmp_ordered(">", thr, ir.Constant(f32, 0.0))
    rej = builder.and_(
        builder.and_(known, llvm.bool_vec(builder, thr_on, L)),
        builder.fcmp_ordered(">", builder.call(fabs, [e]), splat(thr)),
    )
    ok = builder.and_(builder.and_(known, builder.not_(rej)), builder.fcmp_ordered("!=", b, inf))
    val = builder.fmul(builder.select(builder.fcmp_ordered(">", b, zero), b, zero), splat(inv_n))
    nan = ir.Constant(vec, [float("nan")] * L)
    vals = builder.select(ok, val, nan)
    # lanes counted here: m >= first
    lane = ir.Constant(ir.VectorType(i64, L), list(range(L)))
    fresh = builder.icmp_signed(">=", lane, llvm.splat(builder, first, L))
    n_rej = llvm.ctpop(builder, builder.bitcast(builder.and_(rej, fresh), ir.IntType(L)))
    n_ok = llvm.ctpop(builder, builder.bitcast(builder.and_(ok, fresh), ir.IntType(L)))
    # k of each lane, and the store in k order
    up = builder.icmp_signed(">", sign, ir.Constant(i64, 0))
    k_up = builder.add(t_lo, t0)
    k_dn = builder.sub(builder.sub(builder.sub(n_d, ir.Constant(i64, 1)), t_lo), t0)
    kf = builder.select(
        llvm.bool_vec(builder, up, L),
        builder.add(llvm.splat(builder, k_up, L), lane),
        builder.sub(llvm.splat(builder, k_dn, L), lane),
    )
    rev = builder.shuffle_vector(
        vals, vals, ir.Constant(ir.VectorType(i32, L), list(range(L - 1, -1, -1)))
    )
    pos = builder.select(up, k_up, builder.sub(k_dn, ir.Constant(i64, L - 1)))
    builder.store(builder.select(up, vals, rev), vptr(o_ty, oa_, [i, pos], f32), align=4)
    # running lowest per lane (NaN never wins; ties to the lower k), where it is kept (track:
    # an i1, None: always)
    with builder.if_then(track if track is not None else ir.Constant(ir.IntType(1), 1)):
        kfl = builder.sitofp(kf, vec)
        bvp = vptr(s_ty, st_, [*state_at, ir.Constant(i64, 0), ir.Constant(i64, 0)], f32)
        bkp = vptr(s_ty, st_, [*state_at, ir.Constant(i64, 1), ir.Constant(i64, 0)], f32)
        bv = builder.load(bvp, align=4)
        bk = builder.load(bkp, align=4)
        lower = builder.fcmp_ordered("<", kfl, bk)
        win = builder.or_(
            builder.fcmp_ordered("<", vals, bv),
            builder.and_(builder.fcmp_ordered("==", vals, bv), lower),
        )
        builder.store(builder.select(win, vals, bv), bvp, align=4)
        builder.store(builder.select(win, kfl, bk), bkp, align=4)
    res = builder.or_(
        builder.shl(builder.zext(n_rej, i64), ir.Constant(i64, 32)), builder.zext(n_ok, i64)
    )
    return res


@intrinsic
def centred_chunk(typingctx, strip, feat, plan, t0, first):
    """match_curves_strip's whole work for candidates t0 .. t0 + CHUNK - 1 of a centred window
    (no shift), in vectors: each candidate's (2h+1)^2 squared differences summed per window column
    over the rows and then over the columns (the strip loop's order), the means adjustment, the
    pre-rejection and unknown windows (NaN), the values written to out[i] (in k order), and the
    running lowest value per lane in state (rows 0: value, 1: its k, as float32; ties to the lower
    k). Returns (rejected << 32) | computed over the lanes m >= first (the others were counted by
    an earlier, overlapping chunk)."""
    _check_structs(strip, feat, plan)
    i8 = types.int64
    sig = types.int64(strip, feat, plan, i8, i8)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        tys, arrs = _strip(context, builder, signature.args[0], args[0])
        sa_, da_, _, ua_, _, oa_, st_ = arrs
        i, x, y, xs0, t_lo, sa, _ = _feature(builder, args[1])
        n_d, sign, h, _, thr, inv_n, adjusted, _ = _plan(builder, args[2])
        t0, first = args[3:]
        L = CHUNK
        f32, i64 = ir.FloatType(), ir.IntType(64)
        vec = ir.VectorType(f32, L)
        fma = llvm.vector_fn(builder, f"llvm.fma.v{L}f32", vec, 3)

        def splat(v):
            return llvm.splat(builder, v, L)

        def vptr(aty, ary, inds, ety):
            p_ = cgutils.get_item_pointer(context, builder, aty, ary, inds)
            return builder.bitcast(p_, ir.VectorType(ety, L).as_pointer())

        ws = builder.add(builder.add(h, h), ir.Constant(i64, 1))
        y0 = builder.sub(y, h)
        x0 = builder.sub(x, h)
        col0 = builder.add(builder.sub(xs0, h), t0)
        zero = ir.Constant(vec, [0.0] * L)
        ac = cgutils.alloca_once(builder, vec)
        builder.store(zero, ac)
        acc = cgutils.alloca_once(builder, vec)
        with cgutils.for_range(builder, ws) as lc:
            builder.store(zero, acc)
            xs = builder.add(x0, lc.index)
            col = builder.add(col0, lc.index)
            with cgutils.for_range(builder, ws) as lr:
                yr = builder.add(y0, lr.index)
                sp = cgutils.get_item_pointer(context, builder, tys[0], sa_, [yr, xs])
                dv = builder.load(vptr(tys[1], da_, [yr, col], f32), align=4)
                v = builder.fsub(splat(builder.load(sp)), dv)
                builder.store(builder.call(fma, [v, v, builder.load(acc)]), acc)
            builder.store(builder.fadd(builder.load(ac), builder.load(acc)), ac)
        a = builder.load(ac)
        # the dst windows' sums (float32 or float64 arrays)
        sty = context.get_data_type(tys[3].dtype)
        sd = builder.load(vptr(tys[3], ua_, [y, builder.add(xs0, t0)], sty), align=4)
        if sty != f32:
            sd = builder.fptrunc(sd, vec)
        e = builder.fsub(splat(sa), sd)
        adj = builder.fsub(a, builder.fmul(builder.fmul(e, e), splat(inv_n)))
        m_ = builder.select(llvm.bool_vec(builder, adjusted, L), adj, a)
        inf = ir.Constant(vec, [float("inf")] * L)
        b = builder.select(builder.fcmp_ordered("<", m_, inf), m_, inf)
        return _finish_chunk(
            context, builder, tys[5], oa_, tys[6], st_, b, sd, e, thr, inv_n, first, sign, t_lo,
            t0, n_d, i,
        )  # fmt: skip

    return sig, codegen


@intrinsic
def shifted_chunk(typingctx, strip, feat, plan, t0, first):
    """_centred_chunk for windows shifted by -sx .. sx columns, from the column sums colq: each
    shift's window sum (with slide, from the one before: one column in, one out; otherwise its
    ws columns in order), its means adjustment, the lowest over the shifts, then the same end."""
    _check_structs(strip, feat, plan)
    i8 = types.int64
    sig = types.int64(strip, feat, plan, i8, i8)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        tys, ar = _strip(context, builder, signature.args[0], args[0])
        i, x, y, xs0, t_lo, sa, slide = _feature(builder, args[1])
        n_d, sign, h, sx, thr, inv_n, adjusted, _ = _plan(builder, args[2])
        t0, first = args[3:]
        L = CHUNK
        vec = ir.VectorType(llvm.F32, L)
        i64 = llvm.I64
        one = ir.Constant(i64, 1)
        ws = builder.add(builder.add(h, h), one)

        def vload(k, inds):
            return load_row_f32(context, builder, tys[k], ar[k], inds)

        inf = ir.Constant(vec, [float("inf")] * L)
        ac = cgutils.alloca_once(builder, vec)
        bst = cgutils.alloca_once(builder, vec)
        builder.store(inf, bst)
        sliding = llvm.as_i1(builder, slide)
        adj_on = llvm.bool_vec(builder, adjusted, L)
        n_ox = builder.add(builder.add(sx, sx), one)
        with cgutils.for_range(builder, n_ox) as lo_:
            ox = lo_.index
            cond = builder.and_(sliding, builder.icmp_signed(">", ox, ir.Constant(i64, 0)))
            with builder.if_else(cond) as (then, otherwise):
                with then:  # one column in, one out
                    cin = vload(4, [builder.sub(builder.add(ox, ws), one), t0])
                    cout = vload(4, [builder.sub(ox, one), t0])
                    builder.store(builder.fadd(builder.load(ac), builder.fsub(cin, cout)), ac)
                with otherwise:
                    builder.store(ir.Constant(vec, [0.0] * L), ac)
                    with cgutils.for_range(builder, ws) as lc:
                        cq = vload(4, [builder.add(ox, lc.index), t0])
                        builder.store(builder.fadd(builder.load(ac), cq), ac)
            a = builder.load(ac)
            shift = builder.sub(ox, sx)
            ea = load_f32(context, builder, tys[2], ar[2], [y, builder.add(x, shift)])
            sd = vload(3, [y, builder.add(builder.add(xs0, shift), t0)])
            e = builder.fsub(llvm.splat(builder, ea, L), sd)
            adj = builder.fsub(a, builder.fmul(builder.fmul(e, e), llvm.splat(builder, inv_n, L)))
            m_ = builder.select(adj_on, adj, a)
            b = builder.load(bst)
            builder.store(builder.select(builder.fcmp_ordered("<", m_, b), m_, b), bst)
        sd_c = vload(3, [y, builder.add(xs0, t0)])
        e_c = builder.fsub(llvm.splat(builder, sa, L), sd_c)
        return _finish_chunk(
            context, builder, tys[5], ar[5], tys[6], ar[6], builder.load(bst), sd_c, e_c, thr,
            inv_n, first, sign, t_lo, t0, n_d, i,
        )  # fmt: skip

    return sig, codegen


class _WindowCode:
    """Codegen shared by the unrolled chunks: the window columns' sums over the rows (each in its
    own vector register) and each candidate's lowest measure over the shifts, for one window size
    h and shift sx, reading the arrays src, dst, sum_src, sum_dst (numba structs ar, types tys)."""

    def __init__(self, context, builder, tys, ar, h, sx, adjusted, inv_n):
        self.context, self.builder, self.tys, self.ar = context, builder, tys, ar
        self.h, self.sx, self.ws, self.rx = h, sx, 2 * h + 1, h + sx
        self.cols = 2 * (h + sx) + 1
        L = CHUNK
        self.f32, self.i64 = ir.FloatType(), ir.IntType(64)
        self.vec = ir.VectorType(self.f32, L)
        self.fma = llvm.vector_fn(builder, f"llvm.fma.v{L}f32", self.vec, 3)
        self.zero = ir.Constant(self.vec, [0.0] * L)
        self.inf = ir.Constant(self.vec, [float("inf")] * L)
        self.adj_on = llvm.bool_vec(builder, adjusted, L)
        self.inv = llvm.splat(builder, inv_n, L)

    def const(self, v):
        return ir.Constant(self.i64, v)

    def vload(self, k, inds):
        return load_row_f32(self.context, self.builder, self.tys[k], self.ar[k], inds)

    def sload(self, k, inds):
        return load_f32(self.context, self.builder, self.tys[k], self.ar[k], inds)

    def columns(self, x, y, xs0, t0, which):
        """{c: the sum over the window rows of (src[., x - rx + c] - dst[., xs0 - rx + t0 + c + t])^2
        for the chunk's candidates t} for the column indices c in which."""
        b, h = self.builder, self.h
        acc = {c: self.zero for c in which}
        base = b.add(b.sub(xs0, self.const(self.rx)), t0)
        xl = b.sub(x, self.const(self.rx))
        for r in range(self.ws):
            yr = b.add(y, self.const(r - h))
            for c in which:
                sv = llvm.splat(b, self.sload(0, [yr, b.add(xl, self.const(c))]), CHUNK)
                dv = self.vload(1, [yr, b.add(base, self.const(c))])
                v = b.fsub(sv, dv)
                acc[c] = b.call(self.fma, [v, v, acc[c]])
        return acc

    def lowest_over_shifts(self, acc, x, y, xs0, t0):
        """Each candidate's lowest measure over the shifted windows, from the column sums acc."""
        b = self.builder
        bst = self.inf
        # each window's column total from sums of 2 and 4 columns shared between the shifts
        pair = {c: b.fadd(acc[c], acc[c + 1]) for c in range(self.cols - 1)}
        quad = {c: b.fadd(pair[c], pair[c + 2]) for c in range(self.cols - 3)}
        for ox in range(2 * self.sx + 1):
            a = None
            c = ox
            while c + 4 <= ox + self.ws:
                a = quad[c] if a is None else b.fadd(a, quad[c])
                c += 4
            while c < ox + self.ws:
                a = acc[c] if a is None else b.fadd(a, acc[c])
                c += 1
            shift = self.const(ox - self.sx)
            ea = llvm.splat(b, self.sload(2, [y, b.add(x, shift)]), CHUNK)
            sd = self.vload(3, [y, b.add(b.add(xs0, shift), t0)])
            e = b.fsub(ea, sd)
            m_ = b.select(self.adj_on, b.fsub(a, b.fmul(b.fmul(e, e), self.inv)), a)
            bst = b.select(b.fcmp_ordered("<", m_, bst), m_, bst)
        return bst


def _make_window_chunk(h, sx):
    """_centred_chunk / _shifted_chunk for one window size and shift, unrolled: each window
    column's sum over the rows stays in its own vector register (no column sums in memory), and
    each shifted window is summed from them directly (what sliding gives for integer images)."""
    cols = 2 * (h + sx) + 1

    @intrinsic
    def window_chunk(typingctx, strip, feat, plan, t0, first):
        _check_structs(strip, feat, plan)
        i8 = types.int64
        sig = types.int64(strip, feat, plan, i8, i8)

        def codegen(context, builder, signature, args):
            from numba.core import cgutils

            tys, ar = _strip(context, builder, signature.args[0], args[0])
            i, x, y, xs0, t_lo, sa, _ = _feature(builder, args[1])
            n_d, sign, _, _, thr, inv_n, adjusted, track = _plan(builder, args[2])
            t0, first = args[3:]
            track = llvm.as_i1(builder, track)
            code = _WindowCode(context, builder, tys, ar, h, sx, adjusted, inv_n)
            L = CHUNK
            f32, i64 = ir.FloatType(), ir.IntType(64)
            vec = ir.VectorType(f32, L)

            def window(bst, sd_c, e_c):
                return _finish_chunk(
                    context, builder, tys[5], ar[5], tys[6], ar[6], bst, sd_c, e_c, thr, inv_n,
                    first, sign, t_lo, t0, n_d, i, track=track,
                )  # fmt: skip

            # The pre-rejection first: a chunk whose candidates are all rejected or unknown has
            # nothing to compute (its values are NaN), only counts.
            sd_c = code.vload(3, [y, builder.add(xs0, t0)])
            e_c = builder.fsub(llvm.splat(builder, sa, L), sd_c)
            known = builder.fcmp_ordered("==", sd_c, sd_c)
            thr_on = llvm.bool_vec(
                builder, builder.fcmp_ordered(">", thr, ir.Constant(f32, 0.0)), L
            )
            fabs = llvm.vector_fn(builder, f"llvm.fabs.v{L}f32", vec, 1)
            rej = builder.and_(
                builder.and_(known, thr_on),
                builder.fcmp_ordered(">", builder.call(fabs, [e_c]), llvm.splat(builder, thr, L)),
            )
            live = builder.and_(known, builder.not_(rej))
            any_live = builder.icmp_unsigned(
                "!=", builder.bitcast(live, ir.IntType(L)), ir.Constant(ir.IntType(L), 0)
            )
            result = cgutils.alloca_once(builder, i64)
            with builder.if_else(any_live, likely=True) as (then, otherwise):
                with then:
                    acc = code.columns(x, y, xs0, t0, range(cols))
                    bst = code.lowest_over_shifts(acc, x, y, xs0, t0)
                    builder.store(window(bst, sd_c, e_c), result)
                with otherwise:
                    lane = ir.Constant(ir.VectorType(i64, L), list(range(L)))
                    fresh = builder.icmp_signed(">=", lane, llvm.splat(builder, first, L))
                    n_rej = llvm.ctpop(
                        builder, builder.bitcast(builder.and_(rej, fresh), ir.IntType(L))
                    )
                    builder.store(builder.shl(builder.zext(n_rej, i64), code.const(32)), result)
                    # the chunk's values NaN (out[i] is not filled beforehand)
                    up = builder.icmp_signed(">", sign, code.const(0))
                    k_up = builder.add(t_lo, t0)
                    k_dn = builder.sub(builder.sub(builder.sub(n_d, code.const(1)), t_lo), t0)
                    pos = builder.select(up, k_up, builder.sub(k_dn, code.const(L - 1)))
                    p_ = llvm.item_pointer(context, builder, tys[5], ar[5], [i, pos], vec)
                    builder.store(ir.Constant(vec, [float("nan")] * L), p_, align=4)
            return builder.load(result)

        return sig, codegen

    return window_chunk


def _make_window_run(h, sx, n):
    """_make_window_chunk's chunk for n features of one row (out rows i .. i + n - 1, state[k]
    feature k's running lowest), feature k + 1 lying RUN_STEP px right of feature k, or twice
    that where bit k + 1 of `wide` is set: each feature adds only the window columns the one
    before lacks, the others are that one's registers. Every chunk is computed (no all-rejected
    shortcut: its values and counts come out the same). Same values."""
    cols = 2 * (h + sx) + 1
    step = RUN_STEP

    @intrinsic
    def window_run(typingctx, strip, feat, plan, t0, first, wide):
        _check_structs(strip, feat, plan)
        i8 = types.int64
        sig = types.int64(strip, feat, plan, i8, i8, i8)

        def codegen(context, builder, signature, args):
            tys, ar = _strip(context, builder, signature.args[0], args[0])
            i, x, y, xs0, t_lo, _, _ = _feature(builder, args[1])
            n_d, sign, _, _, thr, inv_n, adjusted, track = _plan(builder, args[2])
            t0, first, wide = args[3:]
            track = llvm.as_i1(builder, track)
            code = _WindowCode(context, builder, tys, ar, h, sx, adjusted, inv_n)
            total = code.const(0)
            xk, xs0k = x, xs0
            acc = code.columns(xk, y, xs0k, t0, range(cols))
            for k in range(n):
                if k > 0:
                    bit = builder.and_(builder.lshr(wide, code.const(k)), code.const(1))
                    two = builder.icmp_unsigned("!=", bit, code.const(0))
                    off = builder.select(two, code.const(2 * step), code.const(step))
                    xk = builder.add(xk, off)
                    xs0k = builder.add(xs0k, off)
                    # columns the one before holds at c + step (and, two steps over, at c + 2 step)
                    nxt = {
                        c: builder.select(two, acc[c + 2 * step], acc[c + step])
                        for c in range(cols - 2 * step)
                    }
                    middle = range(cols - 2 * step, cols - step)
                    with builder.if_else(two) as (then, otherwise):
                        with then:
                            fresh = code.columns(xk, y, xs0k, t0, middle)
                            then_end = builder.block
                        with otherwise:
                            else_end = builder.block
                    for c in middle:
                        phi = builder.phi(code.vec)
                        phi.add_incoming(fresh[c], then_end)
                        phi.add_incoming(acc[c + step], else_end)
                        nxt[c] = phi
                    nxt.update(code.columns(xk, y, xs0k, t0, range(cols - step, cols)))
                    acc = nxt
                bst = code.lowest_over_shifts(acc, xk, y, xs0k, t0)
                sd_c = code.vload(3, [y, builder.add(xs0k, t0)])
                sa = code.sload(2, [y, xk])
                e_c = builder.fsub(llvm.splat(builder, sa, CHUNK), sd_c)
                res = _finish_chunk(
                    context, builder, tys[5], ar[5], tys[6], ar[6], bst, sd_c, e_c, thr, inv_n,
                    first, sign, t_lo, t0, n_d, builder.add(i, code.const(k)),
                    state_at=(code.const(k),), track=track,
                )  # fmt: skip
                total = builder.add(total, res)
            return total

        return sig, codegen

    return window_run


# 7 x 7 windows centred (the pipeline's) and shifted by up to 3 columns; 9 x 9 windows centred
# (the back-check's) and shifted by up to 4 columns (the stereo service's defaults)
window_chunk_3_0 = _make_window_chunk(3, 0)
window_chunk_3_3 = _make_window_chunk(3, 3)
window_chunk_4_0 = _make_window_chunk(4, 0)
window_chunk_4_4 = _make_window_chunk(4, 4)
# runs of 2 .. 4 features of the defaults' 9 x 9 windows: shifted (the search), centred (the
# back-check, whose start pixels keep the features' spacing where their disparities agree)
window_run_4_0_2 = _make_window_run(4, 0, 2)
window_run_4_0_3 = _make_window_run(4, 0, 3)
window_run_4_0_4 = _make_window_run(4, 0, 4)
window_run_4_4_2 = _make_window_run(4, 4, 2)
window_run_4_4_3 = _make_window_run(4, 4, 3)
window_run_4_4_4 = _make_window_run(4, 4, 4)


@intrinsic
def lowest_lane(typingctx, state):
    """The k of the lowest value over the chunk lanes' running lowest (state rows 0: value, NaN
    never lowest; 1: its k as float32; ties: the lower k), or -1 when no lane has a value."""
    _require_rows(state)
    sig = types.int64(state)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        L = CHUNK
        f32, i64 = ir.FloatType(), ir.IntType(64)
        vec = ir.VectorType(f32, L)
        inf_v = ir.Constant(vec, [float("inf")] * L)

        def row(r):
            p_ = cgutils.get_item_pointer(
                context, builder, ty, ary, [ir.Constant(i64, r), ir.Constant(i64, 0)]
            )
            return builder.load(builder.bitcast(p_, vec.as_pointer()), align=4)

        v = row(0)
        v = builder.select(builder.fcmp_ordered("==", v, v), v, inf_v)
        low = llvm.horizontal_min(builder, v)
        at_low = builder.fcmp_ordered("==", v, llvm.splat(builder, low, L))
        k = llvm.horizontal_min(builder, builder.select(at_low, row(1), inf_v))
        none = builder.fcmp_ordered("==", low, ir.Constant(f32, float("inf")))
        return builder.select(none, ir.Constant(i64, -1), builder.fptosi(k, i64))

    return sig, codegen
