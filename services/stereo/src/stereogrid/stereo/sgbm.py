"""A second stereo stage: OpenCV's semi-global matcher (StereoSGBM) as StereoEvidence.

SGBM gives one disparity per pixel. The evidence keeps a budget of them, spread evenly over the
pixels that pass the left-right check, one hypothesis each, weighted by a confidence made of:

- left-right agreement: exp(-(e / lr_sigma_px)^2), e the distance between the left view's
  disparity and the right view's at the matched pixel (a second SGBM run on the mirrored pair);
- uniqueness: how much the matching cost at the chosen disparity undercuts the best cost farther
  than `peak_px` from it, m = (c2 - c1) / c2 over a census-free zero-mean SAD window; the
  confidence rises linearly to 1 at m = unique_margin.

weight = w_min + (w_max - w_min) * agreement * uniqueness. Pure numpy and OpenCV: no bus here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from annotated_types import Ge, Gt, Interval


@dataclass
class SgbmConfig:
    # OpenCV StereoSGBM (3-way), the peer `stereogrid eval map` measures against
    block: Annotated[int, Ge(1)] = 5
    uniqueness: Annotated[int, Ge(0)] = 10  # OpenCV's uniquenessRatio (percent)
    speckle_window: Annotated[int, Ge(0)] = 100
    speckle_range: Annotated[int, Ge(0)] = 2
    # hypotheses a pair: the dense disparities are sampled down to this many
    budget: Annotated[int, Ge(1)] = 2500
    # left-right check: pixels whose two views disagree by more are not sampled
    lr_max_px: Annotated[float, Gt(0)] = 1.0
    lr_sigma_px: Annotated[float, Gt(0)] = 1.0
    # uniqueness: the cost window (odd), the distance beyond which a minimum is another peak, and
    # the relative margin that gives full confidence
    cost_window: Annotated[int, Ge(3)] = 7
    peak_px: Annotated[int, Ge(1)] = 2
    unique_margin: Annotated[float, Gt(0)] = 0.25
    w_min: Annotated[float, Interval(gt=0, le=1)] = 0.05
    w_max: Annotated[float, Interval(gt=0, le=1)] = 0.95

    def validate(self) -> None:
        if self.block % 2 == 0 or self.cost_window % 2 == 0:
            raise ValueError("sgbm.block and sgbm.cost_window must be odd")
        if not self.w_min <= self.w_max:
            raise ValueError("sgbm.w_min must not exceed sgbm.w_max")


@dataclass
class SgbmResult:
    feature_px: np.ndarray  # N x 2 float32 (u, v)
    disparity: np.ndarray  # N float32
    weight: np.ndarray  # N float32
    agreement: np.ndarray  # N float32
    uniqueness: np.ndarray  # N float32
    valid_pixels: int  # pixels that passed the left-right check


def _matcher(lo: int, n: int, c: SgbmConfig):
    return cv2.StereoSGBM_create(
        minDisparity=lo, numDisparities=n, blockSize=c.block, P1=8 * c.block * c.block,
        P2=32 * c.block * c.block, disp12MaxDiff=-1, uniquenessRatio=c.uniqueness,
        speckleWindowSize=c.speckle_window, speckleRange=c.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )  # fmt: skip


def match(left: np.ndarray, right: np.ndarray, d_range: tuple[int, int],
          config: SgbmConfig | None = None) -> SgbmResult:  # fmt: skip
    """One hypothesis per sampled pixel of a rectified uint8 pair, disparities in d_range."""
    c = config or SgbmConfig()
    c.validate()
    left, right = np.asarray(left), np.asarray(right)
    if left.shape != right.shape or left.ndim != 2 or left.dtype != np.uint8:
        raise ValueError(f"sgbm: a grey uint8 pair of one shape, got {left.shape} {left.dtype} "
                         f"and {right.shape} {right.dtype}")  # fmt: skip
    lo, hi = max(0, int(d_range[0])), int(d_range[1])
    n = max(16, math.ceil((hi - lo + 1) / 16.0) * 16)
    w = left.shape[1]
    dl = _matcher(lo, n, c).compute(left, right).astype(np.float32) / 16.0
    # the right view's disparities: the mirrored pair matched the same way
    dr = _matcher(lo, n, c).compute(right[:, ::-1].copy(), left[:, ::-1].copy())
    dr = (dr.astype(np.float32) / 16.0)[:, ::-1]
    v, u = np.nonzero(dl > lo)
    d = dl[v, u]
    ur = np.rint(u - d).astype(np.int64)
    inside = (ur >= 0) & (ur < w)
    v, u, d, ur = v[inside], u[inside], d[inside], ur[inside]
    back = dr[v, ur]
    err = np.where(back > lo, np.abs(back - d), np.inf)
    ok = err <= c.lr_max_px
    v, u, d, err = v[ok], u[ok], d[ok], err[ok]
    valid = len(d)
    if valid > c.budget:  # evenly over the valid pixels, in row order
        pick = np.linspace(0, valid - 1, c.budget).astype(np.int64)
        v, u, d, err = v[pick], u[pick], d[pick], err[pick]
    agree = np.exp(-((err / c.lr_sigma_px) ** 2))
    uniq = _uniqueness(left, right, u, v, d, lo, lo + n - 1, c)
    weight = c.w_min + (c.w_max - c.w_min) * agree * uniq
    px = np.stack([u, v], axis=1).astype(np.float32)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return SgbmResult(px, f32(d), f32(weight), f32(agree), f32(uniq), valid)


def _uniqueness(left, right, u, v, d, lo, hi, c: SgbmConfig) -> np.ndarray:
    """Per sample: min(1, (c2 - c1) / c2 / unique_margin), from zero-mean SAD costs of a
    cost_window box at each integer disparity."""
    if len(u) == 0:
        return np.zeros(0, np.float32)
    k = c.cost_window
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    Lm = L - cv2.blur(L, (k, k))
    Rm = R - cv2.blur(R, (k, k))
    h, w = L.shape
    disps = np.arange(lo, hi + 1)
    costs = np.full((len(disps), len(u)), np.inf, np.float32)
    for i, dd in enumerate(disps):
        diff = np.full((h, w), 255.0, np.float32)
        if dd < w:
            diff[:, dd:] = np.abs(Lm[:, dd:] - Rm[:, : w - dd])
        costs[i] = cv2.blur(diff, (k, k))[v, u]
    di = np.clip(np.rint(d).astype(np.int64) - lo, 0, len(disps) - 1)
    cols = np.arange(len(u))
    c1 = costs[di, cols]
    far = np.abs(disps[:, None] - (di + lo)[None, :]) > c.peak_px
    c2 = np.where(far, costs, np.inf).min(axis=0)
    margin = np.where(np.isfinite(c2) & (c2 > 0), (c2 - c1) / np.maximum(c2, 1e-6), 0.0)
    return np.clip(margin / c.unique_margin, 0.0, 1.0).astype(np.float32)
