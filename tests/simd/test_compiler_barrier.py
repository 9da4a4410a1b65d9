"""stereogrid.simd.llvm.compiler_barrier in a small kernel: a vector stored to memory, the
barrier, and its lanes loaded back one by one give the vector's values (on this host's target)."""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.core.extending import intrinsic

from stereogrid.simd import llvm as sl


@intrinsic
def _reversed_sum4(typingctx, arr):
    """sum(arr[m] * (4 - m)) for m < 4, the lanes going through a stack buffer and the barrier."""
    sig = types.int64(arr)
    sl.require_c_contiguous("_reversed_sum4", arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        v4 = sl.ir.VectorType(sl.I64, 4)
        vec = builder.load(sl.item_pointer(context, builder, signature.args[0], ary, [
            sl.ir.Constant(sl.I64, 0)], v4), align=8)  # fmt: skip
        vec = builder.mul(vec, sl.ir.Constant(v4, [4, 3, 2, 1]))
        buf = cgutils.alloca_once(builder, sl.I64, size=4)
        buf.align = 32  # the vector store below assumes its type's alignment
        builder.store(vec, builder.bitcast(buf, v4.as_pointer()), align=32)
        sl.compiler_barrier(builder, buf)
        total = sl.ir.Constant(sl.I64, 0)
        for m in range(4):
            total = builder.add(total, builder.load(builder.gep(buf, [sl.ir.Constant(sl.I64, m)])))
        return total

    return sig, codegen


@njit
def _kernel(a):
    return _reversed_sum4(a)


def test_compiler_barrier_keeps_the_stored_values():
    a = np.array([7, -3, 11, 5], np.int64)
    assert _kernel(a) == 7 * 4 - 3 * 3 + 11 * 2 + 5
    # the barrier is in the code (an empty block that clobbers memory), not optimised away
    (ir_text,) = _kernel.inspect_llvm().values()
    assert 'asm sideeffect "", "r,~{memory}"' in ir_text
