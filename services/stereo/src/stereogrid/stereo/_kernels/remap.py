"""The bilinear remap (rectification through lookup tables).

For each rectified pixel, its source point (x, y) in the raw image: the bilinear blend of the
four pixels around it, NaN when one of them lies outside the image (cv2.remap's rule with a NaN
border) or the point is not finite. Sixteen neighbouring rectified pixels draw on a narrow band
of the raw image (a calibration's maps vary slowly), so on AVX-512 a chunk's taps are picked out
of three or four rows' 32-pixel spans by two-source permutes instead of gathered one by one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.stereo._kernels import remap_lanes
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


@njit(cache=True)
def remap_bilinear_avx512(src, map_x, map_y, span_x, span_y, span_rows, out):
    """out[r, c] = src (float32, or uint8: the same values as its float32 copy, without making
    it) bilinear at (map_x[r, c], map_y[r, c]): CHUNK pixels at a time
    where remap_spans found a span, the others one by one (the same float32 operations either
    way). AVX-512 only (stereogrid.simd.has_avx512()): elsewhere the permutes do not compile."""
    Ho, Wo = map_x.shape
    for r in range(Ho):
        for ch in range(span_x.shape[1]):
            c0 = ch * CHUNK
            n = span_rows[r, ch]
            if n == 2:
                remap_lanes.bilinear_chunk2(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            elif n == 3:
                remap_lanes.bilinear_chunk3(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            elif n == 4:
                remap_lanes.bilinear_chunk4(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            else:
                for c in range(c0, min(c0 + CHUNK, Wo)):
                    out[r, c] = bilinear_px(src, map_x[r, c], map_y[r, c])


@njit(cache=True)
def remap_bilinear(src, map_x, map_y, out):
    """remap_bilinear_avx512's values on any target (its portable twin): bilinear_px at every
    pixel."""
    Ho, Wo = map_x.shape
    for r in range(Ho):
        for c in range(Wo):
            out[r, c] = bilinear_px(src, map_x[r, c], map_y[r, c])


@njit(cache=True)
def remap_spans(map_x, map_y, W, H):
    """Per chunk of CHUNK rectified pixels (row r, columns ch * CHUNK ..): the source span its
    valid taps lie in, span_x (first column of REMAP_SPAN), span_y (first row), span_rows (2, 3
    or 4 rows, the fewest that hold them; 0: no span fits, or a partial chunk: pixel by pixel) for
    a W x H source."""
    Ho, Wo = map_x.shape
    nch = (Wo + CHUNK - 1) // CHUNK
    # int32: the three tables in about half the memory of int64 ones, read again every frame
    span_x = np.zeros((Ho, nch), np.int32)
    span_y = np.zeros((Ho, nch), np.int32)
    span_rows = np.zeros((Ho, nch), np.int8)
    if W < REMAP_SPAN or H < 4:
        return span_x, span_y, span_rows
    for r in range(Ho):
        for ch in range(Wo // CHUNK):
            x_lo = W
            x_hi = -1
            y_lo = H
            y_hi = -1
            for c in range(ch * CHUNK, ch * CHUNK + CHUNK):
                xf = np.floor(map_x[r, c])
                yf = np.floor(map_y[r, c])
                if xf >= 0 and yf >= 0 and xf <= W - 2 and yf <= H - 2:
                    i = int(xf)
                    j = int(yf)
                    x_lo = min(x_lo, i)
                    x_hi = max(x_hi, i)
                    y_lo = min(y_lo, j)
                    y_hi = max(y_hi, j)
            if x_hi < 0:  # no valid tap: every lane NaN
                x_lo = 0
                x_hi = 0
                y_lo = 0
                y_hi = 0
            x0 = min(x_lo, W - REMAP_SPAN)
            if x_hi + 1 - x0 >= REMAP_SPAN:
                continue
            for n in (2, 3, 4):
                y0 = min(y_lo, H - n)
                if y_hi + 1 - y0 <= n - 1:
                    span_x[r, ch] = x0
                    span_y[r, ch] = y0
                    span_rows[r, ch] = n
                    break
    return span_x, span_y, span_rows
