"""`stereogrid bench window`: the robot's rolling window against a plain sparse grid on a long route.

The route is a synthetic corridor (no rendering): a closed square of `length_m` (4 legs), a
camera `CAMERA_HEIGHT_M` above the floor every `step_m`, each pose throwing `rays` plain thin rays
(insert_points) over a 60 x 25 degree field ahead to the corridor's walls (1.6 m either side), its
floor and its ceiling (2.6 m), cut at `MAX_RANGE_M`. The same rays go into a WindowedEvidenceGrid
(following the camera) and into a SparseEvidenceGrid of the same GridSpec. Every `sample_every`
poses both grids' resident bytes (memory_bytes: the bricks in use and the hash table) and bricks
are sampled; growth = (mean of the last quarter's samples) / (mean of the first quarter's) - 1
(the first quarter includes the window filling from empty: growth_after_first_quarter compares
the last quarter with the second). The base's map (a SparseEvidenceGrid adding every hand-off)
is compared with the plain grid cell for cell (base_cells_differing; only cells at the clamp,
plain_cells_saturated, can differ, as saturating additions do not commute).
The windowed figure adds the hand-offs not yet taken (none: they are taken after every pose, and
their bytes are reported as handoff_bytes_max). rays/s: each grid's inserts alone (the window's
follow and hand-off included in its own).
"""

from __future__ import annotations

import math
import time

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.sparse import SparseEvidenceGrid
from stereogrid.grid.window import WindowedEvidenceGrid

CAMERA_HEIGHT_M = 1.2
HALF_WIDTH_M = 1.6
CEILING_M = 2.6
MAX_RANGE_M = 6.0
PAD_M = 8.0  # grid beyond the route on every side


