"""Private numba kernels behind stereogrid.grid's validated public API, one module per algorithm:

- cells: a cell's saturating update and its forgetting trim (the arithmetic every kernel shares);
- traverse: one thin ray's exact voxel traversal (Amanatides & Woo) and its set-up;
- lanes: the state of LANES (16 or 8) thin rays walked at once in vector lanes;
- thin: thin rays (plain points rays in lanes, sensor-model rays one at a time);
- fat: fat rays (a sweep over the cell planes across the ray);
- plan: ray planning (each model ray's table row and stretch) and the rays' azimuth order;
- decay: decay and blur of the whole grid (forgetting's per-sensing passes);
- vector, portable: the hand-written LLVM operations (stereogrid.simd.llvm) and their plain twins;
  thin and fat build each kernel on both, and kernel_path() says which build runs;
- arguments: the kernels' structured arguments (named tuples of arrays).

Geometry is in cell units: a point g = (x - origin) / cell_size, so cell (i, j, k) spans
[i, i+1) x [j, j+1) x [k, k+1) and its centre is (i + 0.5, j + 0.5, k + 0.5).

Every ray kernel takes a slab [x_lo, x_hi) of the grid's first axis and touches only cells inside
it. A thread per slab, each going through all rays in the same order (the kernel's own, which
depends on the rays alone), gives every cell the same sequence of saturating additions as one
thread over the whole grid: results are identical for any thread count and any slab boundaries.
"""

from stereogrid import simd

PATHS = ("vector", "portable")


def kernel_path() -> str:
    """Which build of the ray kernels runs: "vector" (on vector's hand-written operations) unless
    the stereogrid.simd switch is off, then "portable" (their plain twins)."""
    return "vector" if simd.enabled() else "portable"
