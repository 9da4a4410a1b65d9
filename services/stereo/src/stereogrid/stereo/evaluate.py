"""Accuracy of the stereo stage against ground-truth disparity, beside OpenCV StereoSGBM.

Pure: numpy, OpenCV and the stereo core; no bus, rerun or protobuf. `stereogrid eval stereo` (cli.py)
drives it.

Per pair, over the features the stage emits (those with at least one hypothesis) whose true
disparity is known:
- top1_bad2: fraction whose best hypothesis is more than 2 px from the truth;
- sgbm_bad2_same_px: the same for OpenCV StereoSGBM's disparity at the same pixels, same run, same
  search range (an invalid SGBM pixel counts as bad);
- truth_in_hyp: fraction with some hypothesis within 1 px of the truth;
- ece: expected calibration error of the hypothesis weights: hypotheses binned by weight (10 equal
  bins of [0, 1]); in each bin the fraction within 1 px of the truth against the mean weight.

Right-image features (the half-image scheme) are scored against the right-view truth made by
forward-warping the left truth (x_r = x_l - d, the nearer surface wins; holes unknown), and SGBM's
right-view disparity comes from SGBM run on the mirrored pair.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereogrid.stereo.config import StereoConfig
from stereogrid.stereo.correlate import RIGHT, MatchResult, match_pair
from stereogrid.stereo.images import check_pair

# The shared real-data folder: $SG_DATA (as the camera service reads it), else ../shared/data
# beside the repository.
DATA_ROOT = Path(
    os.environ.get("SG_DATA") or Path(__file__).resolve().parents[5].parent / "shared" / "data"
)
MIDDLEBURY = (
    ("tsukuba", "im3.png", "im4.png", "disp3.pgm", 16.0),
    ("venus", "im2.png", "im6.png", "disp2.pgm", 8.0),
    ("teddy", "im2.png", "im6.png", "disp2.png", 4.0),
    ("cones", "im2.png", "im6.png", "disp2.png", 4.0),
)
GT_FORMATS = ("png", "pfm", "kitti")


# ---------------------------------------------------------------- data


@dataclass
class Pair:
    name: str
    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray  # float32 left-view disparity, NaN = unknown


def read_pfm(path: str | Path) -> np.ndarray:
    """A PFM file as float32 (H, W) (or (H, W, 3)), rows top to bottom."""
    path = Path(path)
    with path.open("rb") as f:
        kind = f.readline().strip()
        if kind not in (b"Pf", b"PF"):
            raise ValueError(f"{path} is not a PFM file (header {kind[:8]!r})")
        dims = f.readline().split()
        while not dims:
            dims = f.readline().split()
        width, height = int(dims[0]), int(dims[1])
        scale = float(f.readline().strip())
        dtype = "<f4" if scale < 0 else ">f4"
        channels = 3 if kind == b"PF" else 1
        data = np.frombuffer(f.read(), dtype=dtype)
    expected = width * height * channels
    if data.size < expected:
        raise ValueError(f"{path}: {data.size} floats for {width} x {height} x {channels}")
    shape = (height, width, channels) if channels == 3 else (height, width)
    return np.flipud(data[:expected].reshape(shape)).astype(np.float32)


def load_gt(path: str | Path, fmt: str = "png", scale: float = 1.0) -> np.ndarray:
    """Ground-truth disparity as float32 with NaN unknown.

    png: value / scale, 0 = unknown; pfm: float, inf = unknown; kitti: uint16 / 256, 0 = unknown.
    """
    path = Path(path)
    if fmt not in GT_FORMATS:
        raise ValueError(f"ground-truth format {fmt!r}: expected one of {GT_FORMATS}")
    if not path.exists():
        raise FileNotFoundError(f"ground truth {path} does not exist")
    if fmt == "pfm":
        gt = read_pfm(path)
        if gt.ndim == 3:
            gt = gt[:, :, 0]
        gt = gt.astype(np.float32)
        gt[~np.isfinite(gt)] = np.nan
        return gt
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"ground truth {path} could not be read as an image")
    if raw.ndim == 3:
        raw = raw[:, :, 0]
    if fmt == "kitti":
        if raw.dtype != np.uint16:
            raise ValueError(f"KITTI ground truth {path} is {raw.dtype}; expected uint16")
        gt = raw.astype(np.float32) / 256.0
    else:
        if not scale > 0:
            raise ValueError(f"ground-truth scale {scale} must be positive")
        gt = raw.astype(np.float32) / float(scale)
    gt[raw == 0] = np.nan
    return gt


def read_image(path: str | Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"image {path} does not exist or could not be read")
    return img


def middlebury_pairs(root: Path | None = None) -> list[Pair]:
    root = Path(root or DATA_ROOT) / "middlebury_2001_2003"
    if not root.exists():
        raise FileNotFoundError(
            f"Middlebury data not found at {root} (see ../shared/data/README.md)"
        )
    pairs = []
    for name, left, right, gt, scale in MIDDLEBURY:
        d = root / name
        pairs.append(
            Pair(
                name,
                read_image(d / left),
                read_image(d / right),
                load_gt(d / gt, "png", scale),
            )
        )
    return pairs


def motorcycle_pair() -> Pair:
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    grey = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)  # noqa: E731
    gt = np.asarray(disp, dtype=np.float32).copy()
    gt[~np.isfinite(gt)] = np.nan
    return Pair("motorcycle", grey(left), grey(right), gt)


def right_view_truth(gt_left: np.ndarray) -> np.ndarray:
    """Right-view disparity by forward-warping the left truth; the larger disparity wins."""
    H, W = gt_left.shape
    out = np.full((H, W), -np.inf, np.float32)
    ys, xs = np.nonzero(np.isfinite(gt_left))
    d = gt_left[ys, xs]
    xr = np.round(xs - d).astype(np.int64)
    ok = (xr >= 0) & (xr < W)
    np.maximum.at(out, (ys[ok], xr[ok]), d[ok])
    out[~np.isfinite(out)] = np.nan
    return out


def default_range(gt: np.ndarray) -> tuple[float, float]:
    """The truth's disparity range widened by 10 % (5 % of its span on each side), floored at 0."""
    finite = gt[np.isfinite(gt)]
    if finite.size == 0:
        raise ValueError("ground truth holds no known disparity")
    lo, hi = float(finite.min()), float(finite.max())
    pad = 0.05 * (hi - lo)
    return max(0.0, lo - pad), hi + pad


