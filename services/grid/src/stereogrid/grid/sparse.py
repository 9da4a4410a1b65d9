"""SparseEvidenceGrid: the evidence grid in bricks, allocated where rays put evidence.

The grid covers the same GridSpec as a dense EvidenceGrid (origin, cell size, dims: rays are
clipped to it exactly as there), but stores only bricks of B^3 int16 cells (B = 16 by default, or
8) that some ray has written, in one pool found through a hash of brick coordinates
(_kernels.bricks). The evidence scale, the sensor model, thin and fat rays, forgetting, the
queries and the exports are the dense grid's, and so is the evidence: on the same calls both
grids hold the same int16 value in every cell (a cell of no brick reads 0).

What differs: memory follows the cells observed, not the box (2 bytes a cell of an allocated
brick, plus 8 + 8 + 8 + 1 bytes a brick for the hash, its slot's key and dirty flag; with
forgetting 1 more byte a cell); whole-grid reads (classify, log_odds, data) build a dense array
and so cost the box's memory: for big grids use counts, occupied_cells, region_cells and the
dirty blocks. One thread does the rays (the threads argument is accepted and checked, for the
dense grid's signature).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid import persist
from stereogrid.grid._kernels import arguments, bricks
from stereogrid.grid._kernels.plan import ORDER_MIN, ORIGIN, ray_order
from stereogrid.grid.grid import (
    INT16_LIMIT,
    EvidenceGrid,
    Forgetting,
    InsertStats,
    Thresholds,
    _point,
    _points,
    _vector,
    model_ray_inputs,
    plan_model_rays,
)
from stereogrid.grid.model import EVIDENCE_SCALE, SensorModel, log_odds_to_units
from stereogrid.grid.persist import CheckpointError, decode_grid, write_atomic

BRICKS = (8, 16)
SPARSE_FORMAT = "stereogrid.grid.sparse"


class Bricks:
    """The brick store: the kernels' Store record and its growth (pool x1.5, table x2)."""

    def __init__(self, brick: int, forgetting: bool, capacity: int = 64):
        self.brick = brick
        self.shift = brick.bit_length() - 1
        self.b3 = brick**3
        self.forgetting = forgetting
        cap = max(1, capacity)
        size = 1 << max(4, (2 * cap - 1).bit_length())
        self.store = bricks.Store(
            np.zeros(cap * self.b3, np.int16),
            np.zeros((cap, self.b3) if forgetting else 1, np.uint8),
            np.zeros(cap, np.int64),
            np.zeros(cap, np.uint8),
            np.full(size, bricks.EMPTY, np.int64),
            np.zeros(size, np.int64),
            np.array([0, self.shift, 0], np.int64),
        )

    @property
    def n(self) -> int:
        return int(self.store.meta[0])

    @property
    def capacity(self) -> int:
        return self.store.slot_keys.size

    def reserve(self, extra: int) -> None:
        """Room for extra more bricks in the pool and the table."""
        st = self.store
        n = self.n
        need = n + max(0, int(extra))
        pool, mark, slot_keys, dirty = st.pool, st.mark, st.slot_keys, st.dirty
        if need > self.capacity:
            cap = max(need, int(self.capacity * 1.5) + 1)
            pool = np.zeros(cap * self.b3, np.int16)
            pool[: n * self.b3] = st.pool[: n * self.b3]
            if self.forgetting:
                mark = np.zeros((cap, self.b3), np.uint8)
                mark[:n] = st.mark[:n]
            slot_keys = np.zeros(cap, np.int64)
            slot_keys[:n] = st.slot_keys[:n]
            dirty = np.zeros(cap, np.uint8)
            dirty[:n] = st.dirty[:n]
        keys, vals = st.keys, st.vals
        if 2 * need > keys.size:
            size = keys.size
            while 2 * need > size:
                size *= 2
            keys = np.full(size, bricks.EMPTY, np.int64)
            vals = np.zeros(size, np.int64)
            bricks.rehash(slot_keys, n, keys, vals)
        self.store = bricks.Store(pool, mark, slot_keys, dirty, keys, vals, st.meta)

    def grow(self) -> None:
        """Room for what a kernel that stopped asked for (store.meta[2]), and then some."""
        self.reserve(max(int(self.store.meta[2]), 64, self.capacity // 2))

    def remove(self, slots: np.ndarray) -> None:
        """Free the bricks of slots: the others move down to the pool's front in their order,
        the freed room is zeroed (a brick is allocated zeroed) and the table is rebuilt."""
        st = self.store
        n = self.n
        gone = np.zeros(n, dtype=bool)
        gone[np.asarray(slots, dtype=np.int64)] = True
        kept = np.nonzero(~gone)[0]
        k = len(kept)
        if k == n:
            return
        cells = st.pool[: n * self.b3].reshape(n, self.b3)
        cells[:k] = cells[kept]  # fancy indexing copies first: moving down is safe
        st.pool[k * self.b3 : n * self.b3] = 0
        if self.forgetting:
            st.mark[:k] = st.mark[kept]
            st.mark[k:n] = 0
        st.slot_keys[:k] = st.slot_keys[kept]
        st.dirty[:k] = st.dirty[kept]
        st.dirty[k:n] = 0
        st.keys.fill(bricks.EMPTY)
        bricks.rehash(st.slot_keys, k, st.keys, st.vals)
        st.meta[0] = k

    def clear(self) -> None:
        st = self.store
        st.pool.fill(0)
        st.mark.fill(0)
        st.dirty.fill(0)
        st.keys.fill(bricks.EMPTY)
        st.meta[0] = 0

    def copy(self) -> Bricks:
        b = Bricks.__new__(Bricks)
        b.brick, b.shift, b.b3, b.forgetting = self.brick, self.shift, self.b3, self.forgetting
        b.store = bricks.Store(*(a.copy() for a in self.store))
        return b

    def coords(self, slots: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) brick coordinates of slots (default: every brick in use)."""
        keys = self.store.slot_keys[: self.n] if slots is None else self.store.slot_keys[slots]
        m = (1 << bricks.KEY_BITS) - 1
        return np.stack([(keys >> 42) & m, (keys >> 21) & m, keys & m], 1)

    def cells(self) -> np.ndarray:
        """(n, B, B, B) view of the bricks in use."""
        n, b = self.n, self.brick
        return self.store.pool[: n * self.b3].reshape(n, b, b, b)

    def nbytes(self, capacity: bool = False) -> int:
        """Bytes of the bricks in use (capacity: of the arrays as allocated) and the table."""
        st = self.store
        count = self.capacity if capacity else self.n
        per_brick = self.b3 * (2 + (1 if self.forgetting else 0)) + 8 + 1  # cells, key, dirty
        return int(count * per_brick + st.keys.nbytes + st.vals.nbytes)


class SparseEvidenceGrid:
    """The evidence grid of `spec` in bricks of brick^3 cells (8 or 16); EvidenceGrid's API."""

    scale = EVIDENCE_SCALE
    units_to_probability = staticmethod(EvidenceGrid.units_to_probability)
    probability_to_units = staticmethod(EvidenceGrid.probability_to_units)
    kind = "sparse"

    def __init__(
        self,
        spec: GridSpec,
        *,
        clamp: tuple[int, int] = (-INT16_LIMIT, INT16_LIMIT),
        forgetting: Forgetting | None = None,
        hit_log_odds: float = 0.85,
        miss_log_odds: float = -0.4,
        brick: int = 16,
    ):
        if not isinstance(spec, GridSpec):
            raise ValueError(f"spec must be a GridSpec, got {type(spec).__name__}")
        if brick not in BRICKS:
            raise ValueError(f"brick must be one of {BRICKS} cells, got {brick!r}")
        lo, hi = int(clamp[0]), int(clamp[1])
        if not (-INT16_LIMIT <= lo <= 0 <= hi <= INT16_LIMIT):
            raise ValueError(f"clamp must satisfy -32767 <= lo <= 0 <= hi <= 32767, got {clamp}")
        self.spec = spec
        self.clamp = (lo, hi)
        self.forgetting = forgetting or Forgetting()
        self.forgetting.validate()
        self.hit = log_odds_to_units(hit_log_odds)
        self.miss = log_odds_to_units(miss_log_odds)
        self.brick = brick
        self.bricks = Bricks(brick, self._marks_needed())
        self.updates = 0
        self.last_stamp_ns = 0
        self._stamp = 0
        self._open: tuple[int, int] | None = None  # (keep, stamp) of a sensing begun
        self._lock = threading.RLock()

    # ------------------------------------------------------------ basics
    def _marks_needed(self) -> bool:
        f = self.forgetting
        return bool(f.enabled and (f.per_sensing > 0.0 or f.unsensed > 0.0))

    @property
    def dims(self) -> np.ndarray:
        return np.array(self.spec.dims, dtype=np.int64)

    @property
    def n_bricks(self) -> int:
        return self.bricks.n

    @property
    def memory_bytes(self) -> int:
        """Bytes held: the bricks in use (cells, and marks while forgetting), the hash table."""
        return self.bricks.nbytes()

    @property
    def allocated_bytes(self) -> int:
        """Bytes of the arrays as allocated (the pool grows ahead of use, by half at a time)."""
        return self.bricks.nbytes(capacity=True)

    def observed_cells(self) -> int:
        """Cells holding evidence (nonzero)."""
        return int(np.count_nonzero(self.bricks.store.pool[: self.bricks.n * self.bricks.b3]))

    def copy(self) -> SparseEvidenceGrid:
        g = SparseEvidenceGrid(
            self.spec, clamp=self.clamp, forgetting=Forgetting(**vars(self.forgetting)),
            brick=self.brick,
        )  # fmt: skip
        g.hit, g.miss = self.hit, self.miss
        g.bricks = self.bricks.copy()
        g.updates, g.last_stamp_ns, g._stamp = self.updates, self.last_stamp_ns, self._stamp
        return g

    def clear(self) -> None:
        with self._lock:
            self.bricks.clear()
            self.updates = 0
            self.last_stamp_ns = 0

    def close(self) -> None:
        """Nothing to release (the dense grid's thread pool has no counterpart here)."""

    @staticmethod
    def _threads(threads: int) -> int:
        return EvidenceGrid._threads(threads)

    # ------------------------------------------------------------ sensing bookkeeping
    def _begin_sensing(self) -> tuple[int, int]:
        if not self._marks_needed():
            return 65536, 0
        if not self.bricks.forgetting:  # forgetting switched on after construction
            b = self.bricks
            b.forgetting = True
            st = b.store
            b.store = st._replace(mark=np.zeros((b.capacity, b.b3), np.uint8))
        self._stamp += 1
        if self._stamp > 255:
            self.bricks.store.mark.fill(0)
            self._stamp = 1
        return Forgetting.keep(self.forgetting.per_sensing), self._stamp

    def begin_sensing(self) -> None:
        """As EvidenceGrid.begin_sensing: the inserts until end_sensing are one sensing."""
        with self._lock:
            if self._open is not None:
                raise RuntimeError("a sensing is already open; end it first")
            self._open = self._begin_sensing()

    def end_sensing(self, *, threads: int = 1) -> None:
        threads = self._threads(threads)
        with self._lock:
            if self._open is None:
                raise RuntimeError("no sensing is open")
            self._open = None
            self._end_sensing()

    @property
    def sensing_open(self) -> bool:
        return self._open is not None

    @contextmanager
    def sensing(self, *, threads: int = 1) -> Iterator[SparseEvidenceGrid]:
        self.begin_sensing()
        try:
            yield self
        finally:
            self.end_sensing(threads=threads)

    def _sensing_state(self) -> tuple[tuple[int, int], bool]:
        if self._open is not None:
            return self._open, False
        return self._begin_sensing(), True

    def _end_sensing(self) -> None:
        f = self.forgetting
        self.updates += 1
        if not f.enabled:
            return
        if f.unsensed > 0.0:
            st, b = self.bricks.store, self.bricks
            marked = b.forgetting and self._stamp > 0
            bricks.decay_bricks(
                st.pool, st.mark.reshape(-1), st.dirty, b.n, b.shift, Forgetting.keep(f.unsensed),
                self._stamp, marked,
            )  # fmt: skip
        if f.blur > 0.0 and f.blur_every > 0 and self.updates % f.blur_every == 0:
            self.blur(f.blur)

    def _update(self, keep: int, stamp: int) -> bricks.Update:
        return bricks.update(*self.clamp, keep, stamp)

    # ------------------------------------------------------------ rays
    def insert_points(
        self, origin, endpoints, *, max_range: float | None = None, threads: int = 1
    ) -> InsertStats:
        """As EvidenceGrid.insert_points (misses along, the hit at the end, every miss of a call
        before its hits)."""
        self._threads(threads)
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
        g0 = np.ascontiguousarray(self.spec.to_cell_units(o[None]))
        g1 = np.ascontiguousarray(self.spec.to_cell_units(p))
        with self._lock:
            (keep, stamp), own = self._sensing_state()
            n = 0
            if len(p):
                rays = arguments.point_rays(g0, g1, hit_ok, self.miss, self.hit)
                order = ray_order(g0, g1) if len(p) >= ORDER_MIN else np.arange(len(p))
                hits = np.empty(len(p), np.int64)
                counters = np.zeros(2, np.int64)
                self._run_points(keep, stamp, rays, order, hits, counters)
                n = int(counters[0])
            if own:
                self._end_sensing()
        return InsertStats(rays=len(p), skipped=0, cell_updates=n)

    def _run_points(self, keep, stamp, rays, order, hits, counters) -> None:
        upd = self._update(keep, stamp)
        dims = self.dims
        q = 0
        while True:
            q = bricks.points(self.bricks.store, upd, rays, dims, order, q, hits, counters)
            if q >= len(order):
                return
            self.bricks.grow()

    def insert_stereo(
        self, left_origin, right_origin, endpoints, weights, disparities, model: SensorModel,
        *, rays: str = "fat", threads: int = 1,
    ) -> InsertStats:  # fmt: skip
        """As EvidenceGrid.insert_stereo: two rays per hypothesis, left camera's first."""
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
        self, origins, endpoints, weights, disparities, model: SensorModel,
        *, rays: str = "fat", threads: int = 1,
    ) -> InsertStats:  # fmt: skip
        """As EvidenceGrid.insert_rays: sensor-model rays, one per row."""
        self._threads(threads)
        o, p, w, disp = model_ray_inputs(origins, endpoints, weights, disparities, model, rays)
        plan = plan_model_rays(self.spec, model, o, p, w, disp)
        t = plan.tables
        count = len(plan.g0)
        model_rays = arguments.model_rays(plan)
        with self._lock:
            (keep, stamp), own = self._sensing_state()
            upd = self._update(keep, stamp)
            counters = np.zeros(1, np.int64)
            dims = self.dims
            if count:
                q = 0
                if rays == "thin":
                    while (q := bricks.thin_model(
                        self.bricks.store, upd, model_rays, t.thin, dims, q, counters
                    )) < count:  # fmt: skip
                        self.bricks.grow()
                else:
                    tables = arguments.fat_tables(t)
                    order = (
                        ray_order(ORIGIN, model_rays.dirs) if count >= ORDER_MIN
                        else np.arange(count)
                    )  # fmt: skip
                    while (q := bricks.fat(
                        self.bricks.store, upd, model_rays, tables, dims, order, q, counters
                    )) < count:  # fmt: skip
                        self.bricks.grow()
            if own:
                self._end_sensing()
        return InsertStats(rays=count, skipped=len(p) - count, cell_updates=int(counters[0]))

    # ------------------------------------------------------------ forgetting by hand
    def decay(self, fraction: float, *, threads: int = 1) -> None:
        """Trim a proportion of every cell's evidence (rounded toward zero)."""
        if not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"decay fraction must lie in [0, 1], got {fraction!r}")
        keep = Forgetting.keep(fraction)
        self._threads(threads)
        with self._lock:
            b = self.bricks
            st = b.store
            if keep <= 0:
                st.pool[: b.n * b.b3] = 0
                st.dirty[: b.n] = 1
                return
            bricks.decay_bricks(
                st.pool, st.mark.reshape(-1), st.dirty, b.n, b.shift, keep, 0, False
            )

    def blur(self, weight: float, *, threads: int = 1) -> None:
        """Blend every cell toward the mean of its six face neighbours by `weight` in [0, 1]."""
        if not (math.isfinite(weight) and 0.0 <= weight <= 1.0):
            raise ValueError(f"blur weight must lie in [0, 1], got {weight!r}")
        self._threads(threads)
        w = round(weight * 65536)
        with self._lock:
            # bricks next to evidence at a face can receive some: allocate them first
            need = bricks.blur_needs(self.bricks.store, self.dims)
            need = np.unique(need)
            if len(need):
                self.bricks.reserve(len(need))
                bricks.allocate(self.bricks.store, need)
            src = self.bricks.store.pool.copy()
            bricks.blur_bricks(src, self.bricks.store, self.dims, w)

    # ------------------------------------------------------------ queries
    def add_bricks(self, coords, values) -> None:
        """Add values (n, brick^3 cells in C order, integers) to the bricks at brick coordinates
        coords (n, 3), allocating the new ones; each sum saturates at the grid's clamp."""
        c = np.asarray(coords, dtype=np.int64).reshape(-1, 3)
        v = np.asarray(values).reshape(len(c), -1)
        if v.shape[1] != self.bricks.b3 or not np.issubdtype(v.dtype, np.integer):
            raise ValueError(f"values must be integer ({len(c)}, {self.bricks.b3}) brick cells")
        limit = -(-np.array(self.spec.dims) // self.brick)
        if len(c) and ((c < 0).any() or (c >= limit).any()):
            raise ValueError("a brick lies outside the grid")
        with self._lock:
            self.bricks.reserve(len(c))
            slots = bricks.allocate(self.bricks.store, brick_keys(c))
            view = self.bricks.cells()
            cur = view[slots].reshape(len(slots), -1).astype(np.int32)
            new = np.clip(cur + v, self.clamp[0], self.clamp[1]).astype(np.int16)
            view[slots] = new.reshape(view[slots].shape)

    def cell_box(self, lo, hi) -> np.ndarray:
        """Evidence (a dense copy) of the cell box [lo, hi) (cell indices, inside the grid)."""
        a = np.asarray(lo, dtype=np.int64)
        b = np.asarray(hi, dtype=np.int64)
        if (a < 0).any() or (b > np.array(self.spec.dims)).any() or (b < a).any():
            raise ValueError(f"cell box {tuple(a)}..{tuple(b)} is not inside {self.spec.dims}")
        with self._lock:
            return self._box(a, b)

    def cell_units(self, cells) -> np.ndarray:
        """int16 evidence of integer cells (N, 3); 0 for cells outside the grid or in no brick."""
        c = np.asarray(cells, dtype=np.int64)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"cells must be an (N, 3) integer array, got shape {c.shape}")
        inside = self.spec.contains_cell(c)
        out = np.zeros(len(c), dtype=np.int16)
        with self._lock:
            out[inside] = self._gather(c[inside])
        return out

    def _gather(self, cells: np.ndarray) -> np.ndarray:
        return bricks.gather(self.bricks.store, np.ascontiguousarray(cells, dtype=np.int64))

    def to_dense(self) -> np.ndarray:
        """The whole grid as the dense grid's (nx, ny, nz) int16 array (the box's memory)."""
        with self._lock:
            out = np.zeros(self.spec.dims, dtype=np.int16)
            b = self.bricks
            bricks.fill_box(
                b.store.pool, b.store.slot_keys, np.arange(b.n), b.shift,
                np.zeros(3, np.int64), out,
            )  # fmt: skip
            return out

    @property
    def data(self) -> np.ndarray:
        """A read-only dense copy of the evidence (EvidenceGrid.data's shape); writes to it do
        not reach the grid."""
        d = self.to_dense()
        d.flags.writeable = False
        return d

    @property
    def log_odds(self) -> np.ndarray:
        return self.to_dense().astype(np.float32) / np.float32(EVIDENCE_SCALE)

    def cell_probability(self, cells) -> np.ndarray:
        """Occupancy probability of integer cells (N, 3); 0.5 for cells outside the grid."""
        c = np.asarray(cells, dtype=np.int64)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"cells must be an (N, 3) integer array, got shape {c.shape}")
        inside = self.spec.contains_cell(c)
        units = np.zeros(len(c), dtype=np.int32)
        with self._lock:
            units[inside] = self._gather(c[inside])
        return self.units_to_probability(units)

    def probability(self, points) -> np.ndarray:
        p = _points("points", points)
        return self.cell_probability(self.spec.world_to_cell(p))

    def classify(
        self, occ_thresh: float = Thresholds.occupied, free_thresh: float = Thresholds.free
    ) -> np.ndarray:
        """int8 per cell of the whole grid: 1 occupied, -1 free, 0 unknown (the box's memory;
        classified_cells lists them without it)."""
        Thresholds(occ_thresh, free_thresh)
        data = self.to_dense()
        out = np.zeros(self.spec.dims, dtype=np.int8)
        out[data >= self.probability_to_units(occ_thresh)] = 1
        out[data <= self.probability_to_units(free_thresh)] = -1
        return out

    def _cells_where(self, test) -> tuple[np.ndarray, np.ndarray]:
        """(cells (M, 3) in C order, units (M,)) of the cells whose evidence passes test."""
        if test(np.zeros(1, np.int16))[0]:  # a threshold that takes 0: cells of no brick too
            data = self.to_dense()
            cells = np.argwhere(test(data))
            return cells, data[cells[:, 0], cells[:, 1], cells[:, 2]]
        with self._lock:
            b = self.bricks
            v = b.cells()
            s, li, lj, lk = np.nonzero(test(v))
            units = v[s, li, lj, lk]
            base = b.coords() * b.brick
            cells = np.stack([base[s, 0] + li, base[s, 1] + lj, base[s, 2] + lk], 1)
        order = np.lexsort((cells[:, 2], cells[:, 1], cells[:, 0]))
        return cells[order].astype(np.int64), units[order]

    def classified_cells(
        self, occ_thresh: float = Thresholds.occupied, free_thresh: float = Thresholds.free
    ) -> dict[int, np.ndarray]:
        """{1: occupied cells, -1: free cells}, each (M, 3) in C order (np.argwhere's of classify)."""
        Thresholds(occ_thresh, free_thresh)
        occ_u = self.probability_to_units(occ_thresh)
        free_u = self.probability_to_units(free_thresh)
        return {
            1: self._cells_where(lambda v: v >= occ_u)[0],
            -1: self._cells_where(lambda v: v <= free_u)[0],
        }

    def counts(
        self, occ_thresh: float = Thresholds.occupied, free_thresh: float = Thresholds.free
    ) -> dict[str, int]:
        Thresholds(occ_thresh, free_thresh)
        occ_u = self.probability_to_units(occ_thresh)
        free_u = self.probability_to_units(free_thresh)
        if occ_u <= 0 or free_u >= 0:  # thresholds that take 0 count the cells of no brick
            c = self.classify(occ_thresh, free_thresh)
            occ, free = int((c == 1).sum()), int((c == -1).sum())
            return {"occupied": occ, "free": free, "unknown": int(c.size - occ - free)}
        with self._lock:
            v = self.bricks.cells()  # cells beyond the grid in edge bricks stay 0 (unknown)
            occ = int(np.count_nonzero(v >= occ_u))
            free = int(np.count_nonzero(v <= free_u))
        return {"occupied": occ, "free": free, "unknown": int(self.spec.n_cells - occ - free)}

    def occupied_cells(
        self, occ_thresh: float = Thresholds.occupied
    ) -> tuple[np.ndarray, np.ndarray]:
        """(cells (M, 3), evidence units (M,)) at or above the occupied threshold, in C order."""
        u = self.probability_to_units(occ_thresh)
        return self._cells_where(lambda v: v >= u)

    def _box(self, a, b) -> np.ndarray:
        """Evidence of the cell box [a, b) (inside the grid), dense."""
        out = np.zeros(tuple(int(y - x) for x, y in zip(a, b, strict=True)), dtype=np.int16)
        if out.size == 0:
            return out
        br = self.bricks
        c = br.coords() * br.brick
        a_ = np.asarray(a)
        b_ = np.asarray(b)
        hit = np.all((c < b_) & (c + br.brick > a_), axis=1)
        bricks.fill_box(
            br.store.pool, br.store.slot_keys, np.nonzero(hit)[0].astype(np.int64), br.shift,
            a_.astype(np.int64), out,
        )  # fmt: skip
        return out

    def region_cells(self, min_corner, max_corner) -> tuple[tuple[int, int, int], np.ndarray]:
        """(offset, evidence copy) of the cells overlapping the world box [min, max]."""
        lo = _point("min_corner", min_corner)
        hi = _point("max_corner", max_corner)
        if (hi < lo).any():
            raise ValueError(f"region max corner {hi} is below its min corner {lo}")
        dims = np.array(self.spec.dims)
        a = np.clip(self.spec.world_to_cell(lo[None])[0], 0, dims)
        b = np.clip(np.ceil(self.spec.to_cell_units(hi[None])[0]).astype(np.int64), 0, dims)
        b = np.maximum(a, b)
        with self._lock:
            view = self._box(a, b)
        return (int(a[0]), int(a[1]), int(a[2])), view

    def region(self, min_corner, max_corner) -> tuple[GridSpec, np.ndarray]:
        offset, view = self.region_cells(min_corner, max_corner)
        origin = np.asarray(self.spec.origin) + np.asarray(offset) * self.spec.cell_size
        dims = tuple(max(1, s) for s in view.shape)
        return GridSpec(tuple(origin), self.spec.cell_size, dims), view

    def slice(self, axis: int, index: int) -> np.ndarray:
        if axis not in (0, 1, 2):
            raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
        n = self.spec.dims[axis]
        if not (0 <= int(index) < n):
            raise ValueError(f"slice index {index} is outside 0..{n - 1} on axis {axis}")
        a = [0, 0, 0]
        b = list(self.spec.dims)
        a[axis], b[axis] = int(index), int(index) + 1
        with self._lock:
            return np.take(self._box(a, b), 0, axis=axis)

    # ------------------------------------------------------------ snapshots
    def dirty_blocks(self, *, clear: bool = True) -> list[tuple[tuple[int, int, int], np.ndarray]]:
        """(offset, evidence) blocks covering every brick written since the last call (clear) or
        ever: runs of dirty bricks along the last axis merged into one box each, clipped to the
        grid. Each is a GridSnapshot region (stereogrid.messages.grid.snapshot_to_msg with
        offset); applied in any order to the receiver's copy they bring it up to date."""
        with self._lock:
            br = self.bricks
            n = br.n
            slots = np.nonzero(br.store.dirty[:n])[0]
            if clear:
                br.store.dirty[:n] = 0
            return self._blocks(slots)

    def _blocks(self, slots: np.ndarray) -> list[tuple[tuple[int, int, int], np.ndarray]]:
        """(offset, evidence) blocks covering the bricks of slots, runs along the last axis
        merged, clipped to the grid (the caller holds the lock)."""
        br = self.bricks
        if len(slots) == 0:
            return []
        c = br.coords(slots)
        order = np.lexsort((c[:, 2], c[:, 1], c[:, 0]))
        c, slots = c[order], slots[order]
        # a new run where (bi, bj) changes or bk does not follow
        new = np.ones(len(c), dtype=bool)
        new[1:] = (c[1:, 0] != c[:-1, 0]) | (c[1:, 1] != c[:-1, 1]) | (c[1:, 2] != c[:-1, 2] + 1)
        starts = np.nonzero(new)[0]
        ends = np.append(starts[1:], len(c))
        dims = np.array(self.spec.dims)
        out = []
        for s0, s1 in zip(starts, ends, strict=True):
            a = c[s0] * br.brick
            b = np.minimum(np.array([c[s0, 0] + 1, c[s0, 1] + 1, c[s1 - 1, 2] + 1]) * br.brick,
                           dims)  # fmt: skip
            block = np.zeros(tuple(b - a), dtype=np.int16)
            bricks.fill_box(
                br.store.pool, br.store.slot_keys, slots[s0:s1].astype(np.int64), br.shift,
                a.astype(np.int64), block,
            )  # fmt: skip
            out.append(((int(a[0]), int(a[1]), int(a[2])), block))
        return out

    # ------------------------------------------------------------ adding evidence
    def add_block(self, offset, block) -> dict[str, int]:
        """Add the int16 log-odds block whose first cell is cell `offset` of this grid (a
        GridSnapshot region, e.g. a windowed grid's hand-off) to the evidence, cell by cell,
        saturating at the clamp: evidence independent of what the grid holds. The part of the
        block outside the grid is left out (counted). A brick is allocated only where the block
        holds evidence. Returns {cells_changed, bricks_allocated, cells_outside}."""
        blk = np.asarray(block)
        if blk.ndim != 3 or blk.dtype.kind != "i":
            raise ValueError(f"block must be a 3D integer array, got {blk.shape} of {blk.dtype}")
        if (
            blk.dtype.itemsize > 2
            and blk.size
            and (blk.min() < -INT16_LIMIT or blk.max() > INT16_LIMIT)
        ):
            raise ValueError("block holds values outside the int16 evidence range (+-32767)")
        off = np.asarray(offset, dtype=np.int64).reshape(-1)
        if off.shape != (3,):
            raise ValueError(f"offset must be three integers, got {offset!r}")
        dims = np.array(self.spec.dims, dtype=np.int64)
        a = np.clip(off, 0, dims)
        b = np.clip(off + np.array(blk.shape), 0, dims)
        b = np.maximum(a, b)
        inner = blk[tuple(slice(int(x - o), int(y - o)) for x, y, o in zip(a, b, off, strict=True))]
        outside = int(np.count_nonzero(blk)) - int(np.count_nonzero(inner))
        counters = np.zeros(2, np.int64)
        if inner.size:
            inner = np.ascontiguousarray(inner, dtype=np.int16)
            sh = self.bricks.shift
            span = ((b - 1) >> sh) - (a >> sh) + 1
            with self._lock:
                self.bricks.reserve(int(np.prod(span)))
                bricks.add_box(self.bricks.store, a, inner, np.int32(self.clamp[0]),
                               np.int32(self.clamp[1]), counters)  # fmt: skip
        return {
            "cells_changed": int(counters[0]),
            "bricks_allocated": int(counters[1]),
            "cells_outside": outside,
        }

    # ------------------------------------------------------------ persistence
    def save(self, path, *, keep_previous: bool = False) -> Path:
        """Atomically; with keep_previous the checkpoint it replaces (dense or sparse, when it
        decodes) is kept as persist.previous_path(path)."""
        return write_atomic(path, encode_sparse(self), keep_previous=keep_previous,
                            check=lambda blob, where: decode_any(blob, where))  # fmt: skip

    @classmethod
    def load(cls, path, **kwargs) -> SparseEvidenceGrid:
        """The grid saved at path, sparse or dense (a dense checkpoint's nonzero bricks are
        taken in); CheckpointError when it is missing, damaged or foreign."""
        path = Path(path)
        if not path.exists():
            raise CheckpointError(f"checkpoint {path} does not exist")
        return decode_any(path.read_bytes(), str(path), sparse=True, **kwargs)

    @classmethod
    def from_dense(cls, grid: EvidenceGrid, *, brick: int = 16, **kwargs) -> SparseEvidenceGrid:
        """A sparse grid holding a dense grid's evidence (its nonzero bricks)."""
        g = cls(grid.spec, clamp=kwargs.pop("clamp", grid.clamp), brick=brick, **kwargs)
        g._take_dense(grid.data)
        g.updates, g.last_stamp_ns = grid.updates, grid.last_stamp_ns
        return g

    def _take_dense(self, data: np.ndarray) -> None:
        b = self.brick
        nx, ny, nz = data.shape
        pad = np.zeros((-(-nx // b) * b, -(-ny // b) * b, -(-nz // b) * b), np.int16)
        pad[:nx, :ny, :nz] = data
        nb = tuple(s // b for s in pad.shape)
        blocks = pad.reshape(nb[0], b, nb[1], b, nb[2], b).transpose(0, 2, 4, 1, 3, 5)
        nonzero = blocks.reshape(*nb, -1).any(axis=-1)
        bi, bj, bk = np.nonzero(nonzero)
        keys = (bi.astype(np.int64) << 42) | (bj.astype(np.int64) << 21) | bk.astype(np.int64)
        self.bricks.reserve(len(keys))
        slots = bricks.allocate(self.bricks.store, keys)
        self.bricks.cells()[slots] = blocks[bi, bj, bk]


def brick_keys(coords: np.ndarray) -> np.ndarray:
    c = np.asarray(coords, dtype=np.int64)
    return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]


# ---------------------------------------------------------------- checkpoints


def encode_sparse(grid: SparseEvidenceGrid) -> bytes:
    """The sparse checkpoint: persist's layout (magic, header length, JSON header, payload) with
    format stereogrid.grid.sparse; the payload is the bricks' coordinates ((n, 3) little-endian
    int32) then their cells ((n, B, B, B) little-endian int16), zlib-compressed."""
    with grid._lock:
        b = grid.bricks
        coords = np.ascontiguousarray(b.coords(), dtype="<i4").tobytes()
        cells = np.ascontiguousarray(b.cells(), dtype="<i2").tobytes()
    raw = coords + cells
    header = {
        "format": SPARSE_FORMAT,
        "version": 1,
        "spec": grid.spec.to_dict(),
        "evidence_scale": EVIDENCE_SCALE,
        "clamp": list(grid.clamp),
        "updates": int(grid.updates),
        "last_stamp_ns": int(grid.last_stamp_ns),
        "dtype": "<i2",
        "brick": grid.brick,
        "bricks": b.n,
    }
    return persist.pack(header, raw)


def decode_any(blob: bytes, where: str = "checkpoint", *, sparse: bool = False, **kwargs):
    """The grid in checkpoint bytes: a SparseEvidenceGrid from a sparse checkpoint (or, with
    sparse, from a dense one too), an EvidenceGrid from a dense one."""
    header, pos = persist.read_header(blob, where)
    if header.get("format") != SPARSE_FORMAT:
        h, spec, data = decode_grid(blob, where)  # dense, or refused with its own reason
        clamp = tuple(int(v) for v in h.get("clamp", (-32767, 32767)))
        if not sparse:
            dense = EvidenceGrid(spec, clamp=kwargs.pop("clamp", clamp), **kwargs)
            dense.data = data
            dense.updates = int(h.get("updates", 0))
            dense.last_stamp_ns = int(h.get("last_stamp_ns", 0))
            return dense
        g = SparseEvidenceGrid(spec, clamp=kwargs.pop("clamp", clamp), **kwargs)
        g._take_dense(data)
        g.updates = int(h.get("updates", 0))
        g.last_stamp_ns = int(h.get("last_stamp_ns", 0))
        return g
    if header.get("version") != 1:
        raise CheckpointError(
            f"{where}: unknown format {SPARSE_FORMAT!r} v{header.get('version')!r}"
        )
    payload = persist.check_payload(blob, pos, header, where)
    try:
        spec = GridSpec.from_dict(header["spec"])
        brick = int(header["brick"])
        n = int(header["bricks"])
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{where}: bad spec or bricks in header: {exc}") from None
    if brick not in BRICKS or n < 0 or header.get("dtype") != "<i2":
        raise CheckpointError(f"{where}: brick {brick} / dtype {header.get('dtype')} not supported")
    persist.check_scale(header, where)
    raw = persist.inflate(payload, header, where, n * (12 + 2 * brick**3))
    coords = np.frombuffer(raw[: 12 * n], dtype="<i4").reshape(n, 3).astype(np.int64)
    limit = -(-np.array(spec.dims) // brick)
    if n and ((coords < 0).any() or (coords >= limit).any()):
        raise CheckpointError(f"{where}: a brick lies outside the grid")
    clamp = tuple(int(v) for v in header.get("clamp", (-32767, 32767)))
    if sparse or "brick" not in kwargs:
        kwargs.setdefault("brick", brick)
    if kwargs["brick"] != brick:
        raise CheckpointError(f"{where}: bricks of {brick} cells, {kwargs['brick']} asked for")
    g = SparseEvidenceGrid(spec, clamp=kwargs.pop("clamp", clamp), **kwargs)
    keys = brick_keys(coords)
    if len(np.unique(keys)) != n:
        raise CheckpointError(f"{where}: a brick is listed twice")
    g.bricks.reserve(n)
    slots = bricks.allocate(g.bricks.store, keys)
    cells = np.frombuffer(raw[12 * n :], dtype="<i2").reshape(n, brick, brick, brick)
    g.bricks.cells()[slots] = cells
    g.updates = int(header.get("updates", 0))
    g.last_stamp_ns = int(header.get("last_stamp_ns", 0))
    return g


def load_any(path, **kwargs):
    """The grid saved at path, as it was saved: EvidenceGrid or SparseEvidenceGrid."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    return decode_any(path.read_bytes(), str(path), **kwargs)
