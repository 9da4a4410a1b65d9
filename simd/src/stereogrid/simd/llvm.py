"""The llvmlite helpers that every hand-written (numba ``@intrinsic``) kernel shares.

Only generic LLVM operations and intrinsics are emitted (vectors, masked loads and stores,
prefetch, ctpop / cttz, fma / fabs / floor), which LLVM lowers on any target, except where a name
says otherwise: ``permute2`` is AVX-512F only, ``clamp(cmov=True)`` is x86 inline assembly.
Intrinsic names that carry a pointer type are spelled here, once, for the llvmlite the workspace
pins (LLVM with opaque pointers: ``.p0``).
"""

from __future__ import annotations

import llvmlite.binding as _llvm
from llvmlite import ir

I1 = ir.IntType(1)
I8 = ir.IntType(8)
I16 = ir.IntType(16)
I32 = ir.IntType(32)
I64 = ir.IntType(64)
F32 = ir.FloatType()
F64 = ir.DoubleType()

# LLVM 15 made opaque pointers the default and 17 the only kind: their overloaded intrinsics are
# named ".p0" whatever they point to. Older LLVMs mangle the pointee into the name.
_OPAQUE = _llvm.llvm_version_info[0] >= 15


def pointer_suffix(pointee: ir.Type) -> str:
    """The overload suffix of a pointer to `pointee` in an intrinsic's name (".p0" on the LLVM
    the pins allow)."""
    if _OPAQUE:
        return ".p0"
    if isinstance(pointee, ir.VectorType):
        return f".p0v{pointee.count}{pointee.element}"
    return f".p0{pointee}"


def declare(builder: ir.IRBuilder, name: str, fnty: ir.FunctionType) -> ir.Function:
    """The module's function `name`, declared with `fnty` the first time it is asked for."""
    try:
        return builder.module.get_global(name)
    except KeyError:
        return ir.Function(builder.module, fnty, name=name)


def vector_fn(builder: ir.IRBuilder, name: str, vec: ir.Type, nargs: int) -> ir.Function:
    """An elementwise intrinsic taking and giving `vec` (e.g. f"llvm.fma.v16f32", nargs 3)."""
    return declare(builder, name, ir.FunctionType(vec, [vec] * nargs))


def splat(builder: ir.IRBuilder, x: ir.Value, n: int) -> ir.Value:
    """<n x T> with every lane x."""
    return lanes(builder, [x] * n)


def lanes(builder: ir.IRBuilder, values: list) -> ir.Value:
    """The vector of the given scalar values, lane by lane."""
    v = ir.Constant(ir.VectorType(values[0].type, len(values)), ir.Undefined)
    for m, x in enumerate(values):
        v = builder.insert_element(v, x, ir.Constant(I32, m))
    return v


def as_i1(builder: ir.IRBuilder, flag: ir.Value) -> ir.Value:
    """A numba boolean argument (i1 or i8) as an i1."""
    if flag.type == I1:
        return flag
    return builder.icmp_unsigned("!=", flag, ir.Constant(flag.type, 0))


def bool_vec(builder: ir.IRBuilder, flag: ir.Value, n: int) -> ir.Value:
    """A scalar boolean (i1, or numba's i8) splat to <n x i1>."""
    return splat(builder, as_i1(builder, flag), n)


def mask_bits(builder: ir.IRBuilder, mask: ir.Value) -> ir.Value:
    """An <n x i1> mask as an i64 whose bit m is lane m."""
    n = mask.type.count
    return builder.zext(builder.bitcast(mask, ir.IntType(n)), I64)


def bits_mask(builder: ir.IRBuilder, bits: ir.Value, n: int) -> ir.Value:
    """The low n bits of an integer as an <n x i1> mask (bit m: lane m)."""
    return builder.bitcast(builder.trunc(bits, ir.IntType(n)), ir.VectorType(I1, n))


def masked_load(builder, ptr, mask, passthru, align: int):
    """Load the lanes of *ptr (a pointer to a vector) that mask sets; the others are passthru.
    Lanes outside the mask touch no memory."""
    vec = passthru.type
    name = f"llvm.masked.load.v{vec.count}{vec.element}{pointer_suffix(vec)}"
    fn = declare(
        builder,
        name,
        ir.FunctionType(vec, [vec.as_pointer(), I32, ir.VectorType(I1, vec.count), vec]),
    )
    return builder.call(fn, [ptr, ir.Constant(I32, align), mask, passthru])


def masked_store(builder, value, ptr, mask, align: int) -> None:
    """Store the lanes of value that mask sets to *ptr; the others touch no memory."""
    vec = value.type
    name = f"llvm.masked.store.v{vec.count}{vec.element}{pointer_suffix(vec)}"
    fnty = ir.FunctionType(
        ir.VoidType(), [vec, vec.as_pointer(), I32, ir.VectorType(I1, vec.count)]
    )
    builder.call(declare(builder, name, fnty), [value, ptr, ir.Constant(I32, align), mask])