def common_range(lo: float, hi: float) -> tuple[int, int]:
    """Integer search [lo, hi] both matchers use: SGBM needs a multiple of 16 disparities."""
    lo_i = math.floor(lo)
    n = math.ceil((math.ceil(hi) - lo_i + 1) / 16.0) * 16
    return lo_i, lo_i + n - 1


# ---------------------------------------------------------------- the peer


@dataclass
class SgbmParams:
    """OpenCV StereoSGBM as tuned for this comparison (see README): grey images, 3-way mode,
    block 3, P1 = 8 * 9, P2 = 64 * 9, no uniqueness, speckle or left-right filters, so SGBM
    answers at every pixel of its search. The best of a grid (block 3/5/7/9, P2 factor
    32/64/128, uniqueness 0/5) on dense bad-2 over the five real pairs."""

    block: int = 3
    p1_factor: int = 8
    p2_factor: int = 64
    uniqueness: int = 0
    speckle_window: int = 0
    speckle_range: int = 0
    disp12_max_diff: int = -1
    pre_filter_cap: int = 63
    mode: int = cv2.STEREO_SGBM_MODE_SGBM_3WAY


def sgbm(
    left: np.ndarray, right: np.ndarray, d_range: tuple[int, int], params: SgbmParams | None = None
) -> np.ndarray:
    """Left-view disparity from OpenCV StereoSGBM, float32, NaN where SGBM gives no answer."""
    p = params or SgbmParams()
    lo, hi = d_range
    n = hi - lo + 1
    if n % 16:
        raise ValueError(f"SGBM needs a multiple of 16 disparities, got {n}")
    matcher = cv2.StereoSGBM_create(
        minDisparity=int(lo),
        numDisparities=int(n),
        blockSize=p.block,
        P1=p.p1_factor * p.block * p.block,
        P2=p.p2_factor * p.block * p.block,
        disp12MaxDiff=p.disp12_max_diff,
        preFilterCap=p.pre_filter_cap,
        uniquenessRatio=p.uniqueness,
        speckleWindowSize=p.speckle_window,
        speckleRange=p.speckle_range,
        mode=p.mode,
    )
    raw = matcher.compute(_u8(left), _u8(right))
    disp = raw.astype(np.float32) / 16.0
    disp[raw < lo * 16] = np.nan
    return disp


