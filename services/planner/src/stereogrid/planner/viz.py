"""Rerun logging for the planner (used by the node and the CLI; the core never imports rerun).

Entity paths (world frame): world/plan/path (the path as a line strip), world/plan/poses (sampled
poses coloured by collision probability), world/plan/swept_volume (cells of the robot's swept
volume coloured by the largest collision probability of the poses covering them),
world/plan/conflict (the first pose at or above the threshold), world/plan/explored (A*'s
expanded states); figures under stats/planner/*.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from stereogrid.planner.check import Checker

MAX_SWEPT_POINTS = 200_000


def colours(prob: np.ndarray, threshold: float) -> np.ndarray:
    """Green (0) through yellow to red (at or above the threshold), uint8 (N, 3)."""
    t = np.clip(np.nan_to_num(np.asarray(prob, dtype=np.float64), nan=1.0) / threshold, 0.0, 1.0)
    r = np.clip(2.0 * t, 0.0, 1.0)
    g = np.clip(2.0 * (1.0 - t), 0.0, 1.0)
    return (np.stack([r, g, np.full_like(t, 0.15)], axis=1) * 255).astype(np.uint8)


def log_path_check(rec, checker: Checker, poses: np.ndarray, probabilities: np.ndarray,
                   threshold: float, first_conflict: int = -1, prefix: str = "world/plan",
                   swept: bool = True) -> int:  # fmt: skip
    """Log a checked path; returns the number of swept-volume cells logged."""
    if rec is None or len(poses) == 0:
        return 0
    z = checker.cmap.ground_z + 0.02
    pts = np.column_stack([poses[:, :2], np.full(len(poses), z)])
    rec.log(f"{prefix}/path", rr.LineStrips3D([pts], colors=[(80, 160, 255)], radii=0.01))
    rec.log(
        f"{prefix}/poses", rr.Points3D(pts, colors=colours(probabilities, threshold), radii=0.015)
    )
    if first_conflict >= 0:
        rec.log(f"{prefix}/conflict", rr.Points3D(pts[first_conflict : first_conflict + 1],
                                                  colors=[(255, 0, 0)], radii=0.05))  # fmt: skip
    else:
        rec.log(f"{prefix}/conflict", rr.Clear(recursive=False))
    if not swept:
        return 0
    cells, _, pmax = checker.swept_volume(poses, probabilities)
    if len(cells) > MAX_SWEPT_POINTS:
        keep = np.random.default_rng(0).choice(len(cells), MAX_SWEPT_POINTS, replace=False)
        cells, pmax = cells[keep], pmax[keep]
    spec = checker.cmap.spec
    centres = spec.cell_to_world(cells)
    rec.log(f"{prefix}/swept_volume", rr.Points3D(centres, colors=colours(pmax, threshold),
                                                  radii=spec.cell_size / 2))  # fmt: skip
    return len(cells)


def log_explored(rec, explored: np.ndarray, z: float, prefix: str = "world/plan") -> None:
    if rec is None:
        return
    e = np.asarray(explored).reshape(-1, 3)
    xy = np.unique(np.round(e[:, :2], 6), axis=0) if len(e) else np.zeros((0, 2))
    pts = np.column_stack([xy, np.full(len(xy), z)])
    rec.log(f"{prefix}/explored", rr.Points3D(pts, colors=[(150, 150, 150)], radii=0.008))


def log_occupied(
    rec, checker: Checker, threshold: float = 0.5, path: str = "world/plan/map_occupied"
) -> None:
    """The map's cells at or above a probability (static), for context."""
    if rec is None:
        return
    m = checker.cmap
    cells = np.argwhere((m.p >= threshold) & ~m.unknown)
    rec.log(path, rr.Points3D(m.spec.cell_to_world(cells), colors=[(200, 200, 200)],
                              radii=m.spec.cell_size / 2), static=True)  # fmt: skip
