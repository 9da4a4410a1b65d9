"""What the stereo kernels' vector code shares: the lane count and vector views of array rows."""

from __future__ import annotations

from llvmlite import ir

from stereogrid.simd import llvm

# Lanes per vector (<16 x float>: one AVX-512 register, two AVX2 ones): the strip correlator's
# candidates, extract_peaks' positions and the remap's pixels are taken this many at a time.
CHUNK = 16

# The strip correlator's runs: features of one row spaced by one or two interest windows (4 or 8
# px at the default) share most window columns at the same candidates (feature k + 1's column c
# is feature k's c + step), up to RUN_MAX features together.
RUN_STEP = 4
RUN_MAX = 4


def row_pointer(context, builder, ty, ary, inds, n: int = CHUNK):
    """Pointer to ary[inds] and the n - 1 elements after it on the last axis, as one <n x dtype>."""
    return llvm.item_pointer(
        context, builder, ty, ary, inds, ir.VectorType(context.get_data_type(ty.dtype), n)
    )


def load_row_f32(context, builder, ty, ary, inds, align: int = 4):
    """ary[inds] .. (CHUNK consecutive elements) as <CHUNK x float> (float64 arrays rounded)."""
    v = builder.load(row_pointer(context, builder, ty, ary, inds), align=align)
    vec = ir.VectorType(llvm.F32, CHUNK)
    return v if v.type == vec else builder.fptrunc(v, vec)


def load_f32(context, builder, ty, ary, inds):
    """The scalar ary[inds] as a float (float64 arrays rounded)."""
    v = builder.load(llvm.item_pointer(context, builder, ty, ary, inds))
    return v if v.type == llvm.F32 else builder.fptrunc(v, llvm.F32)


def fields(builder, value, n: int) -> list:
    """The n members of a (named) tuple argument, in order."""
    return [builder.extract_value(value, k) for k in range(n)]
