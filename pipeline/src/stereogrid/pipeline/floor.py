"""`stereogrid eval floor`: the multi-room floor (sim:floor) mapped into the sparse grid, scored
tile by tile against its exact truth, and two robots' maps merged from unknown start poses.

- One robot, the long route: the sparse grid at `cell_m` (2 cm), mapped at the true poses in the
  world frame; `map_rss_mb` is the grid's memory (its arrays as allocated) after the route, `f1`
  the score_map figures summed over tiles.
- Two robots (routes robot1 and robot2), per seed: each robot's map in its own frame (its first
  true pose is the identity: nothing tells the mapper where the other started), merged by
  stereogrid.localize.merge (global registration, refinement, resampled evidence). A merge
  succeeds when T_map1_map2 is within 2 cells and 2 degrees of the truth; the residual is its
  translation error in cells. Maps are scored in the world (each resampled by its true start
  pose, the same nearest-cell resampling the merge uses), against the truth seen by both
  robots' cameras: merged_f1, best_single_f1; best_single_f1_own scores each single map against
  its own robot's view only.

Truth per tile: Scene.ground_truth_grid over a tile plus a one-cell halo (so the one-cell
tolerance reaches across tiles), with the depth maps of every camera rendered once
(Scene.truth_views), only the cameras within reach of the tile, and only cells within the sensor
model's range (max_range_m) of a camera counted visible: a corridor seen 40 m deep is not in the
map's reach, and the office's truth has no such limit only because the office is small.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from stereogrid.geometry import GridSpec, invert
from stereogrid.pipeline.config import PipelineConfig
from stereogrid.pipeline.core import Mapper, warm_up
from stereogrid.pipeline.evaluate import dilate1

ROBOT_REACH_M = 40.0  # a robot's own map: this far from its start each way (sparse: costs nothing)
TILE_CELLS = 128


def floor_config(config: PipelineConfig | None = None) -> PipelineConfig:
    """The pipeline's office tuning with the sparse grid."""
    cfg = dataclasses.replace(config or PipelineConfig(), grid_kind="sparse", poses="truth")
    cfg.validate()
    return cfg


