"""Measures of the synthetic world against its own ground truth (used by `stereogrid eval sim`
and `stereogrid bench sim`): OpenCV SGBM against the exact disparity, on textured pixels."""

from __future__ import annotations

import time

import cv2
import numpy as np

from stereogrid.camera.rig import StereoPair


def textured_mask(image: np.ndarray, threshold: float = 12.0, window: int = 7) -> np.ndarray:
    """Pixels whose horizontal-gradient energy (rms Sobel x over a window) exceeds threshold
    grey levels: the pixels where a correlator can register."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"textured_mask needs a grey image, got shape {img.shape}")
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    energy = cv2.boxFilter(gx * gx, -1, (window, window))
    return np.sqrt(energy) > threshold


def sgbm_disparity(
    left: np.ndarray, right: np.ndarray, num_disparities: int = 64, block: int = 5
) -> np.ndarray:
    """OpenCV StereoSGBM disparity (float32 px, NaN where SGBM gives none)."""
    nd = max(16, int(np.ceil(num_disparities / 16.0)) * 16)
    # SGBM needs the image wider than the search plus half a window
    nd = min(nd, max(16, (left.shape[1] - block) // 2 // 16 * 16))
    if left.shape[1] - nd <= block // 2:
        raise ValueError(f"image width {left.shape[1]} is too small for SGBM")
    m = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=nd,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        uniquenessRatio=5,
        speckleWindowSize=0,
        mode=cv2.STEREO_SGBM_MODE_HH,
    )
    d = m.compute(left, right).astype(np.float32) / 16.0
    d[d < 0] = np.nan
    return d


def sgbm_errors(pair: StereoPair, num_disparities: int = 64) -> dict:
    """SGBM against the pair's ground-truth disparity: absolute errors on textured pixels."""
    if pair.gt is None or pair.gt.disparity_left is None:
        raise ValueError(f"frame {pair.index} has no ground-truth disparity")
    d = sgbm_disparity(pair.left, pair.right, num_disparities)
    gt = pair.gt.disparity_left
    tex = textured_mask(pair.left)
    # leave out the left band where the right image has no partner, and GT beyond the search
    cols = np.arange(pair.left.shape[1])[None, :]
    ok_gt = np.isfinite(gt) & (gt < num_disparities - 1) & (cols >= num_disparities)
    sel = tex & ok_gt & np.isfinite(d)
    err = np.abs(d - gt)[sel]
    return {
        "errors": err,
        "textured": int(tex.sum()),
        "pixels": int(tex.size),
        "scored": int(sel.sum()),
        "gt_textured": int((tex & ok_gt).sum()),
    }


def evaluate_sgbm(source, frames=None) -> dict:
    """Median absolute SGBM error on textured pixels over frames of a sim source, and the
    fraction of pixels that are textured."""
    idx = list(range(len(source))) if frames is None else list(frames)
    errs, tex, pix, scored, gt_tex = [], 0, 0, 0, 0
    t0 = time.perf_counter()
    for i in idx:
        r = sgbm_errors(source[i])
        errs.append(r["errors"])
        tex += r["textured"]
        pix += r["pixels"]
        scored += r["scored"]
        gt_tex += r["gt_textured"]
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {
        "sgbm_median_abs_err_px": float(np.median(e)) if e.size else float("nan"),
        "sgbm_mean_abs_err_px": float(e.mean()) if e.size else float("nan"),
        "sgbm_bad_1px_fraction": float((e > 1.0).mean()) if e.size else float("nan"),
        "sgbm_coverage_of_textured": scored / max(gt_tex, 1),
        "textured_fraction": tex / max(pix, 1),
        "frames": len(idx),
        "eval_s": time.perf_counter() - t0,
    }
