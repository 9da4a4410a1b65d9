"""Map quality: our maps against ground truth, beside the pipeline a typical user would assemble
(OpenCV SGBM disparities -> point clouds -> OctoMap insertPointCloud), on the same frames, poses
and cells.

Occupied cells are scored inside the visibility mask with a one-cell tolerance:
precision = predicted occupied cells within one cell (26-neighbourhood) of a true occupied cell,
recall = true occupied cells within one cell of a predicted one, F1 their harmonic mean.
free_acc = the fraction of the cells a map calls empty (inside the mask) that are truly empty;
free_coverage = the fraction of truly empty cells the map calls empty.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from stereogrid.camera import StereoPair
from stereogrid.geometry import GridSpec, StereoRig

# ---------------------------------------------------------------- scoring


def dilate1(mask: np.ndarray) -> np.ndarray:
    """A boolean 3D mask grown by one cell in all 26 directions (separable max filter)."""
    out = np.asarray(mask, dtype=bool).copy()
    for axis in range(3):
        grown = out.copy()
        src = [slice(None)] * 3
        dst = [slice(None)] * 3
        src[axis], dst[axis] = slice(1, None), slice(None, -1)
        grown[tuple(dst)] |= out[tuple(src)]
        src[axis], dst[axis] = slice(None, -1), slice(1, None)
        grown[tuple(dst)] |= out[tuple(src)]
        out = grown
    return out


def score_map(
    occupied: np.ndarray,
    empty: np.ndarray,
    truth_occupied: np.ndarray,
    truth_free: np.ndarray,
    visible: np.ndarray,
) -> dict:
    """precision, recall, f1, free_acc, free_coverage and the counts behind them."""
    for name, a in (
        ("occupied", occupied),
        ("empty", empty),
        ("truth_occupied", truth_occupied),
        ("truth_free", truth_free),
    ):
        if a.shape != visible.shape:
            raise ValueError(f"{name} has shape {a.shape}, the visibility mask {visible.shape}")
    pred = occupied & visible
    truth = truth_occupied & visible
    tp_pred = int((pred & dilate1(truth_occupied)).sum())
    tp_truth = int((truth & dilate1(pred)).sum())
    n_pred, n_truth = int(pred.sum()), int(truth.sum())
    precision = tp_pred / n_pred if n_pred else 0.0
    recall = tp_truth / n_truth if n_truth else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    called = empty & visible
    n_called = int(called.sum())
    right = int((called & truth_free).sum())
    n_free = int((truth_free & visible).sum())
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "free_acc": right / n_called if n_called else 0.0,
        "free_coverage": right / n_free if n_free else 0.0,
        "occupied_cells": n_pred,
        "truth_occupied_cells": n_truth,
        "empty_cells": n_called,
        "truth_free_cells": n_free,
    }


# ---------------------------------------------------------------- the SGBM + OctoMap baseline


@dataclass
class SgbmSettings:
    """OpenCV's StereoSGBM as its samples set it up: 5 x 5 blocks, P1/P2 = 8/32 block areas,
    uniqueness 10, speckle filter 100 px / 2, 3-way; the disparity search from the depth range."""

    block: int = 5
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1


def sgbm_matcher(d_range: tuple[int, int], settings: SgbmSettings | None = None):
    s = settings or SgbmSettings()
    lo, hi = int(d_range[0]), int(d_range[1])
    n = max(16, math.ceil((hi - lo + 1) / 16.0) * 16)
    return cv2.StereoSGBM_create(
        minDisparity=lo,
        numDisparities=n,
        blockSize=s.block,
        P1=8 * s.block * s.block,
        P2=32 * s.block * s.block,
        disp12MaxDiff=s.disp12_max_diff,
        uniquenessRatio=s.uniqueness,
        speckleWindowSize=s.speckle_window,
        speckleRange=s.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def sgbm_points(
    matcher, left: np.ndarray, right: np.ndarray, rig: StereoRig, T_world_rig: np.ndarray,
    max_range_m: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(world points (N, 3), left camera centre (3,)) of an SGBM disparity map, depth <= max range."""
    d = matcher.compute(np.asarray(left, np.uint8), np.asarray(right, np.uint8))
    d = d.astype(np.float32) / 16.0
    v, u = np.nonzero(d > 0)
    disp = d[v, u].astype(np.float64)
    fb = rig.fx * rig.baseline_m
    z = fb / disp
    keep = z <= max_range_m
    u, v, z = u[keep], v[keep], z[keep]
    p = np.stack([(u - rig.cx) * z / rig.fx, (v - rig.cy) * z / rig.fy, z], axis=1)
    T = np.asarray(T_world_rig, dtype=np.float64) @ rig.T_rig_left
    return p @ T[:3, :3].T + T[:3, 3], T[:3, 3].copy()


