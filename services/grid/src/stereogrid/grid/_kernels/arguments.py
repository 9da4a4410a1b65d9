"""The ray kernels' structured arguments: named tuples of arrays and scalars (numba passes them
as records, so a kernel reads its fields by name instead of taking 20 positional arguments).

Build them with cells(), point_rays(), model_rays() and fat_tables(): those fix each scalar's
type, so that every caller gets the same compiled specialisation."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

NO_MARK = np.zeros(1, dtype=np.uint8)  # no forgetting: nothing to mark


class Cells(NamedTuple):
    """The grid a kernel updates and how a cell's update goes (cells.add_cell)."""

    grid: np.ndarray  # (nx, ny, nz) int16, C-contiguous: saturating log-odds
    # With forgetting: (nx, ny, nz) uint8, the stamp of the sensing that last touched each cell;
    # without: NO_MARK (one element, never read).
    mark: np.ndarray
    lo: np.int32  # the clamp
    hi: np.int32
    keep: np.int64  # forgetting's keep factor, /65536 (65536: keep all)
    stamp: np.int64  # this sensing's stamp (1-255; 0 without forgetting)


class PointRays(NamedTuple):
    """Plain thin rays g0 -> g1 in cell units: a miss along, a hit at the end."""

    g0s: np.ndarray  # (N, 3) origins, or (1, 3): one origin for every ray
    g1s: np.ndarray  # (N, 3) endpoints
    hit_ok: np.ndarray  # (N,) bool: whether the endpoint's cell may get the hit
    miss: np.int32
    hit: np.int32


class ModelRays(NamedTuple):
    """Sensor-model rays in cell units, with each ray's row of the model tables (grid.RayPlan)."""

    g0s: np.ndarray  # (M, 3) origins
    g1s: np.ndarray  # (M, 3) ends: g0s + dirs * lengths
    dirs: np.ndarray  # (M, 3) unit directions
    lengths: np.ndarray  # (M,) the stretched pattern's length, cells
    level: np.ndarray  # (M,) int64 probability level (the tables' first index)
    row_start: np.ndarray  # (M,) int64 first d bin of the ray's row
    row_len: np.ndarray  # (M,) int64 d bins in the row
    kd: np.ndarray  # (M,) d bins per cell
    kr: np.ndarray  # (M,) r bins per cell
    r_ray: np.ndarray  # (M,) the ray's largest beam radius, cells


class FatTables(NamedTuple):
    """The sensor model's (level, d, r) table and its per-bin summaries (model.ModelTables)."""

    table: np.ndarray  # (levels, d bins, r bins) int16 evidence
    nr_prof: np.ndarray  # (d bins,) int32 r bins with evidence at each d bin
    r_prefix: np.ndarray  # (d bins,) int32 running max of nr_prof along a row
    prof_sq: np.ndarray  # (d bins,) float64 nr_prof squared
    flat_value: np.ndarray  # (levels, d bins) int16 the value of an r-constant bin
    run_end: np.ndarray  # (d bins,) int64 the last bin of each bin's r-constant run (-1: none)


def cells(grid, mark=NO_MARK, lo=-32767, hi=32767, keep=65536, stamp=0) -> Cells:
    return Cells(grid, mark, np.int32(lo), np.int32(hi), np.int64(keep), np.int64(stamp))


def point_rays(g0s, g1s, hit_ok, miss, hit) -> PointRays:
    return PointRays(g0s, g1s, hit_ok, np.int32(miss), np.int32(hit))


def model_rays(plan) -> ModelRays:
    """The kernels' record of a grid.RayPlan."""
    g1s = plan.g0 + plan.dirs * plan.lengths[:, None]
    return ModelRays(
        plan.g0, g1s, plan.dirs, plan.lengths, plan.level, plan.row_start, plan.row_len,
        plan.kd, plan.kr, plan.r_ray,
    )  # fmt: skip


def fat_tables(t) -> FatTables:
    """The kernels' record of a model.ModelTables."""
    return FatTables(t.fat, t.nr_prof, t.r_prefix, t.prof_sq, t.flat_value, t.run_end)