def corridor_route(length_m: float, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(positions (N, 3), headings (N,)) along a closed square corridor of length_m, starting
    at the origin heading +x and turning left at each corner."""
    side = length_m / 4
    n_leg = max(1, round(side / step_m))
    pos, head = [], []
    corner = np.zeros(2)
    for leg in range(4):
        a = leg * math.pi / 2
        d = np.array([math.cos(a), math.sin(a)])
        for s in range(n_leg):
            xy = corner + d * (s * side / n_leg)
            pos.append([xy[0], xy[1], CAMERA_HEIGHT_M])
            head.append(a)
        corner = corner + d * side
    return np.array(pos), np.array(head)


def corridor_rays(
    position, heading: float, n: int, rng, max_range: float = MAX_RANGE_M
) -> np.ndarray:
    """Endpoints (n, 3) of rays from position over the corridor's walls, floor and ceiling,
    cut at max_range."""
    az = rng.uniform(-math.radians(30), math.radians(30), n)
    el = rng.uniform(-math.radians(20), math.radians(5), n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    t = np.full(n, float(max_range))
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, bound in ((1, HALF_WIDTH_M), (1, -HALF_WIDTH_M),
                            (2, -CAMERA_HEIGHT_M), (2, CEILING_M - CAMERA_HEIGHT_M)):  # fmt: skip
            ti = bound / d[:, axis]
            t = np.where((ti > 0) & (ti < t), ti, t)
    local = d * t[:, None]
    c, s = math.cos(heading), math.sin(heading)
    world = np.empty_like(local)
    world[:, 0] = c * local[:, 0] - s * local[:, 1]
    world[:, 1] = s * local[:, 0] + c * local[:, 1]
    world[:, 2] = local[:, 2]
    return world + np.asarray(position)


def route_spec(positions: np.ndarray, cell_size: float) -> GridSpec:
    lo = positions.min(axis=0) - PAD_M
    hi = positions.max(axis=0) + PAD_M
    lo[2], hi[2] = -0.1, CEILING_M + 0.3
    dims = tuple(int(v) for v in np.ceil((hi - lo) / cell_size))
    return GridSpec(tuple(lo), cell_size, dims)


def compare(a: SparseEvidenceGrid, b: SparseEvidenceGrid) -> tuple[int, int]:
    """(cells whose evidence differs between two sparse grids of one spec, cells of b at its
    clamp)."""
    ca, _ = a._cells_where(lambda v: v != 0)
    cb, ub = b._cells_where(lambda v: v != 0)
    _, ny, nz = a.spec.dims
    lin = np.union1d(
        (ca[:, 0] * ny + ca[:, 1]) * nz + ca[:, 2], (cb[:, 0] * ny + cb[:, 1]) * nz + cb[:, 2]
    )
    cells = np.stack([lin // (ny * nz), (lin // nz) % ny, lin % nz], 1).astype(np.int64)
    with a._lock, b._lock:
        differing = int(np.count_nonzero(a._gather(cells) != b._gather(cells)))
    saturated = int(np.count_nonzero((ub <= b.clamp[0]) | (ub >= b.clamp[1])))
    return differing, saturated


def _quarters(samples: list[float]) -> tuple[float, float]:
    q = max(1, len(samples) // 4)
    return float(np.mean(samples[:q])), float(np.mean(samples[-q:]))


def _by_quarter(samples: list[float]) -> list[int]:
    return [round(float(np.mean(q))) for q in np.array_split(np.asarray(samples, float), 4)]


def _quarter_max(samples: list[float]) -> float:
    q = max(1, len(samples) // 4)
    return max(samples[-q:]) / max(samples[:q])


def run(
    length_m: float = 200.0,
    *,
    step_m: float = 0.25,
    rays: int = 2000,
    cell_size: float = 0.05,
    size_m=(20.0, 20.0, 3.0),
    margin_m: float = 6.0,
    brick: int = 16,
    sample_every: int = 10,
    seed: int = 0,
) -> dict:
    if not (length_m >= 20 and 0 < step_m <= length_m / 8 and rays >= 10 and cell_size > 0):
        raise ValueError(
            f"bench window needs length >= 20 m, 0 < step <= length / 8, rays >= 10 and a "
            f"positive cell size; got {length_m}, {step_m}, {rays}, {cell_size}"
        )
    if sample_every < 1:
        raise ValueError(f"bench window needs sample_every >= 1, got {sample_every}")
    positions, headings = corridor_route(length_m, step_m)
    spec = route_spec(positions, cell_size)
    window = WindowedEvidenceGrid(spec, size_m=size_m, margin_m=margin_m, brick=brick,
                                  centre=positions[0])  # fmt: skip
    plain = SparseEvidenceGrid(spec, brick=brick)
    base = SparseEvidenceGrid(spec, brick=brick)  # the base's map: every hand-off added
    # compile on a scratch pair before the clock starts
    scratch_spec = GridSpec((0, 0, 0), cell_size, (64, 64, 64))
    for g in (WindowedEvidenceGrid(scratch_spec, size_m=(3.2, 3.2, 3.2), margin_m=0.0,
                                   brick=brick), SparseEvidenceGrid(scratch_spec, brick=brick)):  # fmt: skip
        g.insert_points((0.5, 0.5, 0.5), [[2.0, 2.1, 1.9]])
    rng = np.random.default_rng(seed)
    t_window = t_plain = 0.0
    w_bytes, w_bricks, p_bytes, p_bricks = [], [], [], []
    handoff_bytes_max = 0
    total_rays = 0
    t_base = 0.0
    for i, (pos, head) in enumerate(zip(positions, headings, strict=True)):
        ends = corridor_rays(pos, head, rays, rng)
        t0 = time.perf_counter()
        window.follow(pos)
        window.insert_points(pos, ends)
        blocks = window.take_handoff()
        t1 = time.perf_counter()
        plain.insert_points(pos, ends)
        t2 = time.perf_counter()
        t_window += t1 - t0
        t_plain += t2 - t1
        total_rays += len(ends)
        handoff_bytes_max = max(handoff_bytes_max, sum(b.nbytes for _, b in blocks))
        t3 = time.perf_counter()
        for offset, block in blocks:
            base.add_block(offset, block)
        t_base += time.perf_counter() - t3
        if i % sample_every == 0:
            w_bytes.append(window.memory_bytes)
            w_bricks.append(window.n_bricks)
            p_bytes.append(plain.memory_bytes)
            p_bricks.append(plain.n_bricks)
    for offset, block in window.handoff_all():
        base.add_block(offset, block)
    differing, saturated = compare(base, plain)
    wf, wl = _quarters(w_bytes)
    pf, pl = _quarters(p_bytes)
    return {
        "route_m": round(float(length_m), 1),
        "poses": len(positions),
        "rays": total_rays,
        "cell_size_m": cell_size,
        "brick": brick,
        "window_size_m": [float(v) for v in size_m],
        "window_bricks": [int(v) for v in window.extent],
        "margin_m": margin_m,
        "grid_dims": list(spec.dims),
        "samples": len(w_bytes),
        "recentres": window.recentres,
        "bricks_max": int(max(w_bricks)),
        "bytes_max": int(max(w_bytes)),
        "bytes_first_quarter": round(wf),
        "bytes_last_quarter": round(wl),
        "growth": round(wl / wf - 1, 4),
        # the same of each quarter's largest sample (the route's start fills an empty window)
        "growth_of_max": round(_quarter_max(w_bytes) - 1, 4),
        "bytes_by_quarter": _by_quarter(w_bytes),
        # last quarter against the second: the route's first quarter begins with an empty window
        "growth_after_first_quarter": round(
            _by_quarter(w_bytes)[3] / _by_quarter(w_bytes)[1] - 1, 4
        ),
        "allocated_bytes": window.allocated_bytes,
        "handoff_bytes_max": handoff_bytes_max,
        "handed_off_bricks": window.handed_off_bricks,
        "clipped_cells": window.clipped_cells,
        "plain_bricks_max": int(max(p_bricks)),
        "plain_bytes_first_quarter": round(pf),
        "plain_bytes_last_quarter": round(pl),
        "plain_growth": round(pl / pf - 1, 4),
        "plain_growth_of_max": round(_quarter_max(p_bytes) - 1, 4),
        "plain_bytes_by_quarter": _by_quarter(p_bytes),
        "plain_growth_after_first_quarter": round(
            _by_quarter(p_bytes)[3] / _by_quarter(p_bytes)[1] - 1, 4
        ),
        "plain_bytes_end": plain.memory_bytes,
        # the base's map of every hand-off against the plain grid, cell by cell: equal but
        # where a cell saturated (the clamp's additions do not commute) or a ray was clipped
        "base_cells": base.observed_cells(),
        "base_cells_differing": differing,
        "plain_cells_saturated": saturated,
        "base_add_cells_per_s": round(base.observed_cells() / t_base) if t_base else 0,
        "window_rays_per_s": round(total_rays / t_window),
        "plain_rays_per_s": round(total_rays / t_plain),
        "window_vs_plain": round(t_plain / t_window, 3),
    }
