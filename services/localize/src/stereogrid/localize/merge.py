"""Two robots' maps merged into one: their relative pose found by grid-to-grid registration in
global mode (no known start poses), refined, and the second map's evidence added into the first
map's frame.

    from stereogrid.localize.merge import MergeConfig, merge_maps
    result = merge_maps(map1, map2)        # SparseEvidenceGrid or EvidenceGrid, one cell size
    result.T_map1_map2, result.grid        # the relative pose, the merged map (map1's frame)

Each map is in its own robot's frame (its start pose is the identity), so nothing says where the
second lies in the first. The steps:

1. pooled maps: both maps' bricks pooled by `factor` cells (a power of two up to the brick) into
   a dense box around what they hold: a pooled cell takes its cells' largest evidence where that
   reaches the occupied threshold (a surface anywhere in it), else their smallest (free space);
2. global search: map1's pooled box becomes a MapPyramid, map2's pooled cells a LocalCloud
   (its occupied cells and a lattice of its free ones, cloud_from_grid), and localize's
   global_localize searches every heading and every position at which the cloud can overlap map1
   (map1's box grown by the cloud's reach), then refines the best candidates;
3. fine registration: map1 pooled by a smaller factor over the box map2 covers at the coarse pose
   (as fine as `fine_cells` allows, down to the maps' own cells), map2's cloud at that factor, and
   localize's register (a small 3-DoF window, then the 6-DoF refinement) from the coarse pose;
4. merge: a sparse grid in map1's frame over both maps' extents; map1's evidence and map2's,
   resampled at each target cell's centre (nearest source cell), are added with saturation at the
   int16 clamp (add_resampled).

Pure numpy in front of localize's and the grid's kernels; no bus.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stereogrid.geometry import GridSpec, check_rigid, invert
from stereogrid.grid import EVIDENCE_SCALE, EvidenceGrid
from stereogrid.grid.grid import INT16_LIMIT
from stereogrid.grid.sparse import SparseEvidenceGrid
from stereogrid.localize._merge_kernels import gather_resampled
from stereogrid.localize.cloud import OCCUPIED, LocalCloud, cloud_from_grid
from stereogrid.localize.pyramid import MapPyramid
from stereogrid.localize.search import (
    RefineConfig,
    Registration,
    SearchConfig,
    global_localize,
    register,
)

MAX_AXIS = 65535  # a GridSpec's cells on an axis


@dataclass(frozen=True)
class MergeConfig:
    """How two maps are registered and merged."""

    coarse_cell_m: float = 0.16  # cell of the global search (the maps' cell x a power of two)
    coarse_level: int = 1  # the global search's leaves: cells of coarse_cell_m x 2^coarse_level
    # The search's objective. Occupied samples only (max_free 0) and a light penalty for landing
    # in map1's free space (lam 0.1): two robots' maps overlap in part, so much of each map's free
    # space lies where the other saw nothing or, through range smear, a surface; with free
    # samples or lam 0.5 the true pose of the floor's seed-0 pair ranked below 300 others (its
    # occupied-only objective led the rest at lam 0.1). The refinement keeps localize's defaults.
    search_lam: float = 0.1
    fine_cells: int = 12_000_000  # largest pooled box of map1 for the fine registration
    occ_thresh: float = 0.7  # cells at or above this probability are occupied samples
    free_thresh: float = 0.3  # and at or below this free ones
    # Occupied samples of map2 within floor_band_m of the height floor_z_m (map2's frame) are left
    # out of the search's cloud: a floor says nothing about x, y and heading (None: keep them)
    floor_z_m: float | None = None
    floor_band_m: float = 0.2
    z_m: float = 0.0  # height of map2's origin in map1's frame (robots on one floor: 0)
    keep: int = 8  # coarse candidates refined by the global search
    max_occupied: int = 3000  # samples the searches use
    max_free: int = 0
    fine_window_cells: float = 2.0  # the fine search's window: this many coarse cells
    fine_window_deg: float = 2.0

    def validate(self) -> None:
        if not (math.isfinite(self.coarse_cell_m) and self.coarse_cell_m > 0):
            raise ValueError(f"coarse_cell_m must be a positive number of metres, got "
                             f"{self.coarse_cell_m!r}")  # fmt: skip
        if not (0 < self.free_thresh < 0.5 < self.occ_thresh < 1):
            raise ValueError(f"need 0 < free_thresh < 0.5 < occ_thresh < 1, got "
                             f"{self.free_thresh}, {self.occ_thresh}")  # fmt: skip
        if self.floor_z_m is not None and not math.isfinite(self.floor_z_m):
            raise ValueError(f"floor_z_m must be a finite height or None, got {self.floor_z_m!r}")
        if not (math.isfinite(self.floor_band_m) and self.floor_band_m > 0):
            raise ValueError(f"floor_band_m must be positive, got {self.floor_band_m!r}")
        if not math.isfinite(self.z_m):
            raise ValueError(f"z_m must be a finite height, got {self.z_m!r}")
        if self.fine_cells < 1000 or self.keep < 1 or self.max_occupied < 10 or self.max_free < 0:
            raise ValueError("fine_cells must be >= 1000, keep >= 1, max_occupied >= 10 and "
                             "max_free >= 0")  # fmt: skip
        if not (isinstance(self.coarse_level, int) and 0 <= self.coarse_level <= 4):
            raise ValueError(f"coarse_level must be an integer in 0..4, got {self.coarse_level!r}")
        if not (math.isfinite(self.search_lam) and 0 <= self.search_lam <= 10):
            raise ValueError(f"search_lam must lie in [0, 10], got {self.search_lam!r}")
        if not (self.fine_window_cells > 0 and 0 < self.fine_window_deg <= 30):
            raise ValueError("fine_window_cells must be > 0 and fine_window_deg in (0, 30]")


@dataclass
class RelativePose:
    """T_map1_map2 and how it was found."""

    T_map1_map2: np.ndarray
    score: float  # the fine registration's normalised score (coarse's where there is none)
    converged: bool
    coarse: Registration
    fine: Registration | None
    coarse_cell_m: float
    fine_cell_m: float
    timings_ms: dict = field(default_factory=dict)


@dataclass
class MergeResult:
    grid: SparseEvidenceGrid  # the merged map, in map1's frame
    T_map1_map2: np.ndarray
    relative: RelativePose | None  # None when the pose was given
    timings_ms: dict = field(default_factory=dict)


# ---------------------------------------------------------------- inputs


def _as_sparse(grid, name: str) -> SparseEvidenceGrid:
    if isinstance(grid, SparseEvidenceGrid):
        return grid
    if isinstance(grid, EvidenceGrid):
        return SparseEvidenceGrid.from_dense(grid)
    raise ValueError(f"{name} must be an EvidenceGrid or a SparseEvidenceGrid, got "
                     f"{type(grid).__name__}")  # fmt: skip


def _check_pair(map1, map2) -> tuple[SparseEvidenceGrid, SparseEvidenceGrid]:
    a, b = _as_sparse(map1, "map1"), _as_sparse(map2, "map2")
    if not math.isclose(a.spec.cell_size, b.spec.cell_size, rel_tol=1e-9):
        raise ValueError(f"the maps must share one cell size, got {a.spec.cell_size} m and "
                         f"{b.spec.cell_size} m")  # fmt: skip
    for name, g in (("map1", a), ("map2", b)):
        if g.n_bricks == 0 or g.counts()["occupied"] == 0:
            raise ValueError(f"{name} holds no occupied cells: there is nothing to register")
    return a, b


def _factor(cell: float, target: float, brick: int) -> int:
    """The power of two (1 .. brick) whose multiple of cell is nearest target."""
    f = 2 ** max(0, round(math.log2(max(target / cell, 1.0))))
    return int(min(f, brick))


# ---------------------------------------------------------------- pooling


def pooled(grid: SparseEvidenceGrid, factor: int, occ_units: int, box=None):
    """(GridSpec, int16 evidence) of the grid's bricks pooled by factor cells (a power of two that
    divides the brick) into one dense box around them, or around those of them that overlap the
    cell box (lo, hi) given. A pooled cell holds its cells' largest evidence where that reaches
    occ_units, else their smallest."""
    B = grid.brick
    if factor < 1 or B % factor:
        raise ValueError(f"pool factor must divide the brick of {B} cells, got {factor}")
    br = grid.bricks
    coords = br.coords()
    cells = br.cells()
    if box is not None:
        lo, hi = (np.asarray(v, dtype=np.int64) for v in box)
        keep = np.all((coords * B < hi) & (coords * B + B > lo), axis=1)
        coords, cells = coords[keep], cells[keep]
    if len(coords) == 0:
        raise ValueError("no evidence in the box to pool")
    b = B // factor
    n = len(coords)
    v = cells.reshape(n, b, factor, b, factor, b, factor)
    mx = v.max(axis=(2, 4, 6))
    mn = v.min(axis=(2, 4, 6))
    pooled_cells = np.where(mx >= occ_units, mx, mn).astype(np.int16)
    c0 = coords.min(axis=0)
    nb = coords.max(axis=0) - c0 + 1
    dense = np.zeros((nb[0], nb[1], nb[2], b, b, b), np.int16)
    rel = coords - c0
    dense[rel[:, 0], rel[:, 1], rel[:, 2]] = pooled_cells
    dense = dense.transpose(0, 3, 1, 4, 2, 5).reshape(nb[0] * b, nb[1] * b, nb[2] * b)
    cell = grid.spec.cell_size * factor
    origin = np.asarray(grid.spec.origin) + c0 * B * grid.spec.cell_size
    return GridSpec(
        tuple(float(x) for x in origin), float(cell), tuple(int(d) for d in dense.shape)
    ), dense


def _cloud(spec: GridSpec, evidence: np.ndarray, cfg: MergeConfig, floor: bool) -> LocalCloud:
    cloud = cloud_from_grid(spec, evidence, occ_thresh=cfg.occ_thresh, free_thresh=cfg.free_thresh)
    if floor and cfg.floor_z_m is not None:
        z = cloud.points[:, 2]
        keep = (cloud.kinds != OCCUPIED) | (np.abs(z - cfg.floor_z_m) > cfg.floor_band_m)
        cloud = LocalCloud(cloud.points[keep], cloud.kinds[keep], cloud.weights[keep])
    if cloud.n_occupied == 0:
        raise ValueError("map2 has no occupied cells above the floor band to register with")
    return cloud


def _units(p: float) -> int:
    return round(math.log(p / (1 - p)) * EVIDENCE_SCALE)


# ---------------------------------------------------------------- the relative pose


def relative_pose(map1, map2, config: MergeConfig | None = None) -> RelativePose:
    """T_map1_map2 (map2's frame in map1's) by the global search and the fine registration."""
    cfg = config or MergeConfig()
    cfg.validate()
    a, b = _check_pair(map1, map2)
    occ_u = _units(cfg.occ_thresh)
    cell = a.spec.cell_size
    t0 = time.perf_counter()
    f = _factor(cell, cfg.coarse_cell_m, min(a.brick, b.brick))
    spec1, ev1 = pooled(a, f, occ_u)
    spec2, ev2 = pooled(b, f, occ_u)
    pyr = MapPyramid(spec1, ev1)
    cloud = _cloud(spec2, ev2, cfg, floor=True)
    reach = float(np.hypot(cloud.points[:, 0], cloud.points[:, 1]).max())
    size = np.asarray(spec1.size_m)
    window = float(max(size[0], size[1])) / 2 + reach
    search = SearchConfig(lam=cfg.search_lam, max_occupied=cfg.max_occupied,
                          max_free=cfg.max_free)  # fmt: skip
    refine = RefineConfig()
    coarse = global_localize(pyr, cloud, z=cfg.z_m, coarse_level=cfg.coarse_level, keep=cfg.keep,
                             search=search, refine=refine, window_m=window)  # fmt: skip
    t1 = time.perf_counter()
    T = coarse.pose
    fine = None
    f2 = f
    # the finest factor whose box of map1 (over map2's bricks at the coarse pose) fits fine_cells
    corners = _brick_box_corners(b)
    pts = corners @ T[:3, :3].T + T[:3, 3]
    lo = np.floor((pts.min(axis=0) - 0.5 - np.asarray(a.spec.origin)) / cell).astype(np.int64)
    hi = np.ceil((pts.max(axis=0) + 0.5 - np.asarray(a.spec.origin)) / cell).astype(np.int64)
    c1 = a.bricks.coords()  # only map1's bricks in that box are pooled
    lo = np.maximum(lo, c1.min(axis=0) * a.brick)
    hi = np.minimum(hi, (c1.max(axis=0) + 1) * a.brick)
    while f2 > 1 and np.prod(np.maximum(hi - lo, 1) / (f2 // 2)) <= cfg.fine_cells:
        f2 //= 2
    if f2 < f:
        try:
            spec1f, ev1f = pooled(a, f2, occ_u, box=(lo, hi))
        except ValueError:
            spec1f = None
        if spec1f is not None:
            spec2f, ev2f = pooled(b, f2, occ_u)
            pyr_f = MapPyramid(spec1f, ev1f)
            cloud_f = _cloud(spec2f, ev2f, cfg, floor=True)
            fine = register(
                pyr_f, cloud_f, T, window_m=cfg.fine_window_cells * spec1.cell_size,
                window_deg=cfg.fine_window_deg, search=search, refine=refine,
            )  # fmt: skip
    t2 = time.perf_counter()
    use_fine = fine is not None and fine.converged
    best = fine if use_fine else coarse
    return RelativePose(
        T_map1_map2=best.pose.copy(), score=float(best.score), converged=bool(best.converged),
        coarse=coarse, fine=fine, coarse_cell_m=spec1.cell_size,
        fine_cell_m=cell * f2 if use_fine else spec1.cell_size,
        timings_ms={"coarse": (t1 - t0) * 1e3, "fine": (t2 - t1) * 1e3},
    )  # fmt: skip


def _brick_box_corners(grid: SparseEvidenceGrid) -> np.ndarray:
    """(8, 3) corners (the grid's frame) of the box around the grid's bricks."""
    c = grid.bricks.coords()
    B = grid.brick
    lo = np.asarray(grid.spec.origin) + c.min(axis=0) * B * grid.spec.cell_size
    hi = np.asarray(grid.spec.origin) + (c.max(axis=0) + 1) * B * grid.spec.cell_size
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                     for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # fmt: skip


# ---------------------------------------------------------------- resampling


def add_resampled(target, source, T_target_source, *, chunk_bricks: int = 256) -> int:
    """Add source's evidence into target (a SparseEvidenceGrid or an EvidenceGrid) at the pose
    T_target_source: every target cell whose centre falls in a source cell (nearest, no
    interpolation) gains that cell's evidence, the sum saturated at the target's clamp. Returns
    the number of target cells that received nonzero evidence."""
    T = check_rigid(T_target_source, "T_target_source")
    if not isinstance(target, (SparseEvidenceGrid, EvidenceGrid)):
        raise ValueError(f"target must be an EvidenceGrid or a SparseEvidenceGrid, got "
                         f"{type(target).__name__}")  # fmt: skip
    src = _as_sparse(source, "source")
    if src.n_bricks == 0:
        return 0
    ts, ss = target.spec, src.spec
    Bt = target.brick if isinstance(target, SparseEvidenceGrid) else 16
    dims_t = np.asarray(ts.dims)
    # the target bricks that the source's bricks reach
    Bs = src.brick
    c = src.bricks.coords()
    corner = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64)
    w = np.asarray(ss.origin) + (c[:, None, :] + corner[None]) * Bs * ss.cell_size  # (n, 8, 3)
    wt = w @ T[:3, :3].T + T[:3, 3]
    u = (wt - np.asarray(ts.origin)) / ts.cell_size
    # cells whose centre (i + 0.5) lies in a source brick's box
    lo = np.clip(np.ceil(u.min(axis=1) - 0.5 - 1e-7).astype(np.int64), 0, dims_t)
    hi = np.clip(np.floor(u.max(axis=1) - 0.5 + 1e-7).astype(np.int64) + 1, 0, dims_t)
    ok = np.all(hi > lo, axis=1)
    blo, bhi = lo[ok] // Bt, (hi[ok] - 1) // Bt + 1
    keys = []
    for a0, a1 in zip(blo, bhi, strict=True):
        g = np.mgrid[a0[0] : a1[0], a0[1] : a1[1], a0[2] : a1[2]].reshape(3, -1).T
        keys.append(g)
    if not keys:
        return 0
    tb = np.unique(np.concatenate(keys), axis=0)
    R, t = _cell_map(ts, ss, T)
    lo_c, hi_c = target.clamp
    st = src.bricks.store
    dims_s = np.asarray(ss.dims, dtype=np.int64)
    changed = 0
    for s in range(0, len(tb), chunk_bricks):
        part = np.ascontiguousarray(tb[s : s + chunk_bricks], dtype=np.int64)
        add = np.empty((len(part), Bt**3), np.int16)
        gather_resampled(part, Bt, R, t, dims_t.astype(np.int64), st.pool, st.keys, st.vals,
                         src.bricks.shift, dims_s, add)  # fmt: skip
        has = add.any(axis=1)
        if not has.any():
            continue
        part, add = part[has], add[has].astype(np.int32)
        changed += int(np.count_nonzero(add))
        _add_into(target, part, add, Bt, lo_c, hi_c)
    return changed


def resample_reference(target_spec: GridSpec, source, T_target_source) -> np.ndarray:
    """What add_resampled adds, cell by cell in plain numpy: the dense (target dims) evidence of
    the source cell holding each target cell's centre, the same arithmetic as the kernel (the
    tests' reference for it)."""
    src = _as_sparse(source, "source")
    R, t = _cell_map(target_spec, src.spec, check_rigid(T_target_source, "T_target_source"))
    x, y, z = (a.reshape(-1) + 0.5 for a in np.indices(target_spec.dims))
    q = np.stack([np.floor(R[r, 0] * x + R[r, 1] * y + R[r, 2] * z + t[r]) for r in range(3)], 1)
    inside = np.all((q >= 0) & (q < np.asarray(src.spec.dims)), axis=1)
    out = np.zeros(len(q), np.int16)
    out[inside] = src.cell_units(q[inside].astype(np.int64))
    return out.reshape(target_spec.dims)


def _cell_map(ts: GridSpec, ss: GridSpec, T: np.ndarray):
    """(R, t) taking target cell units to source cell units under T_target_source."""
    T_st = invert(T)
    R = np.ascontiguousarray(T_st[:3, :3] * (ts.cell_size / ss.cell_size))
    t = np.ascontiguousarray(
        (T_st[:3, :3] @ np.asarray(ts.origin) + T_st[:3, 3] - np.asarray(ss.origin)) / ss.cell_size
    )
    return R, t


def _add_into(target, part, add, Bt, lo_c, hi_c) -> None:
    if isinstance(target, SparseEvidenceGrid):
        target.add_bricks(part, add)
        return
    local = np.stack(np.meshgrid(*(np.arange(Bt),) * 3, indexing="ij"), -1).reshape(-1, 3)
    dims_t = np.asarray(target.spec.dims)
    cc = (part[:, None, :] * Bt + local[None]).reshape(-1, 3)
    a = add.reshape(-1)
    m = (a != 0) & np.all(cc < dims_t, axis=1)
    cc, a = cc[m], a[m]
    d = target.data
    d[cc[:, 0], cc[:, 1], cc[:, 2]] = np.clip(
        d[cc[:, 0], cc[:, 1], cc[:, 2]].astype(np.int32) + a, lo_c, hi_c
    ).astype(np.int16)


# ---------------------------------------------------------------- the merge


def merged_spec(map1: SparseEvidenceGrid, map2: SparseEvidenceGrid, T_map1_map2) -> GridSpec:
    """map1's grid grown (by whole bricks, so map1's cells keep their indices' alignment) to hold
    map2's bricks at T_map1_map2."""
    s1 = map1.spec
    cell = s1.cell_size
    B = map1.brick
    pts = _brick_box_corners(map2) @ T_map1_map2[:3, :3].T + T_map1_map2[:3, 3]
    lo = np.minimum(np.asarray(s1.min_corner), pts.min(axis=0))
    hi = np.maximum(np.asarray(s1.max_corner), pts.max(axis=0))
    below = np.ceil((np.asarray(s1.origin) - lo) / (cell * B) - 1e-9).astype(np.int64)
    origin = np.asarray(s1.origin) - below * B * cell
    dims = np.ceil((hi - origin) / cell - 1e-9).astype(np.int64)
    if (dims > MAX_AXIS).any():
        raise ValueError(f"the merged map would need {tuple(dims)} cells, more than {MAX_AXIS} "
                         "on an axis: the maps cannot be merged at this cell size")  # fmt: skip
    return GridSpec(tuple(float(v) for v in origin), cell, tuple(int(d) for d in dims))


def merge_maps(map1, map2, T_map1_map2=None, config: MergeConfig | None = None) -> MergeResult:
    """The merged map in map1's frame: map1's evidence plus map2's at T_map1_map2 (found by
    relative_pose when not given), saturated at int16."""
    a, b = _check_pair(map1, map2)
    t0 = time.perf_counter()
    rel = None
    if T_map1_map2 is None:
        rel = relative_pose(a, b, config)
        T = rel.T_map1_map2
    else:
        T = check_rigid(T_map1_map2, "T_map1_map2")
    t1 = time.perf_counter()
    spec = merged_spec(a, b, T)
    out = SparseEvidenceGrid(spec, clamp=(-INT16_LIMIT, INT16_LIMIT), brick=a.brick)
    shift = np.eye(4)
    add_resampled(out, a, shift)
    add_resampled(out, b, T)
    t2 = time.perf_counter()
    return MergeResult(grid=out, T_map1_map2=T.copy(), relative=rel,
                       timings_ms={"register": (t1 - t0) * 1e3, "resample": (t2 - t1) * 1e3})  # fmt: skip
