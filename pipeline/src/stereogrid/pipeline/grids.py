"""Which grid a run maps into: `--grid SPEC`.

auto                     from the source: a sim scene's bounds (longest side / auto_cells),
                         a dataset's poses (bounding box + margin, dataset_cell_m cells)
NAME                     one of stereogrid.grid.EXAMPLES, or "office" / "office_report"
CELL                     a cell size in metres over the automatic extent, e.g. 0.05
x0,y0,z0:CELL:nx,ny,nz   explicit: corner of cell (0, 0, 0), cell size, cells per axis
"""

from __future__ import annotations

import math

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.grid import EXAMPLES

MAX_CELLS = 64_000_000  # 128 MiB of int16 evidence
MAX_AXIS = 1024

NAMED = {
    # The synthetic office (its 6 x 6 x 2 m bounds): 4.7 cm cells, and the report's 2.34 cm.
    "office": GridSpec((0.0, 0.0, 0.0), 6.0 / 128, (128, 128, 43)),
    "office_report": GridSpec((0.0, 0.0, 0.0), 6.0 / 256, (256, 256, 86)),
    **EXAMPLES,
}


class GridSpecError(ValueError):
    """A --grid value that does not parse or gives an unusable grid."""


def _check(spec: GridSpec, where: str) -> GridSpec:
    if spec.n_cells > MAX_CELLS or max(spec.dims) > MAX_AXIS:
        raise GridSpecError(
            f"{where}: {spec.describe()} is too large (at most {MAX_CELLS:,} cells, "
            f"{MAX_AXIS} per axis)"
        )
    return spec


def _snap(lo: np.ndarray, hi: np.ndarray, cell: float) -> GridSpec:
    """The grid of `cell` cells covering [lo, hi], its origin on a multiple of the cell size (so
    that octree peers with the same resolution share the cell boundaries)."""
    a = np.floor(np.asarray(lo, dtype=np.float64) / cell) * cell
    b = np.ceil(np.asarray(hi, dtype=np.float64) / cell) * cell
    dims = tuple(max(1, round(float(d))) for d in (b - a) / cell)
    return GridSpec(tuple(float(v) for v in a), float(cell), dims)


def auto_extent(source, config) -> tuple[np.ndarray, np.ndarray, float]:
    """(lo, hi, default cell size) of the region a source's map should cover."""
    scene = getattr(source, "scene", None)
    bounds = None if scene is None else getattr(scene, "bounds", None)
    if bounds is not None:
        lo, hi = np.asarray(bounds[0], dtype=np.float64), np.asarray(bounds[1], dtype=np.float64)
        return lo, hi, float(np.max(hi - lo)) / config.auto_cells
    poses = [] if config.poses == "none" else _poses(source)
    if config.poses == "none" or not poses:
        # the rig frame (x forward, y left, z up): the stereo depth range in front of the rig
        d = min(config.stereo.depth_max_m, config.model.max_range_m)
        lo = np.array([0.0, -d / 2, -d / 4])
        return lo, lo + np.array([d, d, d / 2]), d / config.auto_cells
    if not poses:
        raise GridSpecError(
            f"{getattr(source, 'name', 'source')} has no poses and no scene bounds: "
            "give the grid explicitly (--grid x0,y0,z0:CELL:nx,ny,nz)"
        )
    t = np.array([T[:3, 3] for T in poses])
    m = config.dataset_margin_m
    lo = t.min(axis=0) - np.array([m, m, 3.0])
    hi = t.max(axis=0) + np.array([m, m, 4.0])
    return lo, hi, float(config.dataset_cell_m)


def _poses(source) -> list[np.ndarray]:
    for name in ("poses_odometry", "poses"):
        poses = getattr(source, name, None)
        if poses:
            return [np.asarray(T) for T in poses]
    out = []
    for i in range(len(source)):
        pair = source[i]
        T = pair.T_world_rig if pair.T_world_rig is not None else pair.T_world_rig_truth
        if T is None:
            return []
        out.append(np.asarray(T))
    return out


def parse_grid(text: str, source=None, config=None) -> GridSpec:
    """The GridSpec for a --grid value (source and config are needed for 'auto' and a bare cell)."""
    text = (text or "auto").strip()
    where = f"--grid {text!r}"
    if text in NAMED:
        return NAMED[text]
    if ":" in text:
        parts = text.split(":")
        try:
            origin = tuple(float(v) for v in parts[0].split(","))
            cell = float(parts[1])
            dims = tuple(int(v) for v in parts[2].split(","))
        except (ValueError, IndexError):
            raise GridSpecError(f"{where}: expected x0,y0,z0:CELL:nx,ny,nz") from None
        if len(parts) != 3 or len(origin) != 3 or len(dims) != 3:
            raise GridSpecError(f"{where}: expected x0,y0,z0:CELL:nx,ny,nz")
        try:
            return _check(GridSpec(origin, cell, dims), where)
        except ValueError as exc:
            raise GridSpecError(f"{where}: {exc}") from None
    cell = None
    if text != "auto":
        try:
            cell = float(text)
        except ValueError:
            names = ", ".join(["auto", *NAMED])
            raise GridSpecError(
                f"{where}: not a grid name ({names}), a cell size or x0,y0,z0:CELL:nx,ny,nz"
            ) from None
        if not (math.isfinite(cell) and cell > 0):
            raise GridSpecError(f"{where}: the cell size must be a positive number of metres")
    if source is None or config is None:
        raise GridSpecError(f"{where}: needs the source to size the grid")
    lo, hi, default_cell = auto_extent(source, config)
    return _check(_snap(lo, hi, cell or default_cell), where)
