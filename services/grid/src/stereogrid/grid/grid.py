"""EvidenceGrid: a dense 3D evidence grid of saturating integer log-odds.

Scale: a cell holds ``round(log_odds * EVIDENCE_SCALE)`` as int16 with ``EVIDENCE_SCALE = 256`` per
nat, where log_odds = ln(p / (1 - p)); 0 = no evidence (p = 1/2). Additions saturate at the clamp
(by default the int16 range, +-32767, i.e. +-128 nats); a tighter clamp keeps a map responsive.
Evidence is added per ray in ray order, so a cell's result is the same whatever the thread count.

Forgetting (off by default here, on in the live node): each sensing first trims a proportion of the
old evidence of the cells it touches, cells it does not touch decay at another rate, and old
evidence can be blurred spatially every few sensings.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid._kernels import arguments, decay, fat, kernel_path, thin
from stereogrid.grid._kernels.plan import plan_rays
from stereogrid.grid._kernels.traverse import traverse_one
from stereogrid.grid.model import EVIDENCE_SCALE, SensorModel, log_odds_to_units
from stereogrid.grid.persist import read_grid, save_grid

INT16_LIMIT = 32767


@dataclass
class Forgetting:
    """How old evidence fades. Fractions are per sensing, in [0, 1)."""

    enabled: bool = False
    per_sensing: float = 0.1  # trimmed from touched cells' old evidence before each sensing adds
    unsensed: float = 0.0  # trimmed from every other cell after each sensing
    blur: float = 0.0  # weight toward the 6-neighbour mean, in [0, 1]
    blur_every: int = 0  # blur old evidence every this many sensings (0 = never)

    def validate(self) -> None:
        for name in ("per_sensing", "unsensed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ValueError(f"forgetting.{name} must lie in [0, 1), got {v!r}")
        if not (math.isfinite(self.blur) and 0.0 <= self.blur <= 1.0):
            raise ValueError(f"forgetting.blur must lie in [0, 1], got {self.blur!r}")
        if self.blur_every < 0:
            raise ValueError(f"forgetting.blur_every must be >= 0, got {self.blur_every!r}")

    @staticmethod
    def keep(fraction: float) -> int:
        """The kernels' fixed-point keep factor: round((1 - fraction) * 65536)."""
        return round((1.0 - fraction) * 65536)


@dataclass(frozen=True)
class Thresholds:
    """When a cell counts as occupied (p >= occupied) or free (p <= free): the classification
    behind counts, exports, the node's views and the map scores."""

    occupied: float = 0.7
    free: float = 0.3

    def __post_init__(self) -> None:
        if not (0.0 < self.free < self.occupied < 1.0):
            raise ValueError(
                f"thresholds: need 0 < free < occupied < 1, got free {self.free!r}, "
                f"occupied {self.occupied!r}"
            )


@dataclass
class InsertStats:
    rays: int = 0  # rays thrown
    skipped: int = 0  # hypotheses or rays left out (zero weight, no evidence, out of range)
    cell_updates: int = 0


def model_ray_inputs(origins, endpoints, weights, disparities, model, rays: str):
    """(origins, endpoints, weights, disparities) of insert_rays, validated: ValueError says what
    is wrong. One origin (3,) stands for every ray."""
    if rays not in ("fat", "thin"):
        raise ValueError(f"rays must be 'fat' or 'thin', got {rays!r}")
    if not isinstance(model, SensorModel):
        raise ValueError(f"model must be a SensorModel, got {type(model).__name__}")
    p = _points("endpoints", endpoints)
    n = len(p)
    o = np.asarray(origins, dtype=np.float64)
    o = _points("origins", np.broadcast_to(o, p.shape) if o.shape == (3,) else o, n)
    w = _vector("weights", weights, n)
    disp = _vector("disparities", disparities, n)
    if ((w < 0) | (w > 1)).any():
        raise ValueError("weights must lie in [0, 1]")
    if (disp <= 0).any():
        raise ValueError(f"disparities must be positive, {int((disp <= 0).sum())} of {n} are not")
    return o, p, w, disp


