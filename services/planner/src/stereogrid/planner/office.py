"""The planner's test world: occupancy-probability maps of the synthetic office and the scenarios
around its tall table (a 0.8 x 0.7 m table whose top is 1.01-1.05 m above the floor, legs at the
corners; a low robot fits between the legs and under the top, a tall one does not).

Two maps: `truth_map` from the office's exact ground truth (occupied cells high, free cells low,
unseen cells unknown = log-odds 0, so they take the planner's prior), and `ray_map`, built by the
grid core's ray insertion (`EvidenceGrid.insert_points`) from depth rendered at the sim's own rig
poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.grid import EVIDENCE_SCALE, EvidenceGrid

OFFICE_SPEC = GridSpec((0.0, 0.0, 0.0), 0.025, (240, 240, 80))  # 6 x 6 x 2 m
TABLE_XY = (3.2, 4.5, 4.0, 5.2)  # x0, y0, x1, y1 of the tall table
TABLE_UNDERSIDE_M = 1.01
# West of the table to east of it: straight under the table, or around it.
TABLE_START = (2.75, 4.85, 0.0)
TABLE_GOAL = (4.45, 4.85, 0.0)


@dataclass
class OfficeMap:
    probability: np.ndarray  # float32 (nx, ny, nz)
    unknown: np.ndarray  # bool
    spec: GridSpec
    source: str


def truth_map(
    spec: GridSpec = OFFICE_SPEC,
    *,
    p_occupied: float = 0.999,
    p_free: float = 1e-6,
    seed: int = 0,
) -> OfficeMap:
    from stereogrid.camera import open_source

    src = open_source("sim:office", seed=seed)
    occ, free, _ = src.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    p = np.full(spec.dims, 0.5, dtype=np.float32)
    p[free] = p_free
    p[occ] = p_occupied
    return OfficeMap(p, ~(occ | free), spec, "truth")


def ray_map(
    spec: GridSpec = OFFICE_SPEC,
    *,
    seed: int = 0,
    scale: float = 0.25,
    hit_log_odds: float = 2.0,
    miss_log_odds: float = -2.0,
    clamp_nats: tuple[float, float] = (-14.0, 7.0),
    max_range: float = 8.0,
) -> tuple[OfficeMap, EvidenceGrid]:
    """Thin rays from both cameras of every sim pose to the rendered depth (true geometry, so the
    map's errors are those of ray insertion, not of stereo)."""
    from stereogrid.camera import open_source

    src = open_source("sim:office", seed=seed)
    grid = EvidenceGrid(
        spec,
        clamp=(int(clamp_nats[0] * EVIDENCE_SCALE), int(clamp_nats[1] * EVIDENCE_SCALE)),
        hit_log_odds=hit_log_odds,
        miss_log_odds=miss_log_odds,
    )
    rig = src.rig
    for T_world_rig in src.poses_truth:
        for which, T_rig_cam in (("left", rig.T_rig_left), ("right", rig.T_rig_right)):
            T = np.asarray(T_world_rig) @ T_rig_cam
            cam = rig.rectified_camera(which).scaled(scale)
            z, _, _ = src.scene.render(T, cam, shade=False)
            rays, ok = cam.pixel_rays()
            good = ok & np.isfinite(z) & (z > 0)
            pc = rays[good] * (z[good] / rays[good][:, 2])[:, None]
            pw = pc @ T[:3, :3].T + T[:3, 3]
            grid.insert_points(T[:3, 3], pw, max_range=max_range)
    lo = grid.data.astype(np.float64) / EVIDENCE_SCALE
    p = (1.0 / (1.0 + np.exp(-lo))).astype(np.float32)
    return OfficeMap(p, grid.data == 0, spec, "rays"), grid


def under_table(poses: np.ndarray) -> bool:
    """Whether some pose of a plan has the robot's origin within the table's plan view."""
    p = np.asarray(poses).reshape(-1, 3)
    x0, y0, x1, y1 = TABLE_XY
    return bool(((p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)).any())


def random_free_poses(checker, n: int, rng: np.random.Generator, threshold: float,
                      margin: float = 0.3) -> np.ndarray:  # fmt: skip
    """n poses (x, y, yaw) where the checker's robot is below the threshold."""
    spec = checker.cmap.spec
    lo = spec.min_corner[:2] + margin
    hi = spec.max_corner[:2] - margin
    out = []
    while len(out) < n:
        cand = np.column_stack(
            [
                rng.uniform(lo[0], hi[0], 256),
                rng.uniform(lo[1], hi[1], 256),
                rng.uniform(-math.pi, math.pi, 256),
            ]
        )
        r = checker.check_poses(cand, threshold)
        out.extend(cand[~r.conflict])
    return np.asarray(out[:n])