class OctomapBaseline:
    """An OctoMap OcTree at the grid's cell size, fed with insertPointCloud from the left camera.

    The tree works in grid-relative coordinates (world minus the grid origin), so its voxels are
    exactly the grid's cells."""

    def __init__(self, spec: GridSpec, max_range_m: float):
        try:
            import pyoctomap
        except ImportError as exc:  # the root `bench` dependency group installs it
            raise RuntimeError(
                "the SGBM + OctoMap baseline needs pyoctomap (uv sync --group bench)"
            ) from exc
        self.spec = spec
        self.max_range_m = float(max_range_m)
        self.tree = pyoctomap.OcTree(spec.cell_size)
        self._origin = np.asarray(spec.origin, dtype=np.float64)

    def insert(self, points: np.ndarray, sensor_origin: np.ndarray) -> None:
        if len(points) == 0:
            return
        self.tree.insertPointCloud(
            np.ascontiguousarray(points - self._origin, dtype=np.float64),
            np.ascontiguousarray(np.asarray(sensor_origin) - self._origin, dtype=np.float64),
            self.max_range_m,
        )

    def log_odds(self) -> np.ndarray:
        """The tree rasterised onto the grid: float32 log-odds per cell, 0 where it knows nothing."""
        dims = np.array(self.spec.dims)
        out = np.zeros(self.spec.dims, dtype=np.float32)
        cell = self.spec.cell_size
        for leaf in self.tree.begin_leafs():
            c = np.asarray(leaf.getCoordinate(), dtype=np.float64)
            size = float(leaf.getSize())
            lo = np.rint((c - size / 2) / cell).astype(np.int64)
            k = max(1, round(size / cell))
            a = np.maximum(lo, 0)
            b = np.minimum(lo + k, dims)
            if (b > a).all():
                out[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = leaf.current_node.getLogOdds()
        return out

    def classes(self) -> np.ndarray:
        """int8 per cell as OctoMap decides (isNodeOccupied: log-odds above its 0.5 threshold)."""
        lo = self.log_odds()
        thr = float(self.tree.getOccupancyThresLog())
        out = np.zeros(lo.shape, dtype=np.int8)
        known = lo != 0
        out[known & (lo > thr)] = 1
        out[known & (lo <= thr)] = -1
        return out


def baseline_map(
    pairs: list[StereoPair],
    rig: StereoRig,
    spec: GridSpec,
    poses: list[np.ndarray],
    d_range: tuple[int, int],
    max_range_m: float,
) -> tuple[OctomapBaseline, dict]:
    """SGBM + OctoMap over the pairs; returns the tree and ms per pair of each step."""
    matcher = sgbm_matcher(d_range)
    base = OctomapBaseline(spec, max_range_m)
    sgbm_ms, octo_ms = [], []
    for pair, T in zip(pairs, poses, strict=True):
        t0 = time.perf_counter()
        pts, origin = sgbm_points(matcher, pair.left, pair.right, rig, T, max_range_m)
        t1 = time.perf_counter()
        base.insert(pts, origin)
        t2 = time.perf_counter()
        sgbm_ms.append((t1 - t0) * 1e3)
        octo_ms.append((t2 - t1) * 1e3)
    return base, {
        "sgbm_ms": float(np.median(sgbm_ms)) if sgbm_ms else 0.0,
        "octomap_ms": float(np.median(octo_ms)) if octo_ms else 0.0,
    }


# ---------------------------------------------------------------- held-out frames (real data)


def heldout_scores(points: np.ndarray, classes: np.ndarray, spec: GridSpec) -> dict:
    """For world points from frames the map never saw: the fraction inside the grid that fall in
    or next to an occupied cell (hit) and the fraction that land in a cell called empty
    (contradict)."""
    cells = spec.world_to_cell(points)
    inside = spec.contains_cell(cells)
    c = cells[inside]
    n = len(c)
    if n == 0:
        return {"hit": 0.0, "contradict": 0.0, "points": 0}
    near_occ = dilate1(classes == 1)
    hit = near_occ[c[:, 0], c[:, 1], c[:, 2]]
    contradict = classes[c[:, 0], c[:, 1], c[:, 2]] == -1
    return {"hit": float(hit.mean()), "contradict": float(contradict.mean()), "points": int(n)}
