"""Rerun figures of the localize stage: the local grid over the map at the estimate, the score surface
of each pyramid level, and the trajectories (odometry, corrected, truth when known)."""

from __future__ import annotations

import numpy as np


def log_map(rec, pyramid, *, max_points: int = 200_000) -> None:
    if rec is None:
        return
    import rerun as rr

    idx = np.argwhere(pyramid.occ_raw > 0.5)
    if len(idx) > max_points:
        idx = idx[np.random.default_rng(0).choice(len(idx), max_points, replace=False)]
    rec.log(
        "world/localize/map",
        rr.Points3D(
            pyramid.spec.cell_to_world(idx), colors=(150, 150, 150), radii=pyramid.cell_size / 2
        ),
        static=True,
    )


def log_estimate(rec, est, pyramid, cloud=None, truth=None, trails=None) -> None:
    """One frame: the local grid's occupied samples placed at the estimate, the poses, the trails."""
    if rec is None:
        return
    import rerun as rr

    if cloud is not None and cloud.n_occupied:
        pts = cloud.transformed(est.pose)[cloud.kinds == 1]
        rec.log(
            "world/localize/local_grid",
            rr.Points3D(pts, colors=(255, 120, 0), radii=pyramid.cell_size / 2),
        )
    for name, T in (("odometry", est.odometry), ("corrected", est.pose), ("truth", truth)):
        if T is not None:
            rec.log(
                f"world/localize/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])
            )
    if trails:
        colours = {"odometry": (220, 60, 60), "corrected": (60, 200, 60), "truth": (60, 60, 220)}
        for name, poses in trails.items():
            if len(poses) >= 2:
                line = np.array([T[:3, 3] for T in poses])
                rec.log(
                    f"world/localize/trajectory/{name}",
                    rr.LineStrips3D([line], colors=colours.get(name)),
                )
    rec.log("stats/localize/score", rr.Scalars(float(est.score)))
    rec.log("stats/localize/converged", rr.Scalars(float(est.converged)))


def log_surfaces(rec, surfaces: dict) -> None:
    """{level: 2D score array} as images (brighter = better agreement), one entity per level."""
    if rec is None:
        return
    import rerun as rr

    for level, s in surfaces.items():
        a = np.asarray(s, dtype=np.float64)
        lo, hi = float(a.min()), float(a.max())
        img = (
            np.zeros(a.shape, np.uint8)
            if hi <= lo
            else ((a - lo) / (hi - lo) * 255).astype(np.uint8)
        )
        rec.log(f"stats/localize/score_surface/level_{level}", rr.Image(img.T[::-1]))
