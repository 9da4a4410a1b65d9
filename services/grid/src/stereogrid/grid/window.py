"""WindowedEvidenceGrid: a sparse grid that keeps only a box around the robot.

The robot's grid on a long route: a SparseEvidenceGrid over the whole world's GridSpec (the base
map's lattice: same origin and cell size, so cell coordinates agree exactly), of which only the
bricks inside a fixed box, the window, are held. The window spans `size_m` (rounded up to whole
bricks) across the floor (x, y) and from the grid's floor (its z origin) up; it follows the robot:
when the robot comes within `margin_m` of the window's x or y edge, the window is re-centred on
it, in whole bricks. The bricks the window leaves are handed off, as (offset, int16 block) blocks
in the grid's cells (GridSnapshot regions), and freed: the robot's memory is bounded by the
window, however long the route.

Rays, the sensor model, forgetting and the queries are the sparse grid's (the same kernels,
unchanged). A ray is clipped to the window at the end of its sensing: evidence it left in bricks
outside the window is dropped (`outside = "clip"`, counted in `clipped_cells`) or handed off at
once (`outside = "handoff"`). A base that adds every hand-off to its own sparse grid of the same
lattice (SparseEvidenceGrid.add_block: saturating int16 addition) holds, while no cell saturates
and forgetting is off, exactly what one sparse grid fed every ray holds (with "handoff", or with
"clip" when every ray stays inside the window). With forgetting on, the window's cells are
trimmed and decayed on the robot until they leave; the base adds what it is handed.
"""

from __future__ import annotations

import math

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.sparse import SparseEvidenceGrid

OUTSIDE = ("clip", "handoff")

Block = tuple[tuple[int, int, int], np.ndarray]


def lattice_offset(source: GridSpec, target: GridSpec, *, tolerance: float = 1e-6) -> np.ndarray:
    """The integer cell shift c_target = c_source + shift between two grids of one lattice (the
    same cell size, origins a whole number of cells apart); ValueError when they differ."""
    cs = target.cell_size
    if not math.isclose(source.cell_size, cs, rel_tol=1e-9, abs_tol=0.0):
        raise ValueError(f"cells of {source.cell_size} m, this grid's are {cs} m")
    shift = (np.asarray(source.origin) - np.asarray(target.origin)) / cs
    whole = np.round(shift)
    if np.abs(shift - whole).max() > tolerance:
        raise ValueError(
            f"origin {tuple(source.origin)} is not a whole number of cells from this grid's "
            f"{tuple(target.origin)}"
        )
    return whole.astype(np.int64)


