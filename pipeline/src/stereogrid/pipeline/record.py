"""Rerun logging of an in-process run, under the same entity paths the services use, and the
default blueprint every stereogrid recording is sent with.

    world/rig (odometry pose), world/rig_truth, world/rig/{left,right} (camera + Pinhole),
    world/rig/{left,right}/image, world/rig/{left,right}/features (as the stereo node logs them), world/evidence,
    world/grid/occupied, world/truth/occupied, stats/{camera,stereo,grid,pipeline}/{metric}
Timelines: capture_time (the pair's stamp) and frame.
"""

from __future__ import annotations

import numpy as np

from stereogrid.runtime import recording


def blueprint():
    """3D world with the grid and the rig; the two images with their features; the stats."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(
                rrb.Spatial3DView(
                    name="world: grid, evidence, rig",
                    origin="/world",
                    # the grid node's 2D pictures have views of their own
                    contents=[
                        "+ /world/**",
                        "- /world/grid/slices/**",
                        "- /world/grid/sensor_model",
                    ],
                ),
                rrb.Horizontal(
                    *(
                        rrb.Spatial2DView(name=f"grid slice {a}", origin=f"/world/grid/slices/{a}")
                        for a in "xyz"
                    ),
                    name="grid slices",
                ),
                rrb.Spatial2DView(name="sensor model", origin="/world/grid/sensor_model"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="left image + features", origin="/world/rig/left"),
                rrb.Spatial2DView(name="right image + features", origin="/world/rig/right"),
                rrb.TimeSeriesView(name="stats", origin="/stats"),
                row_shares=[2, 2, 3],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )


def send_blueprint(rec) -> None:
    if rec is not None:
        rec.send_blueprint(blueprint())


def weight_colours(w: np.ndarray) -> np.ndarray:
    """Weight 0 -> dark blue, 1 -> yellow."""
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]])
    t = np.clip(np.asarray(w, np.float64), 0, 1) * (len(stops) - 1)
    i = np.minimum(t.astype(np.int64), len(stops) - 2)
    f = (t - i)[:, None]
    return (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


def log_step(rec, rig, pair, step) -> None:
    """One pair: poses, cameras, images, features, evidence endpoints, per-stage times."""
    if rec is None:
        return
    import rerun as rr

    recording.set_time(rec, pair.stamp_ns, pair.index)
    recording.log_pose(rec, "world/rig", step.T_world_rig)
    if pair.T_world_rig_truth is not None:
        recording.log_pose(rec, "world/rig_truth", pair.T_world_rig_truth)
    result = step.result
    for side, img, T, src in (
        ("left", step.left, rig.T_rig_left, 0),
        ("right", step.right, rig.T_rig_right, 1),
    ):
        recording.log_pose(rec, f"world/rig/{side}", T)
        cam = rig.rectified_camera(side)
        rec.log(
            f"world/rig/{side}",
            rr.Pinhole(
                focal_length=[cam.fx, cam.fy],
                principal_point=[cam.cx, cam.cy],
                width=cam.width,
                height=cam.height,
                image_plane_distance=0.3,
            ),
        )
        grey = np.nan_to_num(img, nan=0.0)  # NaN: no source pixel, shown black
        rec.log(f"world/rig/{side}/image", rr.Image(np.clip(grey, 0, 255).astype(np.uint8)))
        sel = result.feat_source == src
        strong = result.feat_strong[sel]
        colours = np.where(strong[:, None], [[255, 40, 40]], [[255, 220, 0]]).astype(np.uint8)
        rec.log(
            f"world/rig/{side}/features",
            rr.Points2D(
                result.feat_px[sel] + 0.5, colors=colours, radii=np.where(strong, 2.0, 1.0)
            ),
        )
    ev = step.evidence
    if len(ev):
        rec.log(
            "world/evidence",
            rr.Points3D(ev.endpoints, colors=weight_colours(ev.weight), radii=0.008),
        )
    for stage, ms in step.ms.items():
        service = "grid" if stage == "grid" else "stereo"
        recording.log_stat(rec, service, f"{stage}_ms", ms)
    recording.log_stat(rec, "stereo", "features", result.n_features)
    recording.log_stat(rec, "stereo", "matched_features", result.n_matched)
    recording.log_stat(rec, "stereo", "hypotheses", len(ev))
    recording.log_stat(rec, "grid", "rays", step.rays)
    recording.log_stat(rec, "pipeline", "total_ms", step.total_ms)


def log_grid(rec, grid, occ_thresh: float, path: str = "world/grid/occupied", colour=None) -> int:
    """The occupied cells as boxes coloured by evidence (weak blue to strong yellow)."""
    if rec is None:
        return 0
    import rerun as rr

    cells, units = grid.occupied_cells(occ_thresh)
    centres = grid.spec.cell_to_world(cells)
    if colour is None:
        top = max(1.0, float(np.percentile(units, 99))) if len(units) else 1.0
        colours = weight_colours(np.asarray(units, dtype=np.float64) / top)
    else:
        colours = np.tile(np.asarray(colour, np.uint8), (len(cells), 1))
    rec.log(
        path,
        rr.Boxes3D(
            centers=centres,
            half_sizes=np.full((len(cells), 3), grid.spec.cell_size / 2),
            colors=colours,
            fill_mode="solid",
        ),
    )
    return len(cells)


def log_counts(rec, counts: dict) -> None:
    for name in ("occupied", "free", "unknown"):
        recording.log_stat(rec, "grid", f"{name}_cells", counts[name])
