"""Vertical alignment check (the report: lens iris and focus changes shift images ~1 px).

The full 4-direction interest operator picks features; the 2D correlator searches each one over the
disparity range and a small vertical extent (±max_dy rows); each best match's vertical offset is
interpolated to sub-pixel and histogrammed; the histogram's peak gives the right image's offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import StereoRig
from stereogrid.stereo import interest
from stereogrid.stereo._kernels import curves as curve_kernels
from stereogrid.stereo._kernels import windows as window_kernels
from stereogrid.stereo.config import StereoConfig, search_range
from stereogrid.stereo.images import check_pair


@dataclass
class Alignment:
    offset_px: float  # right image offset in rows (positive: right image lower); NaN if unknown
    offsets: np.ndarray  # (M,) sub-pixel vertical offset of each counted best match
    histogram: np.ndarray  # (B,) counts
    bin_edges: np.ndarray  # (B + 1,)
    features: int  # full-interest features searched
    used: int  # best matches counted

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.offset_px))

    def differs_from(self, calibrated_px: float, tolerance_px: float) -> bool:
        return self.ok and abs(self.offset_px - calibrated_px) > tolerance_px


def check_vertical_alignment(
    left: np.ndarray,
    right: np.ndarray,
    rig: StereoRig | None,
    config: StereoConfig | None = None,
) -> Alignment:
    """Estimate the right image's vertical offset from a sample of full-interest features."""
    config = config or StereoConfig()
    config.validate()
    a, b = check_pair(left, right)
    ac, cc = config.alignment, config.correlator
    lo, hi = search_range(rig, config)
    W = a.shape[1]
    feats = interest.select(a, config.interest, x_range=(W // 2, W), directions="full")
    if len(feats) > ac.sample:
        order = np.argsort(-feats.strength, kind="stable")[: ac.sample]
        feats = feats.take(np.sort(order))
    h = cc.window // 2
    n = float(cc.window * cc.window)
    thr = cc.mean_reject_fraction * cc.brightness_range * n if cc.mean_reject_fraction > 0 else 0.0
    ndy = 2 * ac.max_dy + 1
    vol = np.empty((len(feats), hi - lo + 1, ndy), np.float32)
    search = curve_kernels.make_search(lo, hi - lo + 1, -1, h, thr, cc.measure == "adjusted")
    curve_kernels.match_volume_2d(
        a,
        b,
        window_kernels.box_sum(a, h),
        window_kernels.box_sum(b, h),
        feats.px[:, 0].astype(np.int64),
        feats.px[:, 1].astype(np.int64),
        search,
        int(ac.max_dy),
        vol,
    )
    offsets = subpixel_offsets(vol, ac.max_dy, ac.max_measure)
    edges = np.arange(-ac.max_dy - 0.5, ac.max_dy + 0.5 + 1e-9, ac.bin_px)
    hist, edges = np.histogram(offsets, bins=edges)
    return Alignment(
        offset_px=histogram_peak(offsets, hist, edges),
        offsets=offsets,
        histogram=hist,
        bin_edges=edges,
        features=len(feats),
        used=int(offsets.size),
    )


def subpixel_offsets(vol: np.ndarray, max_dy: int, max_measure: float) -> np.ndarray:
    """Sub-pixel vertical offset of each feature's best match in a (F, D, 2 max_dy + 1) volume.

    Features whose best match is worse than max_measure, lies on the vertical edge of the search
    (the true offset may be beyond it) or has no vertical neighbours are left out.
    """
    out = []
    for v in vol:
        if not np.isfinite(v).any():
            continue
        k, j = np.unravel_index(np.nanargmin(v), v.shape)
        best = v[k, j]
        if best > max_measure or j == 0 or j == v.shape[1] - 1:
            continue
        c0, cm, cp = best, v[k, j - 1], v[k, j + 1]
        if not (np.isfinite(cm) and np.isfinite(cp)):
            continue
        den = cm - 2 * c0 + cp
        off = 0.0 if den <= 0 else float(np.clip(0.5 * (cm - cp) / den, -0.5, 0.5))
        out.append(j - max_dy + off)
    return np.asarray(out, np.float64)


def histogram_peak(offsets: np.ndarray, hist: np.ndarray, edges: np.ndarray) -> float:
    """Mean of the offsets within one bin of the histogram's fullest bin (NaN when too few)."""
    if offsets.size < 5:
        return float("nan")
    i = int(np.argmax(hist))
    lo, hi = edges[max(0, i - 1)], edges[min(len(edges) - 1, i + 2)]
    near = offsets[(offsets >= lo) & (offsets <= hi)]
    return float(near.mean()) if near.size else float("nan")