def prefetch(builder, ptr, *, write: bool = True, locality: int = 3) -> None:
    """A data-cache prefetch hint for *ptr (never faults, whatever ptr is)."""
    i8p = I8.as_pointer()
    fn = declare(
        builder,
        f"llvm.prefetch{pointer_suffix(I8)}",
        ir.FunctionType(ir.VoidType(), [i8p, I32, I32, I32]),
    )
    p = builder.bitcast(ptr, i8p)
    args = [ir.Constant(I32, int(write)), ir.Constant(I32, locality), ir.Constant(I32, 1)]
    builder.call(fn, [p, *args])


def ctpop(builder, v: ir.Value) -> ir.Value:
    """The number of set bits of an integer (of v's width)."""
    return builder.call(builder.module.declare_intrinsic("llvm.ctpop", [v.type]), [v])


def cttz(builder, v: ir.Value) -> ir.Value:
    """The index of v's lowest set bit; v must not be 0 (the result would be undefined)."""
    fn = builder.module.declare_intrinsic(
        "llvm.cttz", [v.type], ir.FunctionType(v.type, [v.type, I1])
    )
    return builder.call(fn, [v, ir.Constant(I1, 1)])


_ASM_READY = False


def clamp(builder, v: ir.Value, lo: ir.Value, hi: ir.Value, *, cmov: bool = False) -> ir.Value:
    """min(max(v, lo), hi) of i32 values. cmov: as two x86 conditional moves in inline assembly
    (LLVM's x86 passes turn a short loop's selects into branches, which mispredict on values near
    the bounds); otherwise selects, on any target."""
    global _ASM_READY
    if cmov:
        if not _ASM_READY:
            _llvm.initialize_native_asmparser()
            _ASM_READY = True
        fnty = ir.FunctionType(I32, [I32, I32, I32])
        code = "cmpl $1, $0; cmovll $1, $0; cmpl $2, $0; cmovgl $2, $0"
        return builder.asm(fnty, code, "=r,r,r,0,~{flags}", [lo, hi, v], False)
    v = builder.select(builder.icmp_signed("<", v, lo), lo, v)
    return builder.select(builder.icmp_signed(">", v, hi), hi, v)


def compiler_barrier(builder, *pointers) -> None:
    """An empty inline-assembly block that may read and write the memory behind `pointers` (no
    instruction is emitted): LLVM completes the stores to it before the block and reloads what
    it reads after, instead of forwarding stored values (e.g. turning loads of a vector stored
    to memory back into lane extractions)."""
    global _ASM_READY
    if not _ASM_READY:
        _llvm.initialize_native_asmparser()
        _ASM_READY = True
    fnty = ir.FunctionType(ir.VoidType(), [p.type for p in pointers])
    constraints = ",".join(["r"] * len(pointers) + ["~{memory}"])
    builder.asm(fnty, "", constraints, list(pointers), True)


def horizontal_min(builder, v: ir.Value) -> ir.Value:
    """The lowest lane of a float vector holding no NaN (a halving tree of compares and selects:
    exact, whatever the order)."""
    n = v.type.count
    while n > 1:
        n //= 2
        lo = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(I32, n), list(range(n))))
        hi = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(I32, n), list(range(n, 2 * n))))
        v = builder.select(builder.fcmp_ordered("<", hi, lo), hi, lo)
    return builder.extract_element(v, ir.Constant(I32, 0))


def permute2(builder, lo: ir.Value, index: ir.Value, hi: ir.Value) -> ir.Value:
    """AVX-512F only: lane m of the result is lane index[m] of the 32 lanes lo ++ hi (<16 x float>
    each; vpermi2ps). Build kernels that call it only where stereogrid.simd.has_avx512()."""
    vf = ir.VectorType(F32, 16)
    fn = declare(
        builder,
        "llvm.x86.avx512.vpermi2var.ps.512",
        ir.FunctionType(vf, [vf, ir.VectorType(I32, 16), vf]),
    )
    return builder.call(fn, [lo, index, hi])


def item_pointer(context, builder, ary_type, ary, indices, pointee: ir.Type | None = None):
    """Pointer to ary[indices] (a numba array), as a pointer to `pointee` when given (a vector
    type, for vector loads of consecutive elements)."""
    from numba.core import cgutils

    p = cgutils.get_item_pointer(context, builder, ary_type, ary, indices)
    return p if pointee is None else builder.bitcast(p, pointee.as_pointer())


def require_c_contiguous(what: str, *arrays) -> None:
    """Vector loads read consecutive elements: refuse (at typing) arrays that are not
    C-contiguous."""
    from numba import types
    from numba.core.errors import TypingError

    for a in arrays:
        if not isinstance(a, types.Array) or a.layout != "C":
            raise TypingError(f"{what} needs C-contiguous arrays, got {a}")
