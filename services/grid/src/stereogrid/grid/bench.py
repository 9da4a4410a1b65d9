"""`stereogrid bench rays`: the same rays into our grid and into OctoMap's insertPointCloud.

The cloud is stereo-like: a camera 1.25 m above the floor, tilted 14 degrees down, a 60 x 46 degree
field of view (768 x 576 px, f = 665 px, baseline 15.6 cm, the report's rig); each pixel's ray ends
at a range drawn from 0.5-6 m, or earlier where it meets the floor; endpoints come in raster order
(rows of 8-pixel windows), as a stereo matcher emits them. Cells are 2.34 cm (the report's
6 m / 256). Thin rays: our insert_points (miss along the ray, hit at the end, like OctoMap).
Fat rays: the same rays as sensor-model rays (the pattern for each endpoint's disparity, full
weight), one per endpoint. Timings are the best of REPS interleaved runs on fresh grids / trees.
`stereogrid bench rays` adds the kernels' path and the CPU to the result ("simd", "cpu").
"""

from __future__ import annotations

import math
import time

import numpy as np

from stereogrid.geometry.grid_spec import EXAMPLES, GridSpec
from stereogrid.grid.grid import EvidenceGrid
from stereogrid.grid.model import SensorModel

CELL = 6.0 / 256
HEIGHT = 1.25
TILT_DEG = 14.0
WIDTH_PX, HEIGHT_PX, FOCAL_PX, BASELINE_M = 768, 576, 665.0, 0.156


