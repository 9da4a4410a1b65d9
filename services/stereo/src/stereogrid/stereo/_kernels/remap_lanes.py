"""The remap's AVX-512 lanes: CHUNK rectified pixels at a time, their taps picked out of a source
span by two-source permutes (stereogrid.simd.llvm.permute2: build only where
stereogrid.simd.has_avx512()). remap.bilinear_px is their plain twin."""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic

from stereogrid.simd import llvm
from stereogrid.stereo._kernels.lanes import CHUNK

REMAP_SPAN = 2 * CHUNK  # source pixels a chunk's permutes pick from, per row


def _make_bilinear_chunk(n_rows):
    """The intrinsic for a chunk whose valid taps lie in source rows by .. by + n_rows - 1 and
    columns lb .. lb + REMAP_SPAN - 1: the same float32 operations as remap.bilinear_px, lane-wise."""

    @intrinsic
    def bilinear_chunk(typingctx, src, mx, my, r, c0, lb, by, out):
        from numba.core.errors import TypingError

        llvm.require_c_contiguous("the remap's vectors", src, mx, my, out)
        if src.dtype not in (types.float32, types.uint8):
            raise TypingError(f"the remap reads float32 or uint8 images, got {src.dtype}")
        i8 = types.int64
        sig = types.void(src, mx, my, i8, i8, i8, i8, out)

        def codegen(context, builder, signature, args):
            from numba.core import cgutils

            s_ty, mx_ty, my_ty, _, _, _, _, o_ty = signature.args
            s = context.make_array(s_ty)(context, builder, args[0])
            ma = context.make_array(mx_ty)(context, builder, args[1])
            na = context.make_array(my_ty)(context, builder, args[2])
            oa = context.make_array(o_ty)(context, builder, args[7])
            r, c0, lb, by = args[3:7]
            L = CHUNK
            f32, i32, i64 = ir.FloatType(), ir.IntType(32), ir.IntType(64)
            vf, vi = ir.VectorType(f32, L), ir.VectorType(i32, L)

            def vload(ty, ary, inds):
                p_ = cgutils.get_item_pointer(context, builder, ty, ary, inds)
                ety = context.get_data_type(ty.dtype)
                v_ = builder.load(builder.bitcast(p_, ir.VectorType(ety, L).as_pointer()), align=1)
                return v_ if ety == f32 else builder.uitofp(v_, vf)  # uint8: exact

            x = vload(mx_ty, ma, [r, c0])
            y = vload(my_ty, na, [r, c0])
            floor = llvm.vector_fn(builder, f"llvm.floor.v{L}f32", vf, 1)
            xf = builder.call(floor, [x])
            yf = builder.call(floor, [y])
            u = builder.fsub(x, xf)
            v = builder.fsub(y, yf)
            H, W = cgutils.unpack_tuple(builder, s.shape, 2)
            two = ir.Constant(i64, 2)
            zero = ir.Constant(vf, [0.0] * L)
            w_max = llvm.splat(builder, builder.sitofp(builder.sub(W, two), f32), L)
            h_max = llvm.splat(builder, builder.sitofp(builder.sub(H, two), f32), L)
            valid = builder.and_(
                builder.and_(
                    builder.fcmp_ordered(">=", xf, zero), builder.fcmp_ordered("<=", xf, w_max)
                ),
                builder.and_(
                    builder.fcmp_ordered(">=", yf, zero), builder.fcmp_ordered("<=", yf, h_max)
                ),
            )
            # invalid lanes (NaN, far outside) point at the span's first pixel: converted
            # safely, their result replaced by NaN below
            lb32 = llvm.splat(builder, builder.trunc(lb, i32), L)
            by32 = llvm.splat(builder, builder.trunc(by, i32), L)
            col = builder.sub(builder.fptosi(builder.select(valid, xf, zero), vi), lb32)
            col = builder.select(valid, col, ir.Constant(vi, [0] * L))
            row = builder.sub(builder.fptosi(builder.select(valid, yf, zero), vi), by32)
            row = builder.select(valid, row, ir.Constant(vi, [0] * L))
            col1 = builder.add(col, ir.Constant(vi, [1] * L))
            left_tap, right_tap = [], []  # per source row: each lane's pixel at col, col + 1
            for k in range(n_rows):
                yy = builder.add(by, ir.Constant(i64, k))
                lo = vload(s_ty, s, [yy, lb])
                hi = vload(s_ty, s, [yy, builder.add(lb, ir.Constant(i64, L))])
                left_tap.append(llvm.permute2(builder, lo, col, hi))
                right_tap.append(llvm.permute2(builder, lo, col1, hi))

            def pick(taps, first):  # each lane's tap from row `row + first` of the span
                out_v = taps[first]
                for k in range(1, n_rows - 1):
                    at = builder.icmp_signed("==", row, ir.Constant(vi, [k] * L))
                    out_v = builder.select(at, taps[first + k], out_v)
                return out_v

            a, b = pick(left_tap, 0), pick(right_tap, 0)
            c, d = pick(left_tap, 1), pick(right_tap, 1)
            top = builder.fadd(a, builder.fmul(u, builder.fsub(b, a)))
            bot = builder.fadd(c, builder.fmul(u, builder.fsub(d, c)))
            res = builder.fadd(top, builder.fmul(v, builder.fsub(bot, top)))
            res = builder.select(valid, res, ir.Constant(vf, [float("nan")] * L))
            p_ = cgutils.get_item_pointer(context, builder, o_ty, oa, [r, c0])
            builder.store(res, builder.bitcast(p_, vf.as_pointer()), align=4)
            return context.get_dummy_value()

        return sig, codegen

    return bilinear_chunk


bilinear_chunk2 = _make_bilinear_chunk(2)  # every lane's taps on the same two source rows
bilinear_chunk3 = _make_bilinear_chunk(3)
bilinear_chunk4 = _make_bilinear_chunk(4)