def floor_source(route: str, seed: int, *, width: int = 0, frames: int = 0, step_m: float = 0.0):
    from stereogrid.camera import open_source

    options = {"route": route}
    if width:
        options.update(width=width, height=width * 3 // 4)
    if frames:
        options["frames"] = frames
    if step_m:
        options["route_step_m"] = step_m
    src = open_source("sim:floor", seed=seed, **options)
    if frames and frames > len(src.poses_truth):
        raise ValueError(f"the {route} route has {len(src.poses_truth)} poses, {frames} asked for")
    return src


def world_spec(cell_m: float) -> GridSpec:
    """The floor's region of interest (worlds.FLOOR_BOUNDS) in cells of cell_m."""
    from stereogrid.camera.worlds import FLOOR_BOUNDS

    lo, hi = FLOOR_BOUNDS
    dims = tuple(math.ceil((b - a) / cell_m - 1e-9) for a, b in zip(lo, hi, strict=True))
    return GridSpec(tuple(float(v) for v in lo), float(cell_m), dims)


def robot_spec(cell_m: float, height_m: float) -> GridSpec:
    """A robot's own map: ROBOT_REACH_M about its start in x and y, floor to ceiling in z (its
    frame's origin is the rig at the start, height_m above the floor)."""
    r = ROBOT_REACH_M
    n = math.ceil(2 * r / cell_m)
    nz = math.ceil(3.2 / cell_m)
    return GridSpec((-r, -r, -height_m - 0.1), float(cell_m), (n, n, nz))


def map_route(source, spec: GridSpec, config: PipelineConfig, T_frame_world=None,
              progress: str = "") -> Mapper:  # fmt: skip
    """The source's pairs thrown into a sparse grid of spec at the true poses, expressed in the
    frame T_frame_world (default: the world)."""
    T_fw = np.eye(4) if T_frame_world is None else np.asarray(T_frame_world)
    mapper = Mapper(source.rig, spec, config)
    n = len(source)
    for i in range(n):
        pair = source[i]
        mapper.add_pair(pair, T_fw @ pair.T_world_rig_truth)
        if progress and (i % 20 == 19 or i == n - 1):
            print(f"{progress}: {i + 1}/{n} pairs", file=sys.stderr, flush=True)
    return mapper


# ---------------------------------------------------------------- truth, tile by tile


class TileScore:
    """score_map's counts summed over tiles."""

    def __init__(self):
        self.n = dict(pred=0, truth=0, tp_pred=0, tp_truth=0, called=0, right=0, free=0)

    def add(self, occupied, empty, t_occ, t_free, vis, inner) -> None:
        pred = occupied & vis
        truth = t_occ & vis
        self.n["pred"] += int(pred[inner].sum())
        self.n["truth"] += int(truth[inner].sum())
        self.n["tp_pred"] += int((pred & dilate1(t_occ))[inner].sum())
        self.n["tp_truth"] += int((truth & dilate1(pred))[inner].sum())
        called = empty & vis
        self.n["called"] += int(called[inner].sum())
        self.n["right"] += int((called & t_free)[inner].sum())
        self.n["free"] += int((t_free & vis)[inner].sum())

    def result(self) -> dict:
        n = self.n
        p = n["tp_pred"] / n["pred"] if n["pred"] else 0.0
        r = n["tp_truth"] / n["truth"] if n["truth"] else 0.0
        return {
            "f1": 2 * p * r / (p + r) if p + r > 0 else 0.0,
            "precision": p,
            "recall": r,
            "free_acc": n["right"] / n["called"] if n["called"] else 0.0,
            "free_coverage": n["right"] / n["free"] if n["free"] else 0.0,
            "occupied_cells": n["pred"],
            "truth_occupied_cells": n["truth"],
        }


def _seeing(views, centre: np.ndarray, radius: float, max_depth_m: float) -> np.ndarray:
    """Indices of the views whose view cone (the image's half diagonal) and depth limit can reach
    the sphere (centre, radius): a conservative sphere-cone test."""
    p = np.einsum("nij,j->ni", views.R_cam_world, centre) + views.t_cam_world
    H, W = views.depth.shape[1:]
    f = views.intrinsics[:, 0]
    tan_h = np.hypot(W / 2, H / 2) / f
    cos_h = 1.0 / np.sqrt(1.0 + tan_h**2)
    lateral = np.hypot(p[:, 0], p[:, 1])
    ok = (p[:, 2] + radius > 0) & (p[:, 2] - radius <= max_depth_m)
    ok &= lateral <= p[:, 2] * tan_h + radius / cos_h
    return np.flatnonzero(ok)


def score_tiles(grids: dict, scene, views_of: dict, max_depth_m: float, thresholds,
                tile: int = TILE_CELLS, max_tiles: int = 0, seed: int = 0) -> dict:  # fmt: skip
    """Each grid (world-aligned, one spec for all) against the scene's truth seen from its views
    (views_of[name]: a Scene.truth_views), tile by tile; {name: score_map's figures, and the
    tiles scored}. max_tiles > 0 scores that many of the tiles some camera reaches, drawn at
    random (seeded): an estimate, for cells too small to score the whole floor in the time."""
    from stereogrid.grid import EvidenceGrid

    spec = next(iter(grids.values())).spec
    cell = spec.cell_size
    occ_u = EvidenceGrid.probability_to_units(thresholds.occupied)
    free_u = EvidenceGrid.probability_to_units(thresholds.free)
    scores = {name: TileScore() for name in grids}
    dims = np.asarray(spec.dims)
    all_views = {id(v): v for v in views_of.values()}
    nt = -(-dims[:2] // tile)
    half_diag = math.sqrt(2 * (tile * cell) ** 2 + (dims[2] * cell) ** 2) / 2
    todo = []
    for ti in range(nt[0]):
        for tj in range(nt[1]):
            a = np.array([ti * tile, tj * tile, 0])
            b = np.minimum(a + np.array([tile, tile, dims[2]]), dims)
            centre = np.asarray(spec.origin) + (a + b) / 2 * cell
            near = {k: _seeing(v, centre, half_diag, max_depth_m) for k, v in all_views.items()}
            if any(len(v) for v in near.values()):
                todo.append((a, b, near))
    candidates = len(todo)
    if 0 < max_tiles < len(todo):
        pick = np.random.default_rng(seed).choice(len(todo), size=max_tiles, replace=False)
        todo = [todo[i] for i in sorted(pick)]
    for a, b, near in todo:
        # the tile and a one-cell halo
        a_h, b_h = a - 1, b + 1
        origin = np.asarray(spec.origin) + a_h * cell
        tdims = tuple(int(x) for x in b_h - a_h)
        inner = (slice(1, -1),) * 3
        truth = {}
        for k, v in all_views.items():
            if len(near[k]):
                truth[k] = scene.ground_truth_grid(
                    origin, cell, tdims, views=v.subset(near[k]), max_depth_m=max_depth_m
                )
        for name, grid in grids.items():
            k = id(views_of[name])
            if k not in truth:
                continue
            ev = np.zeros(tdims, np.int16)
            lo = np.maximum(a_h, 0)
            hi = np.minimum(b_h, dims)
            box = grid.cell_box(lo, hi) if hasattr(grid, "cell_box") else grid.data[
                lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]  # fmt: skip
            o = lo - a_h
            ev[o[0] : o[0] + box.shape[0], o[1] : o[1] + box.shape[1],
               o[2] : o[2] + box.shape[2]] = box  # fmt: skip
            t_occ, t_free, vis = truth[k]
            scores[name].add(ev >= occ_u, ev <= free_u, t_occ, t_free, vis, inner)
    out = {name: s.result() for name, s in scores.items()}
    for r in out.values():
        r.update(tiles_scored=len(todo), tiles_candidate=candidates)
    return out


def in_world(grid, T_world_frame, spec: GridSpec):
    """A robot-frame map resampled into the world-aligned spec (nearest cell, as the merge)."""
    from stereogrid.grid.sparse import SparseEvidenceGrid
    from stereogrid.localize.merge import add_resampled

    out = SparseEvidenceGrid(spec, brick=grid.brick)
    add_resampled(out, grid, T_world_frame)
    return out


# ---------------------------------------------------------------- the evaluation


def pose_error(T_est, T_true) -> tuple[float, float]:
    """(translation m, rotation deg) of T_est against T_true."""
    E = invert(T_true) @ T_est
    t = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    c = (np.trace(E[:3, :3]) - 1) / 2
    return t, math.degrees(math.acos(max(-1.0, min(1.0, c))))


def eval_single(cell_m: float, seed: int, config: PipelineConfig, *, width: int = 0,
                frames: int = 0, progress: bool = True, max_tiles: int = 0) -> dict:  # fmt: skip
    """The long route into the sparse grid at cell_m, its memory and its F1."""
    import resource

    src = floor_source("long", seed, width=width, frames=frames)
    spec = world_spec(cell_m)
    t0 = time.perf_counter()
    mapper = map_route(src, spec, config, progress="floor long route" if progress else "")
    t1 = time.perf_counter()
    grid = mapper.grid
    views = src.scene.truth_views(src.rig, src.poses_truth)
    if progress:
        print("floor long route: scoring against the truth, tile by tile", file=sys.stderr,
              flush=True)  # fmt: skip
    q = score_tiles({"map": grid}, src.scene, {"map": views}, config.model.max_range_m,
                    config.thresholds, max_tiles=max_tiles)["map"]  # fmt: skip
    t2 = time.perf_counter()
    return {
        "route": "long",
        "pairs": len(src),
        "cell_m": cell_m,
        "grid": spec.to_dict(),
        "map_rss_mb": grid.allocated_bytes / 1e6,
        "map_used_mb": grid.memory_bytes / 1e6,
        "map_dense_mb": spec.n_cells * 2 / 1e6,
        "bricks": grid.n_bricks,
        "brick": grid.brick,
        "observed_cells": grid.observed_cells(),
        "process_max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
        "f1": q["f1"],
        "precision": q["precision"],
        "recall": q["recall"],
        "free_acc": q["free_acc"],
        "f1_tiles_scored": q["tiles_scored"],
        "f1_tiles_candidate": q["tiles_candidate"],
        "map_s": t1 - t0,
        "score_s": t2 - t1,
    }


def eval_merge(seed: int, cell_m: float, config: PipelineConfig, *, width: int = 0,
               frames: int = 0, step_m: float = 0.0, merge_config=None, progress: bool = True,
               score: bool = True, own: bool = False) -> dict:  # fmt: skip
    """Two robots' maps of one seed merged; the relative pose's error and the maps' F1 (with
    own, also each single map against its own robot's view)."""
    from stereogrid.localize.merge import MergeConfig, merge_maps

    srcs = [floor_source(r, seed, width=width, frames=frames, step_m=step_m)
            for r in ("robot1", "robot2")]  # fmt: skip
    height = float(srcs[0].poses_truth[0][2, 3])
    spec = robot_spec(cell_m, height)
    T_world_start = [s.poses_truth[0] for s in srcs]
    maps = []
    t0 = time.perf_counter()
    for r, s, T in zip(("robot1", "robot2"), srcs, T_world_start, strict=True):
        m = map_route(s, spec, config, invert(T), progress=f"seed {seed} {r}" if progress else "")
        maps.append(m.grid)
    t1 = time.perf_counter()
    mcfg = merge_config or MergeConfig(floor_z_m=-height)
    result = merge_maps(maps[0], maps[1], config=mcfg)
    t2 = time.perf_counter()
    T_true = invert(T_world_start[0]) @ T_world_start[1]
    t_err, r_err = pose_error(result.T_map1_map2, T_true)
    # the merged map's residual: how far map2's occupied cells land from where they belong
    cells, _ = maps[1].occupied_cells(config.thresholds.occupied)
    p = maps[1].spec.cell_to_world(cells)
    moved = p @ (result.T_map1_map2[:3, :3] - T_true[:3, :3]).T + (
        result.T_map1_map2[:3, 3] - T_true[:3, 3]
    )
    shift = np.linalg.norm(moved, axis=1)
    out = {
        "seed": seed,
        "pairs": [len(s) for s in srcs],
        "translation_error_m": t_err,
        "rotation_error_deg": r_err,
        "translation_error_cells": t_err / cell_m,
        "map2_cells_residual_median_cells": float(np.median(shift)) / cell_m,
        "map2_cells_residual_max_cells": float(shift.max()) / cell_m,
        "T_map1_map2": result.T_map1_map2.round(6).tolist(),
        "T_map1_map2_truth": T_true.round(6).tolist(),
        "success": bool(t_err <= 2 * cell_m and r_err <= 2.0),
        "score": result.relative.score,
        "fine_cell_m": result.relative.fine_cell_m,
        "true_yaw_deg": math.degrees(math.atan2(T_true[1, 0], T_true[0, 0])),
        "true_distance_m": float(np.linalg.norm(T_true[:3, 3])),
        "map_s": t1 - t0,
        "merge_s": t2 - t1,
    }
    if score:
        wspec = world_spec(cell_m)
        merged_w = in_world(result.grid, T_world_start[0], wspec)
        singles = [in_world(m, T, wspec) for m, T in zip(maps, T_world_start, strict=True)]
        views = [s.scene.truth_views(s.rig, s.poses_truth) for s in srcs]
        both = _join_views(views)
        max_d = config.model.max_range_m
        q = score_tiles({"merged": merged_w, "robot1": singles[0], "robot2": singles[1]},
                        srcs[0].scene, {"merged": both, "robot1": both, "robot2": both}, max_d,
                        config.thresholds)  # fmt: skip
        out.update(
            merged_f1=q["merged"]["f1"],
            single_f1=[q["robot1"]["f1"], q["robot2"]["f1"]],
            best_single_f1=max(q["robot1"]["f1"], q["robot2"]["f1"]),
        )
        if own:
            o = score_tiles(
                {"robot1": singles[0], "robot2": singles[1]},
                srcs[0].scene,
                {"robot1": views[0], "robot2": views[1]},
                max_d,
                config.thresholds,
            )
            out["best_single_f1_own"] = max(o["robot1"]["f1"], o["robot2"]["f1"])
        out["score_s"] = time.perf_counter() - t2
    return out


def _join_views(views):
    from stereogrid.camera.scene import TruthViews

    return TruthViews(*(np.concatenate([getattr(v, f.name) for v in views])
                        for f in dataclasses.fields(TruthViews)))  # fmt: skip


def eval_floor(*, cell_m: float = 0.02, merge_cell_m: float = 0.04, seeds: int = 10,
               f1_seeds: int = 3, frames: int = 0, robot_frames: int = 0, width: int = 0,
               merge_width: int = 640, robot_step_m: float = 0.0, f1_tiles: int = 0,
               config: PipelineConfig | None = None, single: bool = True,
               progress: bool = True) -> dict:  # fmt: skip
    """The whole evaluation: the long route (unless not single; F1 over f1_tiles tiles drawn at
    random, 0 = every tile) and the two robots over seeds (F1 of the first f1_seeds)."""
    if not (math.isfinite(cell_m) and 0.005 <= cell_m <= 0.5):
        raise ValueError(f"cell must lie in [0.005, 0.5] m, got {cell_m!r}")
    if not (math.isfinite(merge_cell_m) and 0.01 <= merge_cell_m <= 0.5):
        raise ValueError(f"merge cell must lie in [0.01, 0.5] m, got {merge_cell_m!r}")
    if min(seeds, f1_seeds, frames, robot_frames, width, merge_width, f1_tiles) < 0:
        raise ValueError("seeds, frames, widths and tile counts must be >= 0")
    if (width and width < 64) or (merge_width and merge_width < 64):
        raise ValueError("image widths must be at least 64 px")
    cfg = floor_config(config)
    t0 = time.perf_counter()
    warm_up()
    out: dict = {"scene": "floor", "grid_kind": "sparse"}
    if single:
        s = eval_single(cell_m, 0, cfg, width=width, frames=frames, progress=progress,
                        max_tiles=f1_tiles)  # fmt: skip
        out.update({k: s[k] for k in ("map_rss_mb", "f1")})
        out["single"] = s
    runs = []
    for seed in range(seeds):
        r = eval_merge(seed, merge_cell_m, cfg, width=merge_width, frames=robot_frames,
                       step_m=robot_step_m, progress=progress, score=seed < f1_seeds)  # fmt: skip
        runs.append(r)
        if progress:
            print(f"seed {seed}: merge error {r['translation_error_cells']:.2f} cells, "
                  f"{r['rotation_error_deg']:.2f} deg"
                  + (f"; merged F1 {r['merged_f1']:.3f}, best single {r['best_single_f1']:.3f}"
                     if "merged_f1" in r else ""), file=sys.stderr, flush=True)  # fmt: skip
    if runs:
        out["merge_cell_m"] = merge_cell_m
        out["seeds"] = len(runs)
        out["merge_success"] = float(np.mean([r["success"] for r in runs]))
        out["merge_residual_cells"] = float(np.median([r["translation_error_cells"] for r in runs]))
        out["merge_rotation_deg_median"] = float(np.median([r["rotation_error_deg"] for r in runs]))
        out["merged_map_residual_cells"] = float(
            np.median([r["map2_cells_residual_median_cells"] for r in runs])
        )
        scored = [r for r in runs if "merged_f1" in r]
        if scored:
            out["f1_seeds"] = len(scored)
            out["merged_f1"] = float(np.mean([r["merged_f1"] for r in scored]))
            out["best_single_f1"] = float(np.mean([r["best_single_f1"] for r in scored]))
            out["merged_ge_best_single"] = float(
                np.mean([r["merged_f1"] >= r["best_single_f1"] for r in scored]))  # fmt: skip
        out["runs"] = runs
    out["goals"] = {"map_rss_mb": 500, "merge_success": 0.95, "merge_residual_cells": 1.0,
                    "merged_f1_ge_best_single_f1": True}  # fmt: skip
    out["wall_s"] = time.perf_counter() - t0
    return out
