"""The flatfish spot operator and the spot catalogue (pure numpy over numba kernels).

At every pixel the operator weighs hypotheses that a dark spot of one of a ladder of radii is
centred there: for each radius it takes the mean and spread of the disc interior and of a
surrounding annulus, and scores

    annulus mean - interior mean - inner_frac * interior sd - outer_frac * annulus sd.

Spotness is the best score over the radii (with that radius). Parts of the masks beyond the
image get zero weight, so the operator runs up to the edge. The report subtracts "fractions of
the variances"; we subtract fractions of the standard deviations, which keeps the score in grey
levels so that its sign does not depend on the image contrast (same tolerance to uneven lighting
and glare, one less parameter to retune per camera).

The catalogue is the local maxima of positive spotness, each refined to the darkness-weighted
centroid of its blob (sub-pixel), with the spots cut by the image border or merged with a dark
region dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.calibrate import _kernels as K


@dataclass(frozen=True)
class SpotParams:
    r_min: float = 2.0  # smallest spot radius hypothesis, px
    r_max: float = 18.0  # largest, px
    ratio: float = 1.25  # between successive radii (the annulus radii are ladder rungs too)
    gap_steps: int = 1  # annulus inner edge: this many rungs above the interior radius
    outer_steps: int = 3  # annulus outer edge: this many rungs above (1.25^3 ≈ 2 × radius)
    inner_frac: float = 2.0
    outer_frac: float = 1.0
    min_score: float = 0.0
    min_contrast: float = 8.0  # grey levels between annulus and interior at a spot

    def ladder(self) -> np.ndarray:
        if not (0.5 <= self.r_min < self.r_max and self.ratio > 1.01):
            raise ValueError(
                f"spot radii need 0.5 <= r_min < r_max and ratio > 1.01, got "
                f"{self.r_min}, {self.r_max}, {self.ratio}"
            )
        n = math.floor(math.log(self.r_max / self.r_min) / math.log(self.ratio) + 1e-9) + 1
        return self.r_min * self.ratio ** np.arange(n + self.outer_steps)


@dataclass
class Spotness:
    score: np.ndarray  # (H, W) best score over the radii (grey levels)
    radius: np.ndarray  # (H, W) radius of the best hypothesis
    inner_mean: np.ndarray
    outer_mean: np.ndarray


@dataclass
class SpotCatalogue:
    xy: np.ndarray  # (N, 2) refined spot centres (x, y) in pixels
    radius: np.ndarray  # (N,) operator radius
    score: np.ndarray  # (N,) spotness at the maximum
    area: np.ndarray  # (N,) blob area in pixels
    peak_xy: np.ndarray  # (N, 2) int, the local maximum
    dropped: int  # maxima dropped (cut by the border, merged, no contrast)

    def __len__(self) -> int:
        return len(self.xy)


def _check_image(image: np.ndarray, what: str = "image") -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    if a.ndim != 2:
        raise ValueError(f"{what} must be a grey H×W image, got shape {a.shape}")
    if a.shape[0] < 16 or a.shape[1] < 16:
        raise ValueError(f"{what} is {a.shape[1]} × {a.shape[0]}; at least 16 × 16 is needed")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{what} holds NaN or infinite pixels")
    return a


def _ladder_tables(params: SpotParams):
    radii = params.ladder()
    reach = np.floor(radii).astype(np.int64)
    R = int(reach.max())
    halfws = np.zeros((len(radii), R + 1), dtype=np.int64)
    for k, r in enumerate(radii):
        dy = np.arange(reach[k] + 1)
        halfws[k, : reach[k] + 1] = np.floor(np.sqrt(np.maximum(r * r - dy * dy, 0.0)))
    K = len(radii)
    n_hyp = K - params.outer_steps
    outer = np.full(K, -1, dtype=np.int64)
    gap = np.zeros(K, dtype=np.int64)
    outer[:n_hyp] = np.arange(n_hyp) + params.outer_steps
    gap[:n_hyp] = np.arange(n_hyp) + params.gap_steps
    return radii, halfws, reach, gap, outer


def spotness(image: np.ndarray, params: SpotParams | None = None) -> Spotness:
    """The spot operator at every pixel of a grey image."""
    params = params or SpotParams()
    img = _check_image(image)
    radii, halfws, reach, gap, outer = _ladder_tables(params)
    s, r, mi, mo = K.spot_operator(
        img, radii, halfws, reach, params.inner_frac, params.outer_frac, gap, outer
    )
    return Spotness(s, r, mi, mo)


def catalogue(
    image: np.ndarray, params: SpotParams | None = None, sp: Spotness | None = None
) -> tuple[SpotCatalogue, Spotness]:
    """Every spot in the image: the local maxima of positive spotness, refined to sub-pixel."""
    params = params or SpotParams()
    img = _check_image(image)
    if sp is None:
        sp = spotness(img, params)
    peaks = K.local_maxima(sp.score, sp.radius, params.min_score, 2)
    xy, rad, score, area, keep_peaks = [], [], [], [], []
    dropped = 0
    for x, y in peaks:
        fg, bg = sp.inner_mean[y, x], sp.outer_mean[y, x]
        r = sp.radius[y, x]
        if bg - fg < params.min_contrast:
            dropped += 1
            continue
        reach = math.ceil(4.0 * r) + 3
        cx, cy, a, flags = K.refine_spot(img, int(x), int(y), fg, bg, reach, 2)
        if flags or not math.isfinite(cx):
            dropped += 1
            continue
        xy.append((cx, cy))
        rad.append(r)
        score.append(sp.score[y, x])
        area.append(a)
        keep_peaks.append((x, y))
    cat = SpotCatalogue(
        np.array(xy, dtype=np.float64).reshape(-1, 2),
        np.array(rad, dtype=np.float64),
        np.array(score, dtype=np.float64),
        np.array(area, dtype=np.int64),
        np.array(keep_peaks, dtype=np.int64).reshape(-1, 2),
        dropped,
    )
    return _merge_duplicates(cat), sp


def _merge_duplicates(cat: SpotCatalogue) -> SpotCatalogue:
    """Two maxima of one blob refine to the same centroid: keep the stronger."""
    if len(cat) < 2:
        return cat
    order = np.argsort(-cat.score)
    keep = []
    taken = np.zeros(len(cat), dtype=bool)
    for i in order:
        if taken[i]:
            continue
        d = np.hypot(*(cat.xy - cat.xy[i]).T)
        same = (d < max(1.0, 0.5 * cat.radius[i])) & ~taken
        taken |= same
        keep.append(i)
    keep = np.sort(np.array(keep))
    return SpotCatalogue(
        cat.xy[keep],
        cat.radius[keep],
        cat.score[keep],
        cat.area[keep],
        cat.peak_xy[keep],
        cat.dropped + len(cat) - len(keep),
    )
