"""The SIMD fence: the switch, the target description, and the shared llvmlite helpers compiled
into small kernels and compared with numpy (on this host's target, whatever it is)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from numba import njit, types
from numba.core.extending import intrinsic

from stereogrid import simd
from stereogrid.simd import llvm as sl


def _run(code: str, **env) -> str:
    e = {**os.environ, **env}
    return subprocess.run(
        [sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True
    ).stdout.strip()


def test_switch_reads_the_environment_and_refuses_unknown_values():
    code = "from stereogrid import simd; print(simd.mode(), simd.enabled(), simd.path())"
    assert _run(code, STEREOGRID_SIMD="off") == "off False portable"
    auto = _run(code, STEREOGRID_SIMD="auto").split()
    assert auto[:2] == ["auto", "True"] and auto[2] != "portable"
    bad = subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, "STEREOGRID_SIMD": "fast"},
        capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode != 0 and "STEREOGRID_SIMD is 'fast'" in bad.stderr
    with pytest.raises(ValueError, match="expected one of auto, off"):
        simd.configure("sometimes")


def test_named_target_sets_the_path():
    code = "from stereogrid import simd; print(simd.path()); print(simd.cpu())"
    if simd.is_x86():
        out = _run(code, NUMBA_CPU_NAME="haswell", STEREOGRID_SIMD="auto").splitlines()
        assert out[0] == "avx2" and "target haswell" in out[1]
        out = _run(code, NUMBA_CPU_NAME="skylake-avx512", STEREOGRID_SIMD="auto").splitlines()
        assert out[0] == "avx512"
        out = _run(
            code, NUMBA_CPU_NAME="haswell", NUMBA_CPU_FEATURES="+avx2,+avx512f",
            STEREOGRID_SIMD="auto",
        )  # fmt: skip
        assert out.splitlines()[0] == "avx512"
    d = simd.describe()
    assert set(d) == {"simd", "cpu"} and d["cpu"]


@pytest.mark.skipif(not simd.is_x86(), reason="x86 targets named")
def test_named_cpu_compiles_with_its_own_features():
    """NUMBA_CPU_NAME=haswell compiles AVX2 code (no zmm register) even on an AVX-512 host: numba
    alone would keep the host's features (the package's import sees to it)."""
    code = (
        "import numpy as np\n"
        "from stereogrid import simd\n"
        "from numba import njit\n"
        "f = njit(lambda a, b: a * b + 1.0)\n"
        "a = np.ones(1000); f(a, a)\n"
        "asm = ''.join(f.inspect_asm().values())\n"
        "print(simd.path(), 'zmm' in asm, 'ymm' in asm)"
    )
    assert _run(code, NUMBA_CPU_NAME="haswell", STEREOGRID_SIMD="auto") == "avx2 False True"


# ---------------------------------------------------------------- the helpers in small kernels


@intrinsic
def _masked_add4(typingctx, arr, idx, n, value):
    """arr[idx + m] += value for m < n (n <= 4), through a masked load and store; returns the
    ctpop of the mask."""
    sig = types.int64(arr, types.int64, types.int64, types.int16)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        _, idx, n, value = args
        v16 = sl.ir.VectorType(sl.I16, 4)
        lane = sl.ir.Constant(sl.ir.VectorType(sl.I64, 4), [0, 1, 2, 3])
        mask = builder.icmp_signed("<", lane, sl.splat(builder, n, 4))
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), v16.as_pointer())
        sl.prefetch(builder, ptr)
        old = sl.masked_load(builder, ptr, mask, sl.ir.Constant(v16, None), 2)
        sl.masked_store(builder, builder.add(old, sl.splat(builder, value, 4)), ptr, mask, 2)
        return builder.zext(sl.ctpop(builder, sl.mask_bits(builder, mask)), sl.I64)

    return sig, codegen


@njit
def _masked_add_kernel(arr, idx, n, value):
    return _masked_add4(arr, idx, n, value)


def test_masked_load_and_store_touch_only_the_masked_lanes():
    for n in range(5):
        a = np.arange(12, dtype=np.int16)
        ref = a.copy()
        ref[5 : 5 + n] += 7
        assert _masked_add_kernel(a, 5, n, np.int16(7)) == n
        np.testing.assert_array_equal(a, ref)
    # the row's end: lanes past it are masked off and read nothing
    a = np.zeros(3, np.int16)
    assert _masked_add_kernel(a, 1, 2, np.int16(1)) == 2
    np.testing.assert_array_equal(a, [0, 1, 1])


def _make_clamp(cmov):
    @intrinsic
    def clamp3(typingctx, v, lo, hi):
        sig = types.int32(types.int32, types.int32, types.int32)

        def codegen(context, builder, signature, args):
            return sl.clamp(builder, *args, cmov=cmov)

        return sig, codegen

    @njit
    def run(vs, lo, hi, out):
        for i in range(vs.shape[0]):
            out[i] = clamp3(vs[i], lo, hi)

    return run


@intrinsic
def _lowest(typingctx, m):
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return sl.cttz(builder, args[0])

    return sig, codegen


@njit
def _lowest_kernel(ms, out):
    for i in range(ms.shape[0]):
        out[i] = _lowest(ms[i])


def test_clamp_both_ways_and_cttz_match_numpy():
    rng = np.random.default_rng(0)
    vs = np.concatenate(
        [rng.integers(-(2**31), 2**31 - 1, 500), [-32768, 32767, -32769, 32768, 0]]
    ).astype(np.int32)
    ref = np.clip(vs, -32768, 32767)
    kinds = [False, True] if simd.is_x86() else [False]
    for cmov in kinds:
        out = np.empty_like(vs)
        _make_clamp(cmov)(vs, np.int32(-32768), np.int32(32767), out)
        np.testing.assert_array_equal(out, ref)
    ms = rng.integers(1, 2**62, 200).astype(np.int64)
    out = np.empty_like(ms)
    _lowest_kernel(ms, out)
    ref = np.array([(int(m) & -int(m)).bit_length() - 1 for m in ms])
    np.testing.assert_array_equal(out, ref)


def test_pointer_suffix_is_the_opaque_spelling_on_the_pinned_llvm():
    assert sl.pointer_suffix(sl.I8) == ".p0"