def stereo_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin (3,), endpoints (n, 3), depth along the optical axis (n,)) of a stereo-like cloud."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, WIDTH_PX, n) - WIDTH_PX / 2
    v = rng.uniform(0, HEIGHT_PX, n) - HEIGHT_PX / 2
    # In raster order (8-pixel rows of windows, left to right), as a stereo matcher emits them.
    order = np.lexsort((u, np.floor(v / 8)))
    u, v = u[order], v[order]
    # Camera frame (x right, y down, z forward) -> world (x forward, y left, z up), tilted down.
    ray_c = np.stack([u / FOCAL_PX, v / FOCAL_PX, np.ones(n)], 1)
    ray_c /= np.linalg.norm(ray_c, axis=1, keepdims=True)
    t = math.radians(TILT_DEG)
    fwd = np.array([math.cos(t), 0.0, -math.sin(t)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(fwd, right)
    d = ray_c[:, 0:1] * right + ray_c[:, 1:2] * down + ray_c[:, 2:3] * fwd
    origin = np.array([0.0, 0.0, HEIGHT])
    r = rng.uniform(0.5, 6.0, n)
    with np.errstate(divide="ignore"):
        floor = np.where(d[:, 2] < 0, HEIGHT / -d[:, 2], np.inf)
    r = np.minimum(r, np.maximum(floor, 0.5))
    p = origin + d * r[:, None]
    depth = r * ray_c[:, 2]
    return origin, p, depth


def bench_spec(points: np.ndarray, origin: np.ndarray) -> GridSpec:
    lo = np.minimum(points.min(axis=0), origin) - 2 * CELL
    hi = np.maximum(points.max(axis=0), origin) + 2 * CELL
    lo = np.floor(lo / CELL) * CELL
    dims = tuple(int(v) for v in np.ceil((hi - lo) / CELL))
    return GridSpec(tuple(lo), CELL, dims)


# Interleaved repetitions of every contender (the best of each is its figure): on the shared
# two-core machine three could find every one of ours disturbed (thin_speedup 35.0 between runs
# of 51.8 and 55.7).
REPS = 7


def run(n_small: int = 50_000, n_large: int = 200_000, reps: int = REPS) -> dict:
    if reps < 1 or n_small < 1 or n_large < 100:
        raise ValueError(
            f"bench rays needs reps >= 1, rays >= 1 and rays_large >= 100 (it warms up on 100); "
            f"got {reps}, {n_small}, {n_large}"
        )
    import pyoctomap

    model = SensorModel(focal_px=FOCAL_PX, baseline_m=BASELINE_M, window_px=7)
    result: dict[str, object] = {"threads": 1}
    origin, big, depth_big = stereo_cloud(n_large, seed=1)
    spec = bench_spec(big, origin)
    model.tables(spec.cell_size)
    # Compile and warm every path once.
    warm = EvidenceGrid(spec)
    warm.insert_points(origin, big[:100])
    warm.insert_rays(origin, big[:100], np.ones(100), model.fb / depth_big[:100], model, rays="fat")
    warm.insert_points(origin, big[:100], threads=2)
    warm.insert_rays(
        origin, big[:100], np.ones(100), model.fb / depth_big[:100], model, rays="fat", threads=2
    )
    del warm
    identical = True
    for n, suffix in ((n_small, ""), (n_large, "_200k")):
        o, pts, depth = stereo_cloud(n, seed=0 if suffix == "" else 1)
        disp = model.fb / depth
        w = np.ones(n)

        # Interleaved repetitions (OctoMap, then ours, in turn) so that load from other processes
        # falls on every contender alike; each figure is its best repetition.
        best = {}
        grids = {}
        stats = {}
        for _ in range(reps):
            tree = pyoctomap.OcTree(CELL)
            t0 = time.perf_counter()
            tree.insertPointCloud(pts, o)
            best["octo"] = min(best.get("octo", math.inf), time.perf_counter() - t0)
            del tree
            for threads in (1, 2):
                for kind in ("thin", "fat"):
                    g = EvidenceGrid(spec)
                    t0 = time.perf_counter()
                    if kind == "thin":
                        s = g.insert_points(o, pts, threads=threads)
                    else:
                        s = g.insert_rays(o, pts, w, disp, model, rays="fat", threads=threads)
                    dt = time.perf_counter() - t0
                    key = (kind, threads)
                    best[key] = min(best.get(key, math.inf), dt)
                    grids[key], stats[key] = g, s
        t_oct = best["octo"]
        figures = {
            t: (best[("thin", t)], best[("fat", t)], stats[("thin", t)], stats[("fat", t)])
            for t in (1, 2)
        }
        for kind in ("thin", "fat"):
            identical &= bool(np.array_equal(grids[(kind, 1)].data, grids[(kind, 2)].data))
        t_thin, t_fat, s_thin, s_fat = figures[1]
        octo_rate = n / t_oct
        result.update(
            {
                f"rays{suffix}": n,
                f"cells_per_ray{suffix}": round(s_thin.cell_updates / n, 2),
                f"fat_cells_per_ray{suffix}": round(s_fat.cell_updates / n, 2),
                f"our_thin_rays_per_s{suffix}": round(n / t_thin),
                f"our_fat_rays_per_s{suffix}": round(n / t_fat),
                f"octomap_rays_per_s{suffix}": round(octo_rate),
                f"thin_speedup{suffix}": round(n / t_thin / octo_rate, 2),
                f"fat_speedup{suffix}": round(n / t_fat / octo_rate, 2),
                f"bytes_per_cell{suffix}": grids[("thin", 1)].memory_bytes / spec.n_cells,
            }
        )
        t2_thin, t2_fat, _, _ = figures[2]
        result.update(
            {
                f"our_thin_rays_per_s_2t{suffix}": round(n / t2_thin),
                f"our_fat_rays_per_s_2t{suffix}": round(n / t2_fat),
                f"thin_speedup_2t{suffix}": round(n / t2_thin / octo_rate, 2),
                f"fat_speedup_2t{suffix}": round(n / t2_fat / octo_rate, 2),
            }
        )
    result["parallel_identical"] = identical
    result["grid"] = {
        "dims": list(spec.dims),
        "cell_size": spec.cell_size,
        "mib": round(spec.memory_bytes() / 2**20, 2),
    }
    result["example_grids_mib"] = {
        k: round(s.memory_bytes() / 2**20, 2) for k, s in EXAMPLES.items()
    }
    result["model_tables_mib"] = round(model.tables(CELL).nbytes / 2**20, 2)
    return result
