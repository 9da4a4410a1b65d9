"""numba kernel of the map merge: a source sparse grid's evidence read at the centres of target
bricks' cells under an affine map of cell units (tests/localize/test_merge.py checks it against
merge.resample_reference, its plain numpy form)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stereogrid.grid._kernels.bricks import find, local, pack


@njit(cache=True, nogil=True)
def gather_resampled(targets, bt, R, t, dims_t, pool, keys, vals, shift, dims_s, out):
    """out[q, c] = evidence of the source cell whose box holds the centre of cell c (C order in a
    brick of bt^3) of target brick targets[q], mapped to source cell units by x -> R x + t; 0
    outside either grid or in an absent source brick."""
    m = (1 << shift) - 1
    s2 = 2 * shift
    s3 = 3 * shift
    for q in range(targets.shape[0]):
        cur = np.int64(-1)
        slot = np.int64(-1)
        c = 0
        for a in range(bt):
            i = targets[q, 0] * bt + a
            for b in range(bt):
                j = targets[q, 1] * bt + b
                for d in range(bt):
                    k = targets[q, 2] * bt + d
                    out[q, c] = 0
                    if i < dims_t[0] and j < dims_t[1] and k < dims_t[2]:
                        x, y, z = i + 0.5, j + 0.5, k + 0.5
                        si = math.floor(R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0])
                        sj = math.floor(R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1])
                        sk = math.floor(R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2])
                        if (0 <= si < dims_s[0] and 0 <= sj < dims_s[1]
                                and 0 <= sk < dims_s[2]):  # fmt: skip
                            si, sj, sk = np.int64(si), np.int64(sj), np.int64(sk)
                            key = pack(si >> shift, sj >> shift, sk >> shift)
                            if key != cur:
                                cur = key
                                slot = find(keys, vals, key)
                            if slot >= 0:
                                out[q, c] = pool[(slot << s3) + local(si, sj, sk, m, shift, s2)]
                    c += 1
