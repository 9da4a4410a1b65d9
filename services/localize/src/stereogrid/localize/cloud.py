"""A local grid as registration samples: the centres of its occupied and free cells (unknown cells
are skipped), in the local grid's own frame (the rig frame), with weights."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.grid import EVIDENCE_SCALE

OCCUPIED = 1
FREE = 0


@dataclass
class LocalCloud:
    """points (N, 3) float64 in the rig frame, kinds (N,) int8 (1 occupied, 0 free), weights (N,)
    float64 > 0."""

    points: np.ndarray
    kinds: np.ndarray
    weights: np.ndarray

    def __post_init__(self):
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"cloud points must be an (N, 3) array, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("cloud points hold NaN or infinite values")
        k = np.asarray(self.kinds)
        if k.shape != (len(p),) or not np.isin(k, (OCCUPIED, FREE)).all():
            raise ValueError("cloud kinds must be one 0 (free) or 1 (occupied) per point")
        w = np.asarray(self.weights, dtype=np.float64)
        if w.shape != (len(p),) or not np.isfinite(w).all() or (w <= 0).any():
            raise ValueError("cloud weights must be one finite positive number per point")
        self.points = np.ascontiguousarray(p)
        self.kinds = np.ascontiguousarray(k, dtype=np.int8)
        self.weights = np.ascontiguousarray(w)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def n_occupied(self) -> int:
        return int((self.kinds == OCCUPIED).sum())

    @property
    def n_free(self) -> int:
        return int((self.kinds == FREE).sum())

    @property
    def occupied_points(self) -> np.ndarray:
        return self.points[self.kinds == OCCUPIED]

    def subsample(self, max_occupied: int, max_free: int, seed: int = 0) -> LocalCloud:
        """At most max_occupied occupied and max_free free points, drawn evenly at random (fixed
        seed); each kept point carries the weight of those it stands for, so totals stay."""
        rng = np.random.default_rng(seed)
        keep = []
        scale = np.ones(len(self))
        for kind, cap in ((OCCUPIED, max_occupied), (FREE, max_free)):
            idx = np.flatnonzero(self.kinds == kind)
            if cap < 0:
                raise ValueError("subsample caps must be >= 0")
            if len(idx) > cap:
                chosen = np.sort(rng.choice(idx, size=cap, replace=False))
                if cap:
                    scale[chosen] = len(idx) / cap
                idx = chosen
            keep.append(idx)
        idx = np.concatenate(keep)
        return LocalCloud(self.points[idx], self.kinds[idx], self.weights[idx] * scale[idx])

    def without_floor(self, T_world_rig: np.ndarray, floor_z_m: float, band_m: float) -> LocalCloud:
        """The cloud less its occupied samples that T_world_rig places within band_m of the
        world plane z = floor_z_m (free samples stay)."""
        z = self.transformed(T_world_rig)[:, 2]
        keep = (self.kinds != OCCUPIED) | (np.abs(z - floor_z_m) > band_m)
        return LocalCloud(self.points[keep], self.kinds[keep], self.weights[keep])

    def transformed(self, T: np.ndarray) -> np.ndarray:
        return self.points @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]


def cloud_from_grid(
    spec: GridSpec,
    evidence,
    *,
    occ_thresh: float = 0.7,
    free_thresh: float = 0.3,
    free_weight: float = 0.3,
    free_stride: int = 2,
    scale: float = EVIDENCE_SCALE,
) -> LocalCloud:
    """The samples of a local grid (spec in the rig frame): every cell at or above occ_thresh
    (weight 1), and cells at or below free_thresh on a lattice of free_stride (weight free_weight *
    free_stride^3, standing for the free cells between)."""
    ev = np.asarray(evidence)
    if ev.shape != spec.dims:
        raise ValueError(f"local evidence has shape {ev.shape}, the spec says {spec.dims}")
    if not (0 < free_thresh < 0.5 < occ_thresh < 1):
        raise ValueError(
            f"need 0 < free_thresh < 0.5 < occ_thresh < 1, got {free_thresh}, {occ_thresh}"
        )
    if not (free_weight >= 0 and math.isfinite(free_weight)):
        raise ValueError(f"free_weight must be >= 0, got {free_weight!r}")
    if int(free_stride) < 1:
        raise ValueError(f"free_stride must be >= 1, got {free_stride!r}")
    occ_u = math.log(occ_thresh / (1 - occ_thresh)) * scale
    free_u = math.log(free_thresh / (1 - free_thresh)) * scale
    occ_idx = np.argwhere(ev >= occ_u)
    s = int(free_stride)
    sub = ev[::s, ::s, ::s]
    free_idx = np.argwhere(sub <= free_u) * s if free_weight > 0 else np.zeros((0, 3), np.int64)
    pts = spec.cell_to_world(np.concatenate([occ_idx, free_idx]).reshape(-1, 3))
    kinds = np.concatenate(
        [np.full(len(occ_idx), OCCUPIED, np.int8), np.full(len(free_idx), FREE, np.int8)]
    )
    weights = np.concatenate(
        [np.ones(len(occ_idx)), np.full(len(free_idx), max(free_weight, 1e-9) * s**3)]
    )
    return LocalCloud(pts, kinds, weights)
