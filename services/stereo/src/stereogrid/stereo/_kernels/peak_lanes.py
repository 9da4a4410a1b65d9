"""extract_peaks' lanes as vector code: CHUNK positions of a match curve at a time, as bit masks
(numba intrinsics over stereogrid.simd.llvm). peak_twins holds their plain twins."""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic

from stereogrid.simd import llvm
from stereogrid.stereo._kernels.lanes import CHUNK


def _chunk(context, builder, ty, ary, i, k):
    """curves[i, k .. k + CHUNK) as one <CHUNK x float>."""
    return builder.load(
        llvm.item_pointer(context, builder, ty, ary, [i, k], ir.VectorType(llvm.F32, CHUNK)),
        align=4,
    )


@intrinsic
def peak_mask(typingctx, curves, i, k0, D):
    """Bit m set where curves[i, k0 + m] (m < CHUNK, k0 + CHUNK <= D) is a peak: a value, lower
    than its left neighbour and not above its right one, a missing (NaN) or absent neighbour
    counting as higher (extract_peaks' rule)."""
    llvm.require_c_contiguous("extract_peaks' vectors", curves)
    i8 = types.int64
    sig = types.int64(curves, i8, i8, i8)

    def codegen(context, builder, signature, args):
        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        _, i, k0, D = args
        L = CHUNK
        vec = ir.VectorType(llvm.F32, L)
        nan = ir.Constant(vec, [float("nan")] * L)
        one = ir.Constant(llvm.I64, 1)
        v = _chunk(context, builder, ty, ary, i, k0)
        first = builder.icmp_signed("==", k0, ir.Constant(llvm.I64, 0))
        last = builder.icmp_signed("==", builder.add(k0, ir.Constant(llvm.I64, L)), D)
        # neighbours: loaded one position over, or shifted in from NaN at the curve's ends (the
        # load's index clamped so that it stays inside the curve either way)
        lv_end = builder.shuffle_vector(
            nan, v, ir.Constant(ir.VectorType(llvm.I32, L), [L - 1, *range(L, 2 * L - 1)])
        )
        rv_end = builder.shuffle_vector(
            v, nan, ir.Constant(ir.VectorType(llvm.I32, L), [*range(1, L), L])
        )
        left = builder.select(first, k0, builder.sub(k0, one))
        right = builder.select(last, k0, builder.add(k0, one))
        lv = builder.select(first, lv_end, _chunk(context, builder, ty, ary, i, left))
        rv = builder.select(last, rv_end, _chunk(context, builder, ty, ary, i, right))
        ok = builder.and_(
            builder.fcmp_ordered("==", v, v),
            builder.and_(
                builder.or_(
                    builder.fcmp_unordered("uno", lv, lv), builder.fcmp_ordered("<", v, lv)
                ),
                builder.or_(
                    builder.fcmp_unordered("uno", rv, rv), builder.fcmp_ordered("<=", v, rv)
                ),
            ),
        )
        return llvm.mask_bits(builder, ok)

    return sig, codegen


@intrinsic
def lowest_bit(typingctx, m):
    """The position of m's lowest set bit (m != 0)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return llvm.cttz(builder, args[0])

    return sig, codegen


@intrinsic
def bit_count(typingctx, m):
    """The number of set bits of m."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return llvm.ctpop(builder, args[0])

    return sig, codegen


@intrinsic
def masked_min(typingctx, curves, i, k0, mask):
    """The lowest of curves[i, k0 + m] over the lanes m set in mask (+inf when none), float32; the
    lanes must hold no NaN (peak lanes never do)."""
    llvm.require_c_contiguous("extract_peaks' vectors", curves)
    i8 = types.int64
    sig = types.float32(curves, i8, i8, i8)

    def codegen(context, builder, signature, args):
        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        _, i, k0, mask = args
        vec = ir.VectorType(llvm.F32, CHUNK)
        v = _chunk(context, builder, ty, ary, i, k0)
        on = llvm.bits_mask(builder, mask, CHUNK)
        v = builder.select(on, v, ir.Constant(vec, [float("inf")] * CHUNK))
        return llvm.horizontal_min(builder, v)

    return sig, codegen


def _make_compare_mask(op):
    @intrinsic
    def compare_mask(typingctx, curves, i, k0, value):
        llvm.require_c_contiguous("extract_peaks' vectors", curves)
        i8 = types.int64
        sig = types.int64(curves, i8, i8, types.float32)

        def codegen(context, builder, signature, args):
            ty = signature.args[0]
            ary = context.make_array(ty)(context, builder, args[0])
            _, i, k0, value = args
            v = _chunk(context, builder, ty, ary, i, k0)
            return llvm.mask_bits(
                builder, builder.fcmp_ordered(op, v, llvm.splat(builder, value, CHUNK))
            )

        return sig, codegen

    return compare_mask


# bit m set where curves[i, k0 + m] == value, resp. < value (float32 compares; NaN never)
equal_mask = _make_compare_mask("==")
less_mask = _make_compare_mask("<")