def _points(name: str, value, n: int | None = None) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array of points, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows, expected {n}")
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a).all(axis=1)).sum())
        raise ValueError(f"{name}: {bad} of {a.shape[0]} points hold NaN or infinite values")
    return a


def _point(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be three finite numbers, got {value!r}")
    return a


def _vector(name: str, value, n: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name} must be a ({n},) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: {int((~np.isfinite(a)).sum())} values are NaN or infinite")
    return a


# Rays sampled for the slab split (the split only moves work between threads).
SLAB_SAMPLE = 8192
# A thin ray entering a slab restarts its traversal there: about this many cell steps' time.
# (On the bench clouds 30-60 balance two threads best, 1.4-1.5x one thread. A fat ray's restart
# is small beside its many cells: none is counted.)
THIN_RESTART_CELLS = 45.0


def slab_cuts(
    nx: int, g0: np.ndarray, g1: np.ndarray, threads: int, restart_cells: float = 0.0
) -> list[tuple[int, int]]:
    """Slabs [a, b) of the first axis, one per thread, of about equal work for rays g0 -> g1
    (cell units): the cells each ray visits, spread evenly over the columns it spans, and
    restart_cells more for each ray entering a slab from the one before it (a slab's traversal
    of a ray restarts where the ray comes in). The split only affects speed: every cell gets its
    updates in ray order whatever the slabs."""
    if threads <= 1 or nx < 2 or len(g1) == 0:
        return [(0, nx)]
    stride = max(1, len(g1) // SLAB_SAMPLE)
    a = np.asarray(g0)[::stride]
    b = np.asarray(g1)[::stride]
    cells = np.abs(b - a).sum(axis=1) + 1.0  # a ray's cell count (one step per crossing)
    ca = np.clip(np.floor(a[:, 0]), 0, nx - 1).astype(np.int64)
    cb = np.clip(np.floor(b[:, 0]), 0, nx - 1).astype(np.int64)
    lo, hi = np.minimum(ca, cb), np.maximum(ca, cb)
    density = cells / (hi - lo + 1)
    starts = np.bincount(lo, density, nx + 1) - np.bincount(hi + 1, density, nx + 1)
    below = np.concatenate([[0.0], np.cumsum(np.cumsum(starts)[:nx])])  # work of columns [0, c)

    def crossing(m: np.ndarray) -> np.ndarray:
        """Rays m crossing each plane x = c (c = 0..nx), between columns c - 1 and c."""
        inside = np.cumsum(np.bincount(lo[m], None, nx + 1) - np.bincount(hi[m], None, nx + 1))
        return np.concatenate([[0.0], inside[:nx]])

    # a ray going up restarts in the slab above the plane it crosses, one going down below it
    up = cb > ca
    cross_up = restart_cells * crossing(up)
    cross_dn = restart_cells * crossing(~up)
    cols = np.arange(nx + 1)

    def partition(limit: float) -> list[int] | None:
        """Greedy cuts whose slabs each take at most `limit` work, or None (more slabs needed)."""
        cuts = [0]
        while True:
            start = cuts[-1]
            if below[nx] - below[start] + cross_up[start] <= limit:
                return cuts
            if len(cuts) == threads:
                return None
            work = below - below[start] + cross_up[start] + cross_dn  # of the slab [start, c)
            ok = np.nonzero((cols > start) & (cols < nx) & (work <= limit))[0]
            if len(ok) == 0:
                return None
            cuts.append(int(ok[-1]))

    # the smallest limit the greedy split meets (bisection): the most loaded slab as light as it
    # can be
    low, high = 0.0, below[nx] + (cross_up.max() + cross_dn.max()) * threads
    for _ in range(30):
        mid = 0.5 * (low + high)
        if partition(mid) is None:
            low = mid
        else:
            high = mid
    cuts = [*partition(high), nx]
    return [(a_, b_) for a_, b_ in itertools.pairwise(cuts) if b_ > a_]


class EvidenceGrid:
    def __init__(
        self,
        spec: GridSpec,
        *,
        clamp: tuple[int, int] = (-INT16_LIMIT, INT16_LIMIT),
        forgetting: Forgetting | None = None,
        hit_log_odds: float = 0.85,
        miss_log_odds: float = -0.4,
    ):
        if not isinstance(spec, GridSpec):
            raise ValueError(f"spec must be a GridSpec, got {type(spec).__name__}")
        lo, hi = int(clamp[0]), int(clamp[1])
        if not (-INT16_LIMIT <= lo <= 0 <= hi <= INT16_LIMIT):
            raise ValueError(f"clamp must satisfy -32767 <= lo <= 0 <= hi <= 32767, got {clamp}")
        self.spec = spec
        self.clamp = (lo, hi)
        self.forgetting = forgetting or Forgetting()
        self.forgetting.validate()
        self.hit = log_odds_to_units(hit_log_odds)
        self.miss = log_odds_to_units(miss_log_odds)
        self.data = np.full(spec.dims, 0, dtype=np.int16)  # touched now, not mid-insert
        self.updates = 0  # sensings folded in
        self.last_stamp_ns = 0  # capture stamp of the newest evidence folded in (0 = unknown)
        self._mark: np.ndarray | None = None
        self._stamp = 0
        self._open: tuple[np.ndarray, int, int] | None = None  # a sensing begun by begin_sensing
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0
        self._lock = threading.RLock()

    # ------------------------------------------------------------ basics
    scale = EVIDENCE_SCALE

    @property
    def memory_bytes(self) -> int:
        """Bytes held per grid: the int16 evidence, plus one byte per cell while forgetting."""
        extra = self._mark.nbytes if self._mark is not None else 0
        return int(self.data.nbytes + extra)

    def copy(self) -> EvidenceGrid:
        g = EvidenceGrid(
            self.spec, clamp=self.clamp, forgetting=Forgetting(**vars(self.forgetting))
        )
        g.hit, g.miss = self.hit, self.miss
        g.data = self.data.copy()
        g.updates = self.updates
        g.last_stamp_ns = self.last_stamp_ns
        return g

    def clear(self) -> None:
        with self._lock:
            self.data.fill(0)
            self.updates = 0
            self.last_stamp_ns = 0

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):  # pragma: no cover - best effort
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    # ------------------------------------------------------------ threads
    def _run_slabs(self, threads: int, bounds: list[tuple[int, int]], fn) -> int:
        if threads == 1 or len(bounds) == 1:
            return sum(fn(lo, hi) for lo, hi in bounds)
        if self._pool is None or self._pool_size != threads:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self._pool = ThreadPoolExecutor(threads, thread_name_prefix="grid")
            self._pool_size = threads
        return sum(f.result() for f in [self._pool.submit(fn, lo, hi) for lo, hi in bounds])

    @staticmethod
    def _threads(threads: int) -> int:
        if not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        return int(threads)

    # ------------------------------------------------------------ sensing bookkeeping
    def _begin_sensing(self) -> tuple[np.ndarray, int, int]:
        f = self.forgetting
        if not f.enabled or (f.per_sensing == 0.0 and f.unsensed == 0.0):
            return arguments.NO_MARK, 65536, 0
        if self._mark is None:
            self._mark = np.zeros(self.spec.dims, dtype=np.uint8)
        self._stamp += 1
        if self._stamp > 255:
            self._mark.fill(0)
            self._stamp = 1
        return self._mark, Forgetting.keep(f.per_sensing), self._stamp

    def begin_sensing(self) -> None:
        """Open one sensing for several inserts (a pair's evidence in parts): until
        end_sensing, each insert adds to it instead of being a sensing of its own. Forgetting
        trims a cell's old evidence on its first touch in the sensing and decays the untouched
        cells once, at the end; so the parts of a pair, in order, give the grid one whole insert
        gives."""
        with self._lock:
            if self._open is not None:
                raise RuntimeError("a sensing is already open; end it first")
            self._open = self._begin_sensing()

    def end_sensing(self, *, threads: int = 1) -> None:
        """Close the sensing begin_sensing opened (the unsensed decay and the blur run now)."""
        threads = self._threads(threads)
        with self._lock:
            if self._open is None:
                raise RuntimeError("no sensing is open")
            self._open = None
            self._end_sensing(threads)

    @property
    def sensing_open(self) -> bool:
        return self._open is not None

    @contextmanager
    def sensing(self, *, threads: int = 1) -> Iterator[EvidenceGrid]:
        """`with grid.sensing(): grid.insert_stereo(...); grid.insert_stereo(...)`: one sensing."""
        self.begin_sensing()
        try:
            yield self
        finally:
            self.end_sensing(threads=threads)

    def _sensing_state(self) -> tuple[tuple[np.ndarray, int, int], bool]:
        """(mark, keep, stamp) for an insert, and whether the insert is a sensing of its own."""
        if self._open is not None:
            return self._open, False
        return self._begin_sensing(), True

    def _even_slabs(self, threads: int) -> list[tuple[int, int]]:
        nx = self.spec.dims[0]
        step = -(-nx // max(1, threads))
        return [(a, min(a + step, nx)) for a in range(0, nx, step)]

    def _end_sensing(self, threads: int) -> None:
        f = self.forgetting
        self.updates += 1
        if not f.enabled:
            return
        bounds = self._even_slabs(threads)
        if f.unsensed > 0.0:
            keep = Forgetting.keep(f.unsensed)
            if self._mark is None:
                self._run_slabs(
                    threads, bounds, lambda lo, hi: decay.decay_all(self.data, keep, lo, hi) or 0
                )
            else:
                mark, stamp = self._mark, self._stamp
                self._run_slabs(
                    threads,
                    bounds,
                    lambda lo, hi: decay.decay_unmarked(self.data, mark, stamp, keep, lo, hi),
                )
        if f.blur > 0.0 and f.blur_every > 0 and self.updates % f.blur_every == 0:
            self.blur(f.blur, threads=threads)

    # ------------------------------------------------------------ rays
    def insert_points(
        self,
        origin,
        endpoints,
        *,
        max_range: float | None = None,
        threads: int = 1,
    ) -> InsertStats:
        """Plain thin rays from one origin (the OctoMap insertPointCloud path): every cell a ray
        crosses before its endpoint gets the miss evidence, the endpoint's cell the hit (rays
        longer than max_range are cut there and get no hit). All of a call's misses are added
        before its hits, so the result does not depend on the order of the endpoints, and a cell
        that is both crossed and hit ends as occupied as the clamp allows (OctoMap lets occupied
        win too). One call = one sensing (or part of the one begin_sensing opened)."""
        threads = self._threads(threads)
        o = _point("origin", origin)
        p = _points("endpoints", endpoints)
        hit_ok = np.ones(len(p), dtype=np.bool_)
        if max_range is not None:
            if not (math.isfinite(max_range) and max_range > 0):
                raise ValueError(f"max_range must be a positive number, got {max_range!r}")
            v = p - o
            dist = np.linalg.norm(v, axis=1)
            far = dist > max_range
            if far.any():
                p = p.copy()
                p[far] = o + v[far] * (max_range / dist[far])[:, None]
                hit_ok[far] = False
        g0_one = np.ascontiguousarray(self.spec.to_cell_units(o[None]))  # (1, 3): every ray's
        g0 = np.broadcast_to(g0_one, p.shape)  # for the slab split
        g1 = np.ascontiguousarray(self.spec.to_cell_units(p))
        with self._lock:
            (mark, keep, stamp), own = self._sensing_state()
            cells = arguments.cells(self.data, mark, *self.clamp, keep, stamp)
            rays = arguments.point_rays(g0_one, g1, hit_ok, self.miss, self.hit)
            bounds = slab_cuts(self.spec.dims[0], g0, g1, threads, THIN_RESTART_CELLS)
            kernel = thin.POINTS[kernel_path()]

            def run(x_lo, x_hi):
                return kernel(cells, rays, x_lo, x_hi)

            n = self._run_slabs(threads, bounds, run) if len(p) else 0
            if own:
                self._end_sensing(threads)
        return InsertStats(rays=len(p), skipped=0, cell_updates=int(n))

    def insert_stereo(
        self,
        left_origin,
        right_origin,
        endpoints,
        weights,
        disparities,
        model: SensorModel,
        *,
        rays: str = "fat",
        threads: int = 1,
    ) -> InsertStats:
        """One stereo pair: two evidence rays per hypothesis, one from each camera centre to its
        endpoint, shaped by the model's pattern for its disparity and weighted by its weight
        (one of the model's probability-scaled copies). One call = one sensing (or part of the
        one begin_sensing opened). The rays go hypothesis by hypothesis, left camera's first, so
        that a pair's evidence in parts, in order, adds to each cell in the same order as whole."""
        lo_o = _point("left_origin", left_origin)
        ro_o = _point("right_origin", right_origin)
        p = _points("endpoints", endpoints)
        n = len(p)
        w = _vector("weights", weights, n)
        d = _vector("disparities", disparities, n)
        origins = np.empty((2 * n, 3))
        origins[0::2] = lo_o
        origins[1::2] = ro_o
        return self.insert_rays(
            origins, np.repeat(p, 2, axis=0), np.repeat(w, 2), np.repeat(d, 2),
            model, rays=rays, threads=threads,
        )  # fmt: skip

    def insert_rays(
        self,
        origins,
        endpoints,
        weights,
        disparities,
        model: SensorModel,
        *,
        rays: str = "fat",
        threads: int = 1,
    ) -> InsertStats:
        """Sensor-model rays, one per row: origin (N, 3) or one (3,) -> endpoint. One sensing (or
        part of the one begin_sensing opened)."""
        threads = self._threads(threads)
        o, p, w, disp = model_ray_inputs(origins, endpoints, weights, disparities, model, rays)
        plan = plan_model_rays(self.spec, model, o, p, w, disp)
        t = plan.tables
        count = len(plan.g0)
        model_rays = arguments.model_rays(plan)
        with self._lock:
            (mark, keep, stamp), own = self._sensing_state()
            cells = arguments.cells(self.data, mark, *self.clamp, keep, stamp)
            restart = THIN_RESTART_CELLS if rays == "thin" else 0.0
            bounds = slab_cuts(self.spec.dims[0], model_rays.g0s, model_rays.g1s, threads, restart)
            if rays == "thin":
                thin_kernel = thin.MODEL[kernel_path()]

                def run(x_lo, x_hi):
                    return thin_kernel(cells, model_rays, t.thin, x_lo, x_hi)

            else:
                fat_kernel = fat.FAT[kernel_path()]
                tables = arguments.fat_tables(t)

                def run(x_lo, x_hi):
                    return fat_kernel(cells, model_rays, tables, x_lo, x_hi)

            total = self._run_slabs(threads, bounds, run) if count else 0
            if own:
                self._end_sensing(threads)
        return InsertStats(rays=count, skipped=len(p) - count, cell_updates=int(total))

    # ------------------------------------------------------------ forgetting by hand
    def decay(self, fraction: float, *, threads: int = 1) -> None:
        """Trim a proportion of every cell's evidence (rounded toward zero)."""
        if not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"decay fraction must lie in [0, 1], got {fraction!r}")
        keep = Forgetting.keep(fraction)
        with self._lock:
            if keep <= 0:
                self.data.fill(0)
                return
            threads = self._threads(threads)
            self._run_slabs(
                threads,
                self._even_slabs(threads),
                lambda lo, hi: decay.decay_all(self.data, keep, lo, hi) or 0,
            )

    def blur(self, weight: float, *, threads: int = 1) -> None:
        """Blend every cell toward the mean of its six face neighbours by `weight` in [0, 1]."""
        if not (math.isfinite(weight) and 0.0 <= weight <= 1.0):
            raise ValueError(f"blur weight must lie in [0, 1], got {weight!r}")
        w = round(weight * 65536)
        with self._lock:
            src = self.data.copy()
            threads = self._threads(threads)
            self._run_slabs(
                threads,
                self._even_slabs(threads),
                lambda lo, hi: decay.blur6(src, self.data, w, lo, hi) or 0,
            )

    # ------------------------------------------------------------ queries
    @property
    def log_odds(self) -> np.ndarray:
        return self.data.astype(np.float32) / np.float32(EVIDENCE_SCALE)

    @staticmethod
    def units_to_probability(units: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-np.asarray(units, dtype=np.float64) / EVIDENCE_SCALE))

    @staticmethod
    def probability_to_units(p: float) -> float:
        if not (0.0 < p < 1.0):
            raise ValueError(f"probability threshold must lie in (0, 1), got {p!r}")
        return math.log(p / (1.0 - p)) * EVIDENCE_SCALE

    def cell_probability(self, cells) -> np.ndarray:
        """Occupancy probability of integer cells (N, 3); 0.5 for cells outside the grid."""
        c = np.asarray(cells, dtype=np.int64)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"cells must be an (N, 3) integer array, got shape {c.shape}")
        inside = self.spec.contains_cell(c)
        units = np.zeros(len(c), dtype=np.int32)
        ci = c[inside]
        units[inside] = self.data[ci[:, 0], ci[:, 1], ci[:, 2]]
        return self.units_to_probability(units)

    def probability(self, points) -> np.ndarray:
        """Occupancy probability at world points (N, 3); 0.5 (unknown) outside the grid."""
        p = _points("points", points)
        return self.cell_probability(self.spec.world_to_cell(p))

    def classify(
        self, occ_thresh: float = Thresholds.occupied, free_thresh: float = Thresholds.free
    ) -> np.ndarray:
        """int8 per cell: 1 occupied (p >= occ_thresh), -1 free (p <= free_thresh), 0 unknown."""
        Thresholds(occ_thresh, free_thresh)  # checks 0 < free < occupied < 1
        occ_u = self.probability_to_units(occ_thresh)
        free_u = self.probability_to_units(free_thresh)
        out = np.zeros(self.spec.dims, dtype=np.int8)
        out[self.data >= occ_u] = 1
        out[self.data <= free_u] = -1
        return out

    def counts(
        self, occ_thresh: float = Thresholds.occupied, free_thresh: float = Thresholds.free
    ) -> dict[str, int]:
        c = self.classify(occ_thresh, free_thresh)
        occ = int((c == 1).sum())
        free = int((c == -1).sum())
        return {"occupied": occ, "free": free, "unknown": int(c.size - occ - free)}

    def region_cells(self, min_corner, max_corner) -> tuple[tuple[int, int, int], np.ndarray]:
        """(offset, evidence copy) of the cells overlapping the world box [min, max]."""
        with self._lock:
            return self._region_cells(min_corner, max_corner)

    def _region_cells(self, min_corner, max_corner):
        lo = _point("min_corner", min_corner)
        hi = _point("max_corner", max_corner)
        if (hi < lo).any():
            raise ValueError(f"region max corner {hi} is below its min corner {lo}")
        a = np.clip(self.spec.world_to_cell(lo[None])[0], 0, np.array(self.spec.dims))
        b = np.clip(
            np.ceil(self.spec.to_cell_units(hi[None])[0]).astype(np.int64),
            0,
            np.array(self.spec.dims),
        )
        b = np.maximum(a, b)
        view = self.data[a[0] : b[0], a[1] : b[1], a[2] : b[2]].copy()
        return (int(a[0]), int(a[1]), int(a[2])), view

    def region(self, min_corner, max_corner) -> tuple[GridSpec, np.ndarray]:
        """The sub-grid (its own GridSpec, evidence copy) covering the world box."""
        offset, view = self.region_cells(min_corner, max_corner)
        origin = np.asarray(self.spec.origin) + np.asarray(offset) * self.spec.cell_size
        dims = tuple(max(1, s) for s in view.shape)
        return GridSpec(tuple(origin), self.spec.cell_size, dims), view

    def slice(self, axis: int, index: int) -> np.ndarray:
        """Evidence of one plane of cells perpendicular to axis (0 x, 1 y, 2 z) at index."""
        if axis not in (0, 1, 2):
            raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
        n = self.spec.dims[axis]
        if not (0 <= int(index) < n):
            raise ValueError(f"slice index {index} is outside 0..{n - 1} on axis {axis}")
        return np.take(self.data, int(index), axis=axis).copy()

    def occupied_cells(
        self, occ_thresh: float = Thresholds.occupied
    ) -> tuple[np.ndarray, np.ndarray]:
        """(cells (M, 3), evidence units (M,)) of cells at or above the occupied threshold."""
        idx = np.argwhere(self.data >= self.probability_to_units(occ_thresh))
        return idx, self.data[idx[:, 0], idx[:, 1], idx[:, 2]]

    # ------------------------------------------------------------ persistence
    def save(self, path, *, keep_previous: bool = False) -> None:
        save_grid(self, path, keep_previous=keep_previous)

    @classmethod
    def load(cls, path, **kwargs) -> EvidenceGrid:
        """The grid saved at path; CheckpointError when it is missing, damaged or foreign."""
        header, spec, data = read_grid(path)
        clamp = tuple(int(v) for v in header.get("clamp", (-32767, 32767)))
        grid = cls(spec, clamp=kwargs.pop("clamp", clamp), **kwargs)
        grid.data = data
        grid.updates = int(header.get("updates", 0))
        grid.last_stamp_ns = int(header.get("last_stamp_ns", 0))
        return grid


