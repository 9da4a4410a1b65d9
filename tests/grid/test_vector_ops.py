"""The grid's hand-written LLVM operations (_kernels.vector), their generic-LLVM build (what a
non-x86 target compiles: the clamp as selects, no inline assembly) and their plain twins
(_kernels.portable), each against a plain numpy reference on ordinary and hostile inputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from stereogrid import simd
from stereogrid.grid._kernels import portable, vector
from stereogrid.grid._kernels.arguments import NO_MARK
from stereogrid.grid._kernels.lanes import F_ROWS, I_IDX, I_REM, I_ROWS, LANES, lane_load
from stereogrid.grid._kernels.traverse import ray_start

from . import reference as ref


@njit
def _row4_vector(flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi, whole):
    return vector.row4(flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi, whole)


@njit
def _add_clamped_vector(arr, idx, value, lo, hi):
    vector.add_clamped(arr, idx, value, lo, hi)


@njit
def _lowest_bit_vector(mask):
    return vector.lowest_bit(mask)


@njit
def _walk_vector(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp):
    return vector.walk_lanes(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp)


@njit
def _walk_generic(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp):
    return vector.walk_lanes_generic(lane_f, lane_i, flat, mark, miss, lo, hi, keep, stamp)


ROW4 = {"vector": _row4_vector, "portable": portable.row4}
ADD_CLAMPED = {"vector": _add_clamped_vector, "portable": portable.add_clamped}
LOWEST_BIT = {"vector": _lowest_bit_vector, "portable": portable.lowest_bit}
WALK = {"vector": _walk_vector, "generic": _walk_generic, "portable": portable.walk_lanes}


def _row4_reference(flat, idx, dab, sab, fk0, gc, uc, nk, kr2, thr, value, lo, hi):
    n = 0
    for m in range(nk + 1):
        wc = (np.float64(fk0) + m) - gc
        dd = dab + wc * uc
        r2 = (sab + wc * wc) - dd * dd
        if r2 * kr2 < thr:
            flat[idx + m] = min(max(int(flat[idx + m]) + value, lo), hi)
            n += 1
    return n


@pytest.mark.parametrize("op", ["vector", "portable"])
def test_row4_equals_reference(op):
    """Rows of 1-4 cells, some ending at the array's last element (the masked lanes past it must
    touch nothing), values near the clamp, thresholds that take some cells and leave others;
    whole (four cells in the array: one vector load and store) where it may be, or not."""
    rng = np.random.default_rng(21)
    size = 37
    for trial in range(400):
        buf = np.full(size + 8, 777, np.int16)
        flat = buf[:size]
        flat[:] = rng.integers(-32767, 32768, size)
        nk = int(rng.integers(0, 4))
        idx = size - 1 - nk if trial % 3 == 0 else int(rng.integers(0, size - nk))
        gc = rng.uniform(-3, 3)
        args = (
            idx, rng.uniform(-2, 2), rng.uniform(0, 6), rng.integers(-4, 4) + 0.5, gc,
            rng.uniform(-1, 1), nk, rng.uniform(0.5, 4), rng.uniform(-1, 20),
            np.int32(rng.integers(-9000, 9000)), np.int32(-30000), np.int32(31000),
        )  # fmt: skip
        want = flat.copy()
        n_want = _row4_reference(want, *args)
        got = flat.copy()
        gbuf = np.concatenate([got, buf[size:]])
        whole = idx + 3 < size and trial % 2 == 0
        n_got = ROW4[op](gbuf[:size], *args, whole)
        np.testing.assert_array_equal(gbuf[:size], want)
        assert n_got == n_want
        assert (gbuf[size:] == 777).all()


@pytest.mark.parametrize("op", ["vector", "portable"])
def test_add_clamped_equals_reference(op):
    rng = np.random.default_rng(22)
    arr = rng.integers(-32767, 32768, 50).astype(np.int16)
    want = arr.astype(np.int64)
    for _ in range(300):
        i = int(rng.integers(0, 50))
        v = int(rng.integers(-40000, 40000))
        lo, hi = sorted(rng.integers(-32767, 32768, 2))
        ADD_CLAMPED[op](arr, i, np.int32(v), np.int32(lo), np.int32(hi))
        want[i] = min(max(want[i] + v, lo), hi)
    np.testing.assert_array_equal(arr, want)


@pytest.mark.parametrize("op", ["vector", "portable"])
def test_lowest_bit_equals_reference(op):
    rng = np.random.default_rng(23)
    masks = [1, 2, 1 << 15, (1 << 16) - 1, 1 << 62, *rng.integers(1, 1 << 16, 50).tolist()]
    for m in masks:
        assert LOWEST_BIT[op](np.int64(m)) == (m & -m).bit_length() - 1


@njit
def _load_lanes(g0s, g1s, nx, ny, nz, lane_f, lane_i):
    """Each ray r's traversal state into lane r (as thin_points loads it); returns the steps."""
    stx, sty = ny * nz, nz
    steps_out = np.empty(LANES, np.int64)
    for r in range(LANES):
        _, i, j, k, steps, _, dx, dy, dz, invx, invy, invz = ray_start(
            g0s[r, 0], g0s[r, 1], g0s[r, 2], g1s[r, 0], g1s[r, 1], g1s[r, 2], nx, ny, nz,
            0, nx, False, (0, 0, 0, 0, 0, 0),
        )  # fmt: skip
        lane_load(
            lane_f, lane_i, r, i * stx + j * sty + k, i, j, k, g0s[r, 0], g0s[r, 1], g0s[r, 2],
            dx, dy, dz, invx, invy, invz, stx, sty,
        )  # fmt: skip
        lane_i[I_REM * LANES + r] = steps
        steps_out[r] = steps
    return steps_out


