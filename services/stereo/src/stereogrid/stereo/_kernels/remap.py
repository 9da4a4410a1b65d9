"""The bilinear remap (rectification through lookup tables).

For each rectified pixel, its source point (x, y) in the raw image: the bilinear blend of the
four pixels around it, NaN when one of them lies outside the image (cv2.remap's rule with a NaN
border) or the point is not finite. Sixteen neighbouring rectified pixels draw on a narrow band
of the raw image (a calibration's maps vary slowly), so on AVX-512 a chunk's taps are picked out
of two to four rows' 32-pixel spans by two-source permutes instead of gathered one by one;
remap_twins does the same lane by lane on any target.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from stereogrid.stereo._kernels import remap_lanes, remap_twins
from stereogrid.stereo._kernels.lanes import CHUNK
from stereogrid.stereo._kernels.remap_lanes import REMAP_SPAN
from stereogrid.stereo._kernels.remap_twins import bilinear_px


class RemapSpans(NamedTuple):
    """Per chunk of CHUNK rectified pixels (row r, columns ch * CHUNK ..) of a map: the source
    span its valid taps lie in (remap_spans)."""

    x: np.ndarray  # (Ho, chunks) int32: the span's first column (REMAP_SPAN columns)
    y: np.ndarray  # (Ho, chunks) int32: its first row
    rows: np.ndarray  # (Ho, chunks) int8: 2, 3 or 4 rows; 0: pixel by pixel


def _make_remap_bilinear(lanes):
    """The remap driver over one set of chunk lanes (remap_lanes, or their twins). The module is
    the closure's only variable: numba's disk cache tells the two drivers apart by it."""

    @njit(cache=True)
    def remap_bilinear(src, map_x, map_y, spans, out):
        """out[r, c] = src (float32, or uint8: the same values as its float32 copy, without
        making it) bilinear at (map_x[r, c], map_y[r, c]): CHUNK pixels at a time where
        remap_spans found a span (spans: its RemapSpans), the others one by one
        (the same float32 operations either way)."""
        span_x, span_y, span_rows = spans.x, spans.y, spans.rows
        Ho, Wo = map_x.shape
        for r in range(Ho):
            for ch in range(span_x.shape[1]):
                c0 = ch * CHUNK
                n = span_rows[r, ch]
                lb = np.int64(span_x[r, ch])
                by = np.int64(span_y[r, ch])
                if n == 2:
                    lanes.bilinear_chunk2(src, map_x, map_y, r, c0, lb, by, out)
                elif n == 3:
                    lanes.bilinear_chunk3(src, map_x, map_y, r, c0, lb, by, out)
                elif n == 4:
                    lanes.bilinear_chunk4(src, map_x, map_y, r, c0, lb, by, out)
                else:  # no span fits, or a partial chunk
                    for c in range(c0, min(c0 + CHUNK, Wo)):
                        out[r, c] = bilinear_px(src, map_x[r, c], map_y[r, c])

    return remap_bilinear


# The permute lanes: AVX-512F only (stereogrid.simd.has_avx512()), elsewhere they do not compile.
remap_bilinear_avx512 = _make_remap_bilinear(remap_lanes)
# Their plain twins: the same values on any target.
remap_bilinear_portable = _make_remap_bilinear(remap_twins)


@njit(cache=True)
def remap_spans(map_x, map_y, W, H):
    """The RemapSpans of maps into a W x H source: per chunk, the fewest rows (2, 3 or 4) of a
    REMAP_SPAN-column span that hold its valid taps (0: no span fits, or a partial chunk)."""
    Ho, Wo = map_x.shape
    nch = (Wo + CHUNK - 1) // CHUNK
    # int32: the three tables in about half the memory of int64 ones, read again every frame
    span_x = np.zeros((Ho, nch), np.int32)
    span_y = np.zeros((Ho, nch), np.int32)
    span_rows = np.zeros((Ho, nch), np.int8)
    if W < REMAP_SPAN or H < 4:
        return RemapSpans(span_x, span_y, span_rows)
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
    return RemapSpans(span_x, span_y, span_rows)