def load_grid(path, **kwargs) -> EvidenceGrid:
    """The grid saved at path (EvidenceGrid.load)."""
    return EvidenceGrid.load(path, **kwargs)


# ---------------------------------------------------------------- ray planning


@dataclass
class RayPlan:
    """Validated model rays in cell units, with each ray's row of the model tables."""

    tables: object
    g0: np.ndarray  # (M, 3) origins, cell units
    dirs: np.ndarray  # (M, 3) unit directions
    lengths: np.ndarray  # (M,) cells: the stretched pattern length
    row_start: np.ndarray
    row_len: np.ndarray
    kd: np.ndarray  # d bins per cell (1 / stretch)
    kr: np.ndarray  # r bins per cell (r_bins_per_cell / stretch)
    r_ray: np.ndarray  # largest beam radius of the ray, cells
    level: np.ndarray  # (M,) probability level (index into the tables' first axis)


def plan_model_rays(
    spec: GridSpec,
    model: SensorModel,
    origins: np.ndarray,
    endpoints: np.ndarray,
    weights: np.ndarray,
    disparities: np.ndarray,
) -> RayPlan:
    """Which pattern, stretch and length each model ray gets; rays with no evidence are dropped."""
    t = model.tables(spec.cell_size)
    g0, dirs, lengths, row_start, row_len, kd, kr, r_ray, level = plan_rays(
        origins, endpoints, weights, disparities, model.levels, t.max_disparity,
        t.nominal_range_m, t.row_start, t.row_len, t.r_prefix, float(t.r_bins_per_cell),
        np.asarray(spec.origin, dtype=np.float64), float(spec.cell_size),
    )  # fmt: skip
    return RayPlan(
        tables=t, g0=g0, dirs=dirs, lengths=lengths, row_start=row_start, row_len=row_len,
        kd=kd, kr=kr, r_ray=r_ray, level=level,
    )  # fmt: skip


def traverse(spec: GridSpec, origin, endpoint) -> np.ndarray:
    """The cells (K, 3) a thin ray from origin to endpoint (world) visits, in order."""
    o = spec.to_cell_units(_point("origin", origin)[None])[0]
    p = spec.to_cell_units(_point("endpoint", endpoint)[None])[0]
    bound = int(np.abs(np.floor(p) - np.floor(o)).sum()) + 4 + sum(spec.dims)
    out = np.zeros((min(bound, 3 * sum(spec.dims) + 4), 3), dtype=np.int64)
    n = traverse_one(o, p, spec.dims[0], spec.dims[1], spec.dims[2], out)
    return out[:n].copy()