def _lane_rays(rng, dims, axis_aligned=False):
    """LANES rays inside the grid with at least one crossing each (their reference cells)."""
    g0s, g1s, cells = [], [], []
    while len(g0s) < LANES:
        a = rng.uniform(0.0, 1.0, 3) * np.array(dims, float)
        b = rng.uniform(0.0, 1.0, 3) * np.array(dims, float)
        if axis_aligned and len(g0s) % 2:
            b[1:] = a[1:]  # along x only: two axes never cross
        c = ref.traverse(a, b, dims)
        if len(c) >= 2:
            g0s.append(a)
            g1s.append(b)
            cells.append(c)
    return np.array(g0s), np.array(g1s), cells


@pytest.mark.parametrize("op", ["vector", "generic", "portable"])
@pytest.mark.parametrize("forgetting", [False, True])
def test_walk_lanes_equals_reference(op, forgetting):
    """walk_lanes walks every lane until the first ends: lane r's first k cells (k the fewest
    crossings left) get the miss, lane after lane, step after step; the lanes stop at their k-th
    crossing and the mask names those with none left. Tight clamps and cells near them exercise
    the clamp (cmov on x86, selects in the generic build, plain code in the twin)."""
    rng = np.random.default_rng(24 + forgetting)
    dims = (13, 11, 17)
    for trial in range(30):
        g0s, g1s, cells = _lane_rays(rng, dims, axis_aligned=trial % 2 == 1)
        grid = rng.integers(-700, 700, dims).astype(np.int16)
        mark = rng.integers(0, 3, dims).astype(np.uint8) if forgetting else NO_MARK
        miss, lo, hi, keep, stamp = -104 if trial % 3 else 91, -600, 650, 50000, 2
        lane_f = np.empty(F_ROWS * LANES)
        lane_i = np.empty(I_ROWS * LANES, np.int64)
        steps = _load_lanes(g0s, g1s, *dims, lane_f, lane_i)
        np.testing.assert_array_equal(steps, [len(c) - 1 for c in cells])
        k = int(steps.min())
        want = grid.astype(np.int64)
        want_mark = mark.copy()
        for s in range(k):
            for r in range(LANES):
                i, j, c = cells[r][s]
                v = want[i, j, c]
                if forgetting and want_mark[i, j, c] != stamp:
                    want_mark[i, j, c] = stamp
                    v = np.sign(v) * ((abs(v) * keep) >> 16)
                want[i, j, c] = min(max(v + miss, lo), hi)
        got = grid.copy()
        got_mark = mark.copy()
        mask = WALK[op](
            lane_f, lane_i, got.reshape(-1), got_mark, np.int32(miss), np.int32(lo),
            np.int32(hi), keep, stamp,
        )  # fmt: skip
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_mark, want_mark)
        assert mask == sum(1 << r for r in range(LANES) if steps[r] == k)
        here = [int(np.ravel_multi_index(tuple(cells[r][k]), dims)) for r in range(LANES)]
        np.testing.assert_array_equal(lane_i[I_IDX * LANES : (I_IDX + 1) * LANES], here)
        np.testing.assert_array_equal(lane_i[I_REM * LANES : (I_REM + 1) * LANES], steps - k)


def test_whole_rows_of_targets_without_avx512bw():
    """row4 loads and stores whole rows only where the target has no AVX-512BW (in process on
    such a target, above); on an AVX-512BW target the row tests run again here for an AVX2 one."""
    if "avx512bw" not in simd.target_features():
        return  # test_row4_equals_reference and the fat kernel tests took that path already
    tests = [
        "tests/grid/test_vector_ops.py::test_row4_equals_reference",
        "tests/grid/test_kernels.py::test_fat_rays_at_the_grid_edges_touch_nothing_outside",
        "tests/grid/test_kernels.py::test_fat_rays_in_the_kernels_azimuth_order_equal_reference",
    ]
    env = {**os.environ, "NUMBA_CPU_NAME": "haswell", "STEREOGRID_SIMD": "auto"}
    env.pop("NUMBA_CPU_FEATURES", None)
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
        env=env, capture_output=True, text=True, cwd=Path(__file__).parents[2], timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert " passed" in r.stdout and "skipped" not in r.stdout