class WindowedEvidenceGrid(SparseEvidenceGrid):
    """A SparseEvidenceGrid of `spec` holding only the window around the robot (see the module)."""

    kind = "windowed"

    def __init__(
        self,
        spec: GridSpec,
        *,
        size_m=(20.0, 20.0, 3.0),
        margin_m: float = 4.0,
        outside: str = "clip",
        centre=None,
        **sparse_kwargs,
    ):
        super().__init__(spec, **sparse_kwargs)
        size = np.asarray(size_m, dtype=np.float64).reshape(-1)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or (size <= 0).any():
            raise ValueError(f"window size_m must be three positive metres, got {size_m!r}")
        if outside not in OUTSIDE:
            raise ValueError(f"window outside must be one of {OUTSIDE}, got {outside!r}")
        brick_m = self.brick * spec.cell_size
        self.brick_m = brick_m
        self.extent = np.ceil(size / brick_m - 1e-9).astype(np.int64)  # bricks a side
        half = self.extent[:2].min() * brick_m / 2
        if not (math.isfinite(margin_m) and 0 <= margin_m <= half - brick_m):
            raise ValueError(
                f"window margin_m must lie in [0, {half - brick_m:g}] (half the window's "
                f"{2 * half:g} m less a brick of {brick_m:g} m), got {margin_m!r}"
            )
        self.margin_m = float(margin_m)
        self.outside = outside
        self.grid_bricks = -(-np.array(spec.dims, dtype=np.int64) // self.brick)
        self.lo = np.zeros(3, np.int64)  # the window's first brick
        self._pending: list[Block] = []
        self.recentres = 0
        self.handed_off_bricks = 0
        self.clipped_cells = 0
        self.clipped_bricks = 0
        if centre is None:
            centre = np.asarray(spec.origin) + np.asarray(spec.dims) * spec.cell_size / 2
        self._centre_on(_position(centre))

    # ------------------------------------------------------------ the window
    def _centre_on(self, position: np.ndarray) -> None:
        bricks = (position - np.asarray(self.spec.origin)) / self.brick_m
        lo = np.floor(bricks - self.extent / 2 + 0.5).astype(np.int64)
        lo[2] = 0  # from the grid's floor up
        self.lo = np.clip(lo, 0, np.maximum(0, self.grid_bricks - self.extent))

    @property
    def window_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """The window's cells [lo, hi) in the grid (clipped to it)."""
        b = self.brick
        dims = np.array(self.spec.dims)
        return self.lo * b, np.minimum((self.lo + self.extent) * b, dims)

    @property
    def window_box_m(self) -> tuple[np.ndarray, np.ndarray]:
        """The window's world box (min corner, max corner), clipped to the grid."""
        lo, hi = self.window_cells
        o = np.asarray(self.spec.origin)
        return o + lo * self.spec.cell_size, o + hi * self.spec.cell_size

    def follow(self, position) -> bool:
        """Re-centre the window on the robot at `position` (world metres) when it is within
        margin_m of the window's x or y edge (or outside it); the bricks it leaves are handed
        off (take_handoff) and freed. Returns whether the window moved."""
        p = _position(position)
        if self.sensing_open:
            raise RuntimeError("the window moves between sensings; end the open one first")
        lo_m, hi_m = self.window_box_m
        m = self.margin_m
        if np.all(p[:2] - lo_m[:2] >= m) and np.all(hi_m[:2] - p[:2] >= m):
            return False
        before = self.lo.copy()
        with self._lock:
            self._centre_on(p)
            if np.array_equal(before, self.lo):
                return False  # at the grid's edge: the window cannot go further
            self.recentres += 1
            self._pending += self._evict(handoff=True)
        return True

    def _outside_slots(self) -> np.ndarray:
        c = self.bricks.coords()
        out = np.any((c < self.lo) | (c >= self.lo + self.extent), axis=1)
        return np.nonzero(out)[0]

    def _evict(self, *, handoff: bool, slots: np.ndarray | None = None) -> list[Block]:
        """Free the bricks of slots (default: those outside the window), handed off or not."""
        slots = self._outside_slots() if slots is None else slots
        if len(slots) == 0:
            return []
        blocks = self._blocks(slots) if handoff else []
        if handoff:
            self.handed_off_bricks += len(slots)
        else:
            b3 = self.bricks.b3
            cells = self.bricks.store.pool[: self.bricks.n * b3].reshape(-1, b3)[slots]
            self.clipped_cells += int(np.count_nonzero(cells))
            self.clipped_bricks += len(slots)
        self.bricks.remove(slots)
        return blocks

    def _end_sensing(self) -> None:
        super()._end_sensing()
        self._pending += self._evict(handoff=self.outside == "handoff")

    def take_handoff(self) -> list[Block]:
        """The blocks handed off since the last call, in the grid's cells (offset, int16)."""
        with self._lock:
            out, self._pending = self._pending, []
        return out

    def handoff_all(self) -> list[Block]:
        """Hand off every brick held (the route ends) and whatever was pending."""
        with self._lock:
            if self.sensing_open:
                raise RuntimeError("end the open sensing before handing everything off")
            self._pending += self._evict(handoff=True, slots=np.arange(self.bricks.n))
        return self.take_handoff()

    @property
    def pending_bytes(self) -> int:
        return int(sum(b.nbytes for _, b in self._pending))

    def window_region(self) -> tuple[tuple[int, int, int], np.ndarray]:
        """(offset, evidence) of the window's box: what the robot holds."""
        lo, hi = self.window_cells
        with self._lock:
            block = self._box(lo, np.maximum(lo, hi))
        return (int(lo[0]), int(lo[1]), int(lo[2])), block

    # ------------------------------------------------------------ construction
    @classmethod
    def from_sparse(cls, grid: SparseEvidenceGrid, **window) -> WindowedEvidenceGrid:
        """A windowed grid holding a sparse grid's bricks (a restored checkpoint); the first
        follow() hands off those outside the window."""
        if "centre" not in window and grid.n_bricks:
            c = grid.bricks.coords()
            mid = (c.min(axis=0) + c.max(axis=0) + 1) / 2 * grid.brick * grid.spec.cell_size
            window["centre"] = np.asarray(grid.spec.origin) + mid
        w = cls(grid.spec, clamp=grid.clamp, forgetting=grid.forgetting, brick=grid.brick,
                **window)  # fmt: skip
        w.hit, w.miss = grid.hit, grid.miss
        w.bricks = grid.bricks
        w.updates, w.last_stamp_ns, w._stamp = grid.updates, grid.last_stamp_ns, grid._stamp
        w._pending = w._evict(handoff=True)  # what the window cannot hold goes on, not away
        return w


def _position(value) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be three finite metres, got {value!r}")
    return p
