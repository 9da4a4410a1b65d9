"""`stereogrid bench sparse`: the sparse grid against the dense grid and OctoMap on the same rays.

The rays are `bench rays`' stereo-like cloud (bench.stereo_cloud: the report's rig, 2.34 cm cells)
in bench.bench_spec's box. In one run, in turn (interleaved repetitions, each figure the best of
its contender's): OctoMap's insertPointCloud, the dense grid's and the sparse grid's (bricks of 8^3
and of 16^3) insert_points (thin rays: miss along, hit at the end), and the same rays as
sensor-model fat rays (insert_rays). Each sparse grid is checked cell for cell against the dense
one (`identical`).

bytes_per_observed_cell = the sparse grid's memory_bytes (the int16 cells of every allocated
brick, each brick's key and dirty flag, the whole hash table) / its observed cells (cells with
nonzero evidence: touched by some ray, less the rare ones whose additions cancel to 0). One cloud
observes a thin fan of cells; `views` clouds turned about the camera (a look round from one
place, 8 x 45 degrees) fill the bricks more, and their figure is given as `_views`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid import bench
from stereogrid.grid.grid import EvidenceGrid
from stereogrid.grid.model import SensorModel
from stereogrid.grid.sparse import BRICKS, SparseEvidenceGrid

REPS = 5
CHOSEN = 16  # the default brick (sparse.SparseEvidenceGrid), whose figures are the headline


def look_round(n: int, views: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(origin, endpoints) of `views` stereo clouds turned about the camera's vertical axis."""
    out = []
    for v in range(views):
        o, p, _ = bench.stereo_cloud(n, seed=seed + v)
        a = 2 * math.pi * v / views
        c, s = math.cos(a), math.sin(a)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append((o, (p - o) @ rot.T + o))
    return out


def run(n: int = 50_000, reps: int = REPS, views: int = 8) -> dict:
    if reps < 1 or n < 100 or views < 1:
        raise ValueError(
            f"bench sparse needs reps >= 1, rays >= 100 and views >= 1; got {reps}, {n}, {views}"
        )
    import pyoctomap

    model = SensorModel(focal_px=bench.FOCAL_PX, baseline_m=bench.BASELINE_M, window_px=7)
    o, pts, depth = bench.stereo_cloud(n, seed=0)
    spec = bench.bench_spec(pts, o)
    model.tables(spec.cell_size)
    disp = model.fb / depth
    w = np.ones(n)

    def grid(kind: str):
        if kind == "dense":
            return EvidenceGrid(spec)
        return SparseEvidenceGrid(spec, brick=int(kind[6:]))

    kinds = ["dense"] + [f"sparse{b}" for b in BRICKS]
    for kind in kinds:  # compile and warm every path
        g = grid(kind)
        g.insert_points(o, pts[:100])
        g.insert_rays(o, pts[:100], w[:100], disp[:100], model, rays="fat")

    best: dict[tuple[str, str], float] = {}
    grids: dict[tuple[str, str], object] = {}
    for _ in range(reps):
        tree = pyoctomap.OcTree(bench.CELL)
        t0 = time.perf_counter()
        tree.insertPointCloud(pts, o)
        best[("octomap", "thin")] = min(
            best.get(("octomap", "thin"), math.inf), time.perf_counter() - t0
        )
        del tree
        for rays in ("thin", "fat"):
            for kind in kinds:
                g = grid(kind)
                t0 = time.perf_counter()
                if rays == "thin":
                    g.insert_points(o, pts)
                else:
                    g.insert_rays(o, pts, w, disp, model, rays="fat")
                dt = time.perf_counter() - t0
                best[(kind, rays)] = min(best.get((kind, rays), math.inf), dt)
                grids[(kind, rays)] = g

    rate = {key: n / t for key, t in best.items()}
    result: dict[str, object] = {"rays": n, "reps": reps, "threads": 1, "brick": CHOSEN}
    result["octomap_rays_per_s"] = round(rate[("octomap", "thin")])
    identical = True
    for rays in ("thin", "fat"):
        dense = grids[("dense", rays)]
        result[f"dense_{rays}_rays_per_s"] = round(rate[("dense", rays)])
        for b in BRICKS:
            kind = f"sparse{b}"
            g = grids[(kind, rays)]
            same = bool(np.array_equal(g.to_dense(), dense.data))
            identical &= same
            tag = f"{rays}_{b}"
            result[f"sparse_{tag}_rays_per_s"] = round(rate[(kind, rays)])
            result[f"sparse_vs_dense_{tag}"] = round(rate[(kind, rays)] / rate[("dense", rays)], 3)
            result[f"sparse_vs_octomap_{tag}"] = round(
                rate[(kind, rays)] / rate[("octomap", "thin")], 2
            )
            result[f"bytes_per_observed_cell_{tag}"] = round(g.memory_bytes / g.observed_cells(), 3)
            result[f"bricks_{tag}"] = g.n_bricks
            result[f"identical_{tag}"] = same
        result[f"observed_cells_{rays}"] = grids[(f"sparse{CHOSEN}", rays)].observed_cells()
        result[f"dense_bytes_{rays}"] = dense.memory_bytes
    result["identical"] = identical

    # the look round: memory of the sparse grids only (the dense box would be 4x the one above)
    clouds = look_round(n, views)
    lo = np.min([np.minimum(p.min(axis=0), c) for c, p in clouds], axis=0) - 2 * bench.CELL
    hi = np.max([np.maximum(p.max(axis=0), c) for c, p in clouds], axis=0) + 2 * bench.CELL
    lo = np.floor(lo / bench.CELL) * bench.CELL
    big = GridSpec(tuple(lo), bench.CELL, tuple(int(v) for v in np.ceil((hi - lo) / bench.CELL)))
    result["views"] = views
    result["views_dense_bytes"] = big.memory_bytes()
    for b in BRICKS:
        for rays in ("thin", "fat"):
            g = SparseEvidenceGrid(big, brick=b)
            for c, p in clouds:
                if rays == "thin":
                    g.insert_points(c, p)
                else:
                    d = np.linalg.norm(p - c, axis=1)  # depth ~ range for the figure's purpose
                    g.insert_rays(c, p, w, model.fb / d, model, rays="fat")
            tag = f"{rays}_{b}_views"
            result[f"bytes_per_observed_cell_{tag}"] = round(g.memory_bytes / g.observed_cells(), 3)
            result[f"sparse_bytes_{tag}"] = g.memory_bytes

    # the headline figures: thin rays, the chosen brick
    result["sparse_vs_dense"] = result[f"sparse_vs_dense_thin_{CHOSEN}"]
    result["sparse_vs_octomap"] = result[f"sparse_vs_octomap_thin_{CHOSEN}"]
    result["bytes_per_observed_cell"] = result[f"bytes_per_observed_cell_thin_{CHOSEN}"]
    result["grid"] = {"dims": list(spec.dims), "cell_size": spec.cell_size}
    return result
