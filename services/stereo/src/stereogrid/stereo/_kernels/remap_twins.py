"""remap_lanes' plain twins (the same names, arguments and values, on any target) and the
per-pixel blend that both drivers' edge path and the twins share."""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.stereo._kernels.lanes import CHUNK
from stereogrid.stereo._kernels.remap_lanes import REMAP_SPAN


@njit(cache=True, inline="always")
def bilinear_px(src, x, y):
    """One rectified pixel from its float32 source point (x, y) (src float32 or uint8)."""
    H, W = src.shape
    xf = np.floor(x)
    yf = np.floor(y)
    if not (xf >= 0 and yf >= 0 and xf <= W - 2 and yf <= H - 2):  # NaN fails every test
        return np.float32(np.nan)
    i = int(xf)
    j = int(yf)
    u = x - xf
    v = y - yf
    a = np.float32(src[j, i])
    b = np.float32(src[j, i + 1])
    c = np.float32(src[j + 1, i])
    d = np.float32(src[j + 1, i + 1])
    top = a + u * (b - a)
    bot = c + u * (d - c)
    return top + v * (bot - top)


def _make_bilinear_chunk(n_rows):
    """remap_lanes' chunk for spans of n_rows source rows, lane by lane: each tap read where the
    vector code's permutes pick it (the column index modulo REMAP_SPAN, rows outside the span
    taken as its first), so that a span that failed to hold a chunk's taps gives the same wrong
    values on every path and the tests against the reference catch it anywhere."""

    @njit(cache=True)
    def bilinear_chunk(src, mx, my, r, c0, lb, by, out):
        H, W = src.shape
        for m in range(CHUNK):
            x = mx[r, c0 + m]
            y = my[r, c0 + m]
            xf = np.floor(x)
            yf = np.floor(y)
            if not (xf >= 0 and yf >= 0 and xf <= W - 2 and yf <= H - 2):
                out[r, c0 + m] = np.nan
                continue
            col = int(xf) - lb
            row = int(yf) - by
            row = row if 1 <= row <= n_rows - 2 else 0
            i0 = lb + (col % REMAP_SPAN)
            i1 = lb + ((col + 1) % REMAP_SPAN)
            j = by + row
            u = x - xf
            v = y - yf
            a = np.float32(src[j, i0])
            b = np.float32(src[j, i1])
            c = np.float32(src[j + 1, i0])
            d = np.float32(src[j + 1, i1])
            top = a + u * (b - a)
            bot = c + u * (d - c)
            out[r, c0 + m] = top + v * (bot - top)

    return bilinear_chunk


bilinear_chunk2 = _make_bilinear_chunk(2)
bilinear_chunk3 = _make_bilinear_chunk(3)
bilinear_chunk4 = _make_bilinear_chunk(4)
