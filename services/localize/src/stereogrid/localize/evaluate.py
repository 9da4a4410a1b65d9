"""The localize evaluation and benchmark (what `stereogrid eval localize` and `bench localize` run).

Every local grid and map here is built from real stereo: the stereo service's matcher and
triangulation on the camera service's images, thrown into grids by the grid service's sensor model
(no ground-truth depth, no scene ground truth). Poses: maps are built with the true poses (a taught
pass); local grids with odometry.

office  map: the 20 report poses of sim:office seed 0 (true poses), thin rays. Route: the same 20 vertices of
        sim:office seed 1 (or --route-seed: other textures, noise, shelf contents and hand-placement
        errors) driven as a serpentine;
        odometry = the true increments with 2 % of distance too long and 0.5 deg/m of yaw drift.
        Continuous localization with the ContinuousConfig defaults (one-frame local grids, the filter).
pairs   single-frame local grids of the route frames vs the office map from guesses off by up to
        +-0.5 m (x and y) and +-20 deg (yaw); our search + refinement beside small_gicp GICP on the
        occupied cell centres of the same local grid and map from the same guesses.
kitti   map from the even frames with their poses; each odd frame localized from its own
        single-frame local grid, from its true pose moved by up to +-1 m (x, y) and +-10 deg (yaw).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from stereogrid.geometry import GridSpec, invert, rot_z
from stereogrid.grid import EvidenceGrid, SensorModel
from stereogrid.localize import viz
from stereogrid.localize.cloud import cloud_from_grid
from stereogrid.localize.continuous import ContinuousConfig, ContinuousLocalizer
from stereogrid.localize.local import FrameEvidence, LocalGridConfig, local_grid
from stereogrid.localize.poses import errors, perturb
from stereogrid.localize.pyramid import FieldConfig, MapPyramid
from stereogrid.localize.search import (
    RefineConfig,
    SearchConfig,
    refine_6dof,
    score_surfaces,
    search_3dof,
)

OFFICE_SPEC = GridSpec((0.0, 0.0, 0.0), 6.0 / 256, (256, 256, 64))
SERPENTINE = [0, 1, 2, 3, 4, 9, 8, 7, 6, 5, 10, 11, 12, 13, 14, 19, 18, 17, 16, 15]


@dataclass
class StereoFrameSet:
    """Frames' evidence triangulated with their true poses, plus the rig's sensor model."""

    frames: list  # FrameEvidence in the true world
    truth: list  # T_world_rig_truth
    model: SensorModel
    name: str


# The grid sensor model's range uncertainty: +-1 px (its default) smears a single frame's positive
# evidence over tens of centimetres at a few metres, and a one-frame local grid and a many-frame map
# then disagree by about a cell along the view; the sub-pixel correlator is better than that.
DISPARITY_SIGMA_PX = 0.25


def _measured_stereo(cfg):
    """The stereo correlator localize's figures were measured with (7 x 7 windows shifted by up to
    3, a 1 px left-right check, the selection at 1.5 / 15): the stereo service's defaults before
    its 9 x 9 window."""
    c = cfg.correlator
    c.window, c.window_shift, c.cross_check_px = 7, 3, 1.0
    c.uniqueness_ratio, c.max_best_measure = 1.5, 15.0
    return cfg


def stereo_frames(
    spec: str, *, seed: int = 0, indices=None, depth_max_m: float = 8.0, log=None, **options
):
    """Run the stereo core on a source's frames; evidence placed with the true poses. options go
    to the source (e.g. a sim's carpet)."""
    from stereogrid.camera import open_source
    from stereogrid.stereo import StereoConfig, match_pair, triangulate

    src = open_source(spec, seed=seed, **options)
    geom = src.rig
    cfg = _measured_stereo(StereoConfig(depth_max_m=depth_max_m))
    model = SensorModel(
        focal_px=src.rig.fx,
        baseline_m=src.rig.baseline_m,
        max_range_m=depth_max_m * 1.5,
        disparity_sigma_px=DISPARITY_SIGMA_PX,
    )
    frames, truth = [], []
    for i in range(len(src)) if indices is None else indices:
        p = src[i]
        T = p.T_world_rig_truth if p.T_world_rig_truth is not None else p.T_world_rig
        if T is None:
            raise ValueError(f"{spec} frame {i} has no pose")
        ev = triangulate(match_pair(p.left, p.right, geom, cfg), geom, T)
        frames.append(FrameEvidence.from_evidence3d(ev, T, p.stamp_ns, i))
        truth.append(np.asarray(T, dtype=np.float64))
        if log:
            log(f"{spec} frame {i}: {len(ev)} hypotheses")
    return StereoFrameSet(frames, truth, model, spec)


# The office map: thin rays and a field that saturates only at 6 nats, so that a surface seen by many
# frames keeps a peak where most rays agree instead of a flat plateau the width of the range smear
# (measured: max continuous error 4.0 -> 2.8 cm). KITTI keeps the grid's fat rays and occ_hi 2.
OFFICE_MAP_RAYS = "thin"
OFFICE_FIELDS = FieldConfig(occ_hi=6.0)


def build_map(frames, spec: GridSpec, model: SensorModel, rays: str = "fat") -> EvidenceGrid:
    grid = EvidenceGrid(spec)
    for f in frames:
        if len(f):
            grid.insert_stereo(
                f.left_origin, f.right_origin, f.endpoints, np.clip(f.weights, 0, 1),
                f.disparities, model, rays=rays,
            )  # fmt: skip
    return grid


def drifting_odometry(truth, scale_error=0.02, yaw_deg_per_m=0.5):
    """Odometry from true poses: each increment's translation too long by scale_error and its
    heading turned by yaw_deg_per_m per metre travelled."""
    odo = [truth[0].copy()]
    for a, b in itertools.pairwise(truth):
        d = invert(a) @ b
        dist = float(np.linalg.norm(d[:3, 3]))
        d = d.copy()
        d[:3, 3] *= 1.0 + scale_error
        d[:3, :3] = rot_z(math.radians(yaw_deg_per_m * dist)) @ d[:3, :3]
        odo.append(odo[-1] @ d)
    return odo


def relocate(frame: FrameEvidence, T_from: np.ndarray, T_to: np.ndarray) -> FrameEvidence:
    """Evidence triangulated at T_from as it would have been at T_to (same rig-frame geometry)."""
    return frame.moved(T_to @ invert(T_from))


def single_cloud(frame: FrameEvidence, T: np.ndarray, model, cell, lcfg: LocalGridConfig):
    grid = local_grid([frame], T, model, lcfg.spec(cell), rays=lcfg.rays)
    cloud = cloud_from_grid(
        grid.spec, grid.data, occ_thresh=lcfg.thresholds.occupied, free_thresh=lcfg.thresholds.free,
        free_weight=lcfg.free_weight, free_stride=lcfg.free_stride,
    )  # fmt: skip
    return grid, cloud


def gicp(target_pts, source_pts, init, cell, *, max_corr=(1.0, 0.1), target=None):
    """small_gicp GICP of source onto target from init, coarse to fine over the correspondence
    distances max_corr; returns (T, ms) (target preprocessing excluded when `target` (points,
    tree) is given)."""
    import small_gicp

    if target is None:
        target = small_gicp.preprocess_points(target_pts, downsampling_resolution=cell)
    t = time.perf_counter()
    src, _ = small_gicp.preprocess_points(source_pts, downsampling_resolution=cell)
    T = np.asarray(init, dtype=np.float64)
    for d in max_corr:
        r = small_gicp.align(
            target[0], src, target[1], init_T_target_source=T, registration_type="GICP",
            max_correspondence_distance=d, max_iterations=50,
        )  # fmt: skip
        T = np.asarray(r.T_target_source)
    return T, (time.perf_counter() - t) * 1e3


def office_eval(
    *,
    trials: int = 40,
    seed: int = 0,
    route_seed: int = 1,
    log=None,
    rec=None,
    carpet: str = "weak",
    floor_z_m: float | None = None,
) -> dict:
    """The office figures; with a rerun recording `rec`, the continuous run is logged (map, local
    grid at the estimate, trajectories with the truth, score surfaces per level every 5 frames).
    The map is always sim:office seed 0; the route (and the pairs' local grids) is sim:office
    `route_seed` (not 0: other textures, noise, shelf contents and hand-placement errors); `seed`
    draws the pairs' frames and initial errors. carpet: the office's floor (the sim's option);
    floor_z_m: the registrations' floor filter (SearchConfig.floor_z_m; None: off)."""
    if route_seed == 0:
        raise ValueError("route_seed must differ from the map's seed (0)")
    taught = stereo_frames("sim:office", seed=0, log=log, carpet=carpet)
    grid = build_map(taught.frames, OFFICE_SPEC, taught.model, OFFICE_MAP_RAYS)
    pyr = MapPyramid.from_grid(grid, map_id="office_taught", config=OFFICE_FIELDS)
    route = stereo_frames("sim:office", seed=route_seed, indices=SERPENTINE, log=log, carpet=carpet)
    truth = route.truth
    odo = drifting_odometry(truth)
    # continuous localization
    ccfg = ContinuousConfig()
    ccfg = replace(
        ccfg,
        search=replace(ccfg.search, floor_z_m=floor_z_m),
        refine=replace(ccfg.refine, floor_z_m=floor_z_m),
    )
    loc = ContinuousLocalizer(pyr, route.model, ccfg, initial=truth[0])
    err_cm, err_deg, odo_cm, odo_deg, ms = [], [], [], [], []
    trails = {"odometry": [], "corrected": [], "truth": []}
    if rec is not None:
        viz.log_map(rec, pyr)
    for f, T_true, T_odo in zip(route.frames, truth, odo, strict=True):
        est = loc.step(relocate(f, T_true, T_odo))
        if rec is not None:
            from stereogrid.runtime import recording

            recording.set_time(rec, f.stamp_ns, f.frame_index)
            for name, T in (("odometry", T_odo), ("corrected", est.pose), ("truth", T_true)):
                trails[name].append(T)
            g = loc.builder.last_grid
            cloud = cloud_from_grid(g.spec, g.data, free_weight=0.0)
            viz.log_estimate(rec, est, pyr, cloud, truth=T_true, trails=trails)
            if len(trails["truth"]) % 5 == 1 and cloud.n_occupied:
                viz.log_surfaces(rec, score_surfaces(pyr, cloud, est.pose, window_m=0.5))
        e = errors(est.pose, T_true)
        err_cm.append(e[0] * 100)
        err_deg.append(e[1])
        eo = errors(T_odo, T_true)
        odo_cm.append(eo[0] * 100)
        odo_deg.append(eo[1])
        ms.append(est.ms)
        if log:
            log(f"office frame {f.frame_index}: err {e[0] * 100:.2f} cm {e[1]:.3f} deg, odometry "
                f"{odo_cm[-1]:.1f} cm, converged {est.converged}, {est.ms:.0f} ms")  # fmt: skip
    # the grid service accumulating the route with corrected poses instead of odometry: the
    # share of the accumulated grid's occupied cells that the taught map also holds occupied
    agreement = {}
    for name, placed in (("odom", odo), ("corrected", [e.pose for e in loc.history])):
        acc = build_map(
            [relocate(f, T, P) for f, T, P in zip(route.frames, truth, placed, strict=True)],
            OFFICE_SPEC, route.model, OFFICE_MAP_RAYS,
        )  # fmt: skip
        cells, _ = acc.occupied_cells(0.7)
        hit = grid.data[cells[:, 0], cells[:, 1], cells[:, 2]] >= grid.probability_to_units(0.7)
        agreement[name] = float(hit.mean()) if len(cells) else 0.0
    # grid-to-grid pairs vs GICP
    rng = np.random.default_rng(seed)
    lcfg = LocalGridConfig(frames=1)
    occ_cells, _ = grid.occupied_cells(0.7)
    target_pts = OFFICE_SPEC.cell_to_world(occ_cells)
    import small_gicp

    target = small_gicp.preprocess_points(target_pts, downsampling_resolution=OFFICE_SPEC.cell_size)
    ok = ok_g = 0
    cell = OFFICE_SPEC.cell_size
    clouds = {}
    for _ in range(trials):
        k = int(rng.integers(len(route.frames)))
        if k not in clouds:
            clouds[k] = single_cloud(route.frames[k], truth[k], route.model, cell, lcfg)[1]
        cloud = clouds[k]
        T = truth[k]
        guess = perturb(T, *rng.uniform(-0.5, 0.5, 2), math.radians(rng.uniform(-20, 20)))
        s = search_3dof(
            pyr, cloud, guess, window_m=0.5, window_deg=20.0,
            config=SearchConfig(floor_z_m=floor_z_m),
        )  # fmt: skip
        r = refine_6dof(pyr, cloud, s.pose, prior=guess, config=RefineConfig(floor_z_m=floor_z_m))
        e = errors(r.pose, T)
        ok += e[0] <= cell and e[1] <= 1.0
        Tg, _ = gicp(
            None, cloud.transformed(np.eye(4))[cloud.kinds == 1], guess, cell, target=target
        )
        eg = errors(Tg, T)
        ok_g += eg[0] <= cell and eg[1] <= 1.0
    return {
        "office_route_seed": route_seed,
        "office_carpet": carpet,
        "office_floor_z_m": floor_z_m,
        "office_frames": len(route.frames),
        "office_max_err_cm": round(max(err_cm), 3),
        "office_mean_err_cm": round(float(np.mean(err_cm)), 3),
        "office_max_err_deg": round(max(err_deg), 3),
        "odom_max_err_cm": round(max(odo_cm), 3),
        "odom_max_err_deg": round(max(odo_deg), 3),
        "office_cell_cm": round(cell * 100, 3),
        "office_ms_per_frame": round(float(np.median(ms)), 1),
        "pairs": trials,
        "success": round(ok / max(trials, 1), 4),
        "gicp_success": round(ok_g / max(trials, 1), 4),
        "map_occupied_cells": len(occ_cells),
        "accumulated_agreement_odom": round(agreement["odom"], 4),
        "accumulated_agreement_corrected": round(agreement["corrected"], 4),
    }


def kitti_spec(truth, cell=0.2) -> GridSpec:
    xy = np.array([T[:3, 3] for T in truth])
    lo = xy.min(axis=0) - np.array([25.0, 25.0, 0])
    hi = xy.max(axis=0) + np.array([25.0, 25.0, 0])
    lo[2], hi[2] = xy[:, 2].min() - 3.0, xy[:, 2].max() + 3.0
    return GridSpec.from_extent(tuple(lo), tuple(hi - lo), cell)


def kitti_eval(path: str, *, seed: int = 0, cell: float = 0.2, log=None) -> dict:
    data = stereo_frames(f"kitti:{path}", depth_max_m=25.0, log=log)
    spec = kitti_spec(data.truth, cell)
    even = [f for f in data.frames if f.frame_index % 2 == 0]
    grid = build_map(even, spec, data.model)
    pyr = MapPyramid.from_grid(grid, map_id="kitti_even")
    lcfg = LocalGridConfig(
        frames=1, x_range=(-2.0, 30.0), y_range=(-16.0, 16.0), z_range=(-3.0, 3.0)
    )
    rng = np.random.default_rng(seed)
    et, er = [], []
    ok = 0
    scfg = SearchConfig(max_occupied=800)
    for f, T in zip(data.frames, data.truth, strict=True):
        if f.frame_index % 2 == 0:
            continue
        _, cloud = single_cloud(f, T, data.model, cell, lcfg)
        guess = perturb(T, *rng.uniform(-1.0, 1.0, 2), math.radians(rng.uniform(-10, 10)))
        s = search_3dof(pyr, cloud, guess, window_m=1.2, window_deg=12.0, config=scfg)
        r = refine_6dof(pyr, cloud, s.pose, prior=guess)
        e = errors(r.pose, T)
        et.append(e[0])
        er.append(e[1])
        ok += e[0] <= 2 * cell and e[1] <= 1.0
        if log:
            log(f"kitti frame {f.frame_index}: err {e[0]:.3f} m {e[1]:.3f} deg")
    return {
        "kitti_frames": len(et),
        "kitti_median_err_m": round(float(np.median(et)), 4),
        "kitti_max_err_m": round(float(np.max(et)), 4),
        "kitti_median_err_deg": round(float(np.median(er)), 4),
        "kitti_success": round(ok / max(len(et), 1), 4),
        "kitti_cell_m": cell,
    }


def bench(*, repeats: int = 10, seed: int = 0, log=None) -> dict:
    """c2f 3-DoF search (+-0.5 m, +-20 deg) and 6-DoF refinement on the 256 x 256 x 64 office map,
    beside small_gicp GICP on the same occupied cells from the same guesses."""
    taught = stereo_frames("sim:office", seed=0, log=log)
    grid = build_map(taught.frames, OFFICE_SPEC, taught.model, OFFICE_MAP_RAYS)
    t = time.perf_counter()
    pyr = MapPyramid.from_grid(grid, config=OFFICE_FIELDS)
    pyr_ms = (time.perf_counter() - t) * 1e3
    route = stereo_frames("sim:office", seed=1, indices=[2, 7, 12, 17], log=log)
    cell = OFFICE_SPEC.cell_size
    lcfg = LocalGridConfig(frames=1)
    occ_cells, _ = grid.occupied_cells(0.7)
    import small_gicp

    target = small_gicp.preprocess_points(
        OFFICE_SPEC.cell_to_world(occ_cells), downsampling_resolution=cell
    )
    rng = np.random.default_rng(seed)
    cs, rs, gs = [], [], []
    clouds = [
        single_cloud(f, T, route.model, cell, lcfg)[1]
        for f, T in zip(route.frames, route.truth, strict=True)
    ]
    # warm-up (compilation)
    search_3dof(pyr, clouds[0], route.truth[0])
    refine_6dof(pyr, clouds[0], route.truth[0])
    for k in range(repeats):
        j = k % len(clouds)
        T = route.truth[j]
        guess = perturb(T, *rng.uniform(-0.5, 0.5, 2), math.radians(rng.uniform(-20, 20)))
        t = time.perf_counter()
        s = search_3dof(pyr, clouds[j], guess, window_m=0.5, window_deg=20.0)
        t1 = time.perf_counter()
        refine_6dof(pyr, clouds[j], s.pose, prior=guess)
        t2 = time.perf_counter()
        cs.append((t1 - t) * 1e3)
        rs.append((t2 - t1) * 1e3)
        _, g_ms = gicp(None, clouds[j].occupied_points, guess, cell, target=target)
        gs.append(g_ms)
    c2f, ref, g = float(np.median(cs)), float(np.median(rs)), float(np.median(gs))
    return {
        "c2f_3dof_ms": round(c2f, 3),
        "refine_6dof_ms": round(ref, 3),
        "gicp_ms": round(g, 3),
        "speedup": round(g / (c2f + ref), 3),
        "pyramid_build_ms": round(pyr_ms, 1),
        "map_dims": list(OFFICE_SPEC.dims),
        "repeats": repeats,
        "local_occupied_median": int(np.median([c.n_occupied for c in clouds])),
    }
