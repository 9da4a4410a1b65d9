"""A small synthetic room for registration tests: evidence grids with exact geometry, and local
clouds cut from them (optionally through real stereo-like rays thrown by the grid service)."""

from __future__ import annotations

import numpy as np

from stereogrid.geometry import invert
from stereogrid.grid import GridSpec
from stereogrid.localize import LocalCloud

SPEC = GridSpec((0.0, 0.0, 0.0), 0.05, (96, 96, 24))  # 4.8 x 4.8 x 1.2 m


def room_occupancy(spec: GridSpec = SPEC, seed: int = 0) -> np.ndarray:
    """bool occupancy: floor, four walls, and asymmetric boxes and posts (no symmetry to confuse)."""
    nx, ny, nz = spec.dims
    occ = np.zeros(spec.dims, bool)
    occ[:, :, 0] = True
    occ[0, :, :] = occ[-1, :, :] = True
    occ[:, 0, :] = occ[:, -1, :] = True
    rng = np.random.default_rng(seed)
    for _ in range(14):
        x0, y0 = rng.integers(4, nx - 14), rng.integers(4, ny - 14)
        sx, sy, sz = rng.integers(2, 10), rng.integers(2, 10), rng.integers(3, nz - 2)
        occ[x0 : x0 + sx, y0 : y0 + sy, 1 : 1 + sz] = True
    return occ


def room_evidence(occ: np.ndarray, occupied_units: int = 900, free_units: int = -500) -> np.ndarray:
    ev = np.where(occ, occupied_units, free_units).astype(np.int16)
    return ev


def local_cloud_from_truth(
    occ: np.ndarray,
    T_world_rig: np.ndarray,
    spec: GridSpec = SPEC,
    *,
    radius: float = 2.2,
    noise: float = 0.0,
    free_every: int = 6,
    seed: int = 1,
) -> LocalCloud:
    """The occupied cells within radius of the rig (and a lattice of the free ones), expressed in
    the rig frame, jittered by noise metres."""
    rng = np.random.default_rng(seed)
    centre = T_world_rig[:3, 3]
    occ_c = spec.cell_to_world(np.argwhere(occ))
    occ_c = occ_c[np.linalg.norm(occ_c[:, :2] - centre[:2], axis=1) < radius]
    free_idx = np.argwhere(~occ)
    free_idx = free_idx[(free_idx.sum(axis=1) % free_every) == 0]
    free_c = spec.cell_to_world(free_idx)
    free_c = free_c[np.linalg.norm(free_c[:, :2] - centre[:2], axis=1) < radius]
    pts = np.concatenate([occ_c, free_c])
    pts = pts + rng.normal(0, noise, pts.shape) if noise else pts
    Tinv = invert(T_world_rig)
    local = pts @ Tinv[:3, :3].T + Tinv[:3, 3]
    kinds = np.concatenate([np.ones(len(occ_c), np.int8), np.zeros(len(free_c), np.int8)])
    weights = np.concatenate([np.ones(len(occ_c)), np.full(len(free_c), 0.3)])
    return LocalCloud(local, kinds, weights)