def sgbm_right(left, right, d_range, params: SgbmParams | None = None) -> np.ndarray:
    """Right-view disparity from SGBM on the mirrored pair."""
    return np.fliplr(sgbm(np.fliplr(right), np.fliplr(left), d_range, params)).copy()


def _u8(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    return np.ascontiguousarray(np.clip(np.nan_to_num(img, nan=0.0), 0, 255).astype(np.uint8))


# ---------------------------------------------------------------- metrics


def reliability(weights: np.ndarray, correct: np.ndarray, bins: int = 10) -> list[dict]:
    """Rows (lo, hi, n, mean weight, fraction correct) over equal bins of [0, 1]."""
    weights = np.asarray(weights, dtype=np.float64)
    correct = np.asarray(correct, dtype=bool)
    idx = np.minimum((weights * bins).astype(np.int64), bins - 1)
    rows = []
    for b in range(bins):
        sel = idx == b
        n = int(sel.sum())
        rows.append(
            {
                "lo": b / bins,
                "hi": (b + 1) / bins,
                "n": n,
                "mean_p": float(weights[sel].mean()) if n else float("nan"),
                "frac_correct": float(correct[sel].mean()) if n else float("nan"),
            }
        )
    return rows


def ece(rows: list[dict]) -> float:
    total = sum(r["n"] for r in rows)
    if total == 0:
        return float("nan")
    return float(sum(r["n"] * abs(r["mean_p"] - r["frac_correct"]) for r in rows if r["n"]) / total)


@dataclass
class Scored:
    """Per-feature and per-hypothesis truth for one pair (inputs of the metrics, summable)."""

    feat_true: np.ndarray  # (F,) true disparity at the feature's own pixel (NaN unknown)
    feat_best: np.ndarray  # (F,) best hypothesis (NaN: none)
    feat_sgbm: np.ndarray  # (F,) SGBM at the feature pixel (NaN: no answer)
    feat_in_hyp: np.ndarray  # (F,) bool: some hypothesis within 1 px
    hyp_weight: np.ndarray  # (N,) over hypotheses of features with known truth
    hyp_correct: np.ndarray  # (N,) bool within 1 px


def score(
    result: MatchResult,
    gt_left: np.ndarray,
    sgbm_left: np.ndarray,
    sgbm_right_view: np.ndarray | None,
) -> Scored:
    gt_right = right_view_truth(gt_left) if (result.feat_source == RIGHT).any() else None
    F = result.n_features
    x = result.feat_px[:, 0]
    y = result.feat_px[:, 1]
    from_right = result.feat_source == RIGHT
    true = np.full(F, np.nan, np.float32)
    peer = np.full(F, np.nan, np.float32)
    left_i = ~from_right
    true[left_i] = gt_left[y[left_i], x[left_i]]
    peer[left_i] = sgbm_left[y[left_i], x[left_i]]
    if from_right.any():
        true[from_right] = gt_right[y[from_right], x[from_right]]
        peer[from_right] = sgbm_right_view[y[from_right], x[from_right]]
    best, _ = result.best()
    fid = result.feature_id.astype(np.int64)
    err = np.abs(result.disparity - true[fid])
    correct = err <= 1.0
    in_hyp = np.zeros(F, bool)
    np.logical_or.at(in_hyp, fid, correct)
    known = np.isfinite(true[fid])
    return Scored(true, best, peer, in_hyp, result.weight[known], correct[known])


def metrics(scored: list[Scored]) -> tuple[dict, list[dict]]:
    true = np.concatenate([s.feat_true for s in scored])
    best = np.concatenate([s.feat_best for s in scored])
    peer = np.concatenate([s.feat_sgbm for s in scored])
    in_hyp = np.concatenate([s.feat_in_hyp for s in scored])
    w = np.concatenate([s.hyp_weight for s in scored])
    c = np.concatenate([s.hyp_correct for s in scored])
    emitted = np.isfinite(best)
    scored_px = emitted & np.isfinite(true)
    n = int(scored_px.sum())
    with np.errstate(invalid="ignore"):
        ours_bad = ~(np.abs(best - true) <= 2.0)
        peer_bad = ~(np.abs(peer - true) <= 2.0)
    rows = reliability(w, c)
    out = {
        "features_scored": n,
        "top1_bad2": float(ours_bad[scored_px].mean()) if n else float("nan"),
        "sgbm_bad2_same_px": float(peer_bad[scored_px].mean()) if n else float("nan"),
        "truth_in_hyp": float(in_hyp[scored_px].mean()) if n else float("nan"),
        "ece": ece(rows),
        "hypotheses_per_feature": float(w.size / max(1, n)),
    }
    return out, rows


def dense_bad2(disp: np.ndarray, gt: np.ndarray) -> float:
    known = np.isfinite(gt)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(disp - gt) <= 2.0)
    return float(bad[known].mean())


def evaluate_pair(
    pair: Pair,
    config: StereoConfig | None = None,
    d_range: tuple[float, float] | None = None,
    sgbm_params: SgbmParams | None = None,
) -> tuple[dict, Scored, list[dict]]:
    """Our stage and SGBM on one pair with ground truth: (figures, scored rows, reliability rows)."""
    config = config or StereoConfig()
    left, right = check_pair(pair.left, pair.right)
    if pair.gt.shape != left.shape:
        raise ValueError(
            f"{pair.name}: ground truth is {pair.gt.shape}, images are {left.shape}; they must match"
        )
    lo, hi = d_range if d_range is not None else default_range(pair.gt)
    rng = common_range(lo, hi)
    cfg = StereoConfig(
        interest=config.interest,
        correlator=config.correlator,
        alignment=config.alignment,
        depth_min_m=config.depth_min_m,
        depth_max_m=config.depth_max_m,
        disparity_range=[float(rng[0]), float(rng[1])],
    )
    t0 = time.perf_counter()
    result = match_pair(left, right, None, cfg, check_images=False)  # check_pair's, above
    ours_s = time.perf_counter() - t0
    peer_l = sgbm(pair.left, pair.right, rng, sgbm_params)
    peer_r = (
        sgbm_right(pair.left, pair.right, rng, sgbm_params)
        if result.stats["features_right"]
        else None
    )
    s = score(result, pair.gt, peer_l, peer_r)
    figures, rows = metrics([s])
    mp = left.size / 1e6
    figures.update(
        {
            "size": [int(left.shape[1]), int(left.shape[0])],
            "disp_range": [rng[0], rng[1]],
            "scheme": cfg.interest.scheme,
            "interest_features": result.n_features,
            "features": result.n_matched,
            "features_per_mp": result.n_matched / mp,
            "features_640x480_equiv": result.n_matched / mp * 0.3072,
            "k": cfg.correlator.max_hypotheses,
            "measure": cfg.correlator.measure,
            "rejected_by_means": result.stats["rejected_fraction"],
            "sgbm_dense_bad2": dense_bad2(peer_l, pair.gt),
            "our_ms": ours_s * 1e3,
        }
    )
    return figures, s, rows
