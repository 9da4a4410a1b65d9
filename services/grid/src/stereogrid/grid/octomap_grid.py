"""An OctoMap octree (through pyoctomap) standing where the grid node keeps its EvidenceGrid: the
grid contract's second implementation (`stereogrid grid-octomap`, octomap_node.py).

Each sensing's hypotheses at or above min_weight are one point cloud, inserted from the left
camera centre with OctoMap's own insertPointCloud (its hit / miss log-odds, clamping and ray
casting up to max_range_m). A pair in parts is one scan: the parts' points are gathered and
inserted when the sensing ends, so a cell both parts reach is updated once, as OctoMap would for
the whole pair. The tree works in grid-relative coordinates (world minus the grid origin), so its
voxels are exactly the grid's cells; `data` rasterises its leaves into the grid's int16 units
(EVIDENCE_SCALE per nat), 0 where OctoMap knows nothing.

What OctoMap calls occupied (log-odds above its 0.5 threshold, i.e. > 0) is a cell >= 1 unit;
free, a known cell <= -1 unit: CLASSIFY_UNITS.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.grid import InsertStats
from stereogrid.grid.model import EVIDENCE_SCALE

# (occupied at or above, free at or below), in units: OctoMap's isNodeOccupied on the raster
CLASSIFY_UNITS = (1.0, -1.0)


@dataclass(frozen=True)
class OctomapSettings:
    prob_hit: float = 0.7  # OctoMap's defaults
    prob_miss: float = 0.4
    clamp_min: float = 0.1192
    clamp_max: float = 0.971
    min_weight: float = 0.3  # hypotheses below it are not inserted
    max_range_m: float = -1.0  # rays longer are cut (OctoMap's maxrange); <= 0: the sensor model's

    def validate(self) -> None:
        for name in ("prob_hit", "prob_miss", "clamp_min", "clamp_max"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"octomap.{name} must lie in (0, 1), got {v!r}")
        if not self.prob_miss < 0.5 < self.prob_hit:
            raise ValueError(
                f"octomap: need prob_miss < 0.5 < prob_hit, got {self.prob_miss}, {self.prob_hit}"
            )
        if not self.clamp_min < self.clamp_max:
            raise ValueError("octomap.clamp_min must be below octomap.clamp_max")
        if not 0.0 <= self.min_weight <= 1.0:
            raise ValueError(f"octomap.min_weight must lie in [0, 1], got {self.min_weight!r}")


def _import():
    try:
        import pyoctomap
    except ImportError as exc:
        raise RuntimeError(
            "the OctoMap grid needs pyoctomap (`make setup` installs it with the bench group)"
        ) from exc
    return pyoctomap


class OctomapGrid:
    """The part of EvidenceGrid's interface the grid node uses, on an OctoMap OcTree."""

    def __init__(self, spec: GridSpec, settings: OctomapSettings, max_range_m: float):
        settings.validate()
        pyoctomap = _import()
        self.spec = spec
        self.settings = settings
        self.max_range_m = float(settings.max_range_m if settings.max_range_m > 0 else max_range_m)
        self.tree = pyoctomap.OcTree(spec.cell_size)
        self.tree.setProbHit(settings.prob_hit)
        self.tree.setProbMiss(settings.prob_miss)
        self.tree.setClampingThresMin(settings.clamp_min)
        self.tree.setClampingThresMax(settings.clamp_max)
        self._origin = np.asarray(spec.origin, dtype=np.float64)
        self.updates = 0
        self.last_stamp_ns = 0
        self._open: list[tuple[np.ndarray, np.ndarray]] | None = None
        self._raster: np.ndarray | None = None
        self._lock = threading.RLock()

    # ------------------------------------------------------------ sensings
    def begin_sensing(self) -> None:
        with self._lock:
            if self._open is not None:
                raise RuntimeError("a sensing is already open; end it first")
            self._open = []

    def insert_stereo(self, left_origin, right_origin, endpoints, weights, disparities, model,
                      *, rays: str = "fat", threads: int = 1) -> InsertStats:  # fmt: skip
        """Gather one part's confident endpoints (world metres) for the open sensing's scan."""
        p = np.asarray(endpoints, dtype=np.float64).reshape(-1, 3)
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if len(w) != len(p):
            raise ValueError(f"{len(p)} endpoints but {len(w)} weights")
        if not (np.isfinite(p).all() and np.isfinite(w).all()):
            raise ValueError("endpoints and weights must be finite")
        keep = w >= self.settings.min_weight
        origin = np.asarray(left_origin, dtype=np.float64).reshape(3)
        with self._lock:
            own = self._open is None
            if own:
                self._open = []
            self._open.append((origin, p[keep]))
            if own:
                self.end_sensing()
        return InsertStats(rays=int(keep.sum()), skipped=int((~keep).sum()), cell_updates=0)

    def end_sensing(self, *, threads: int = 1) -> None:
        with self._lock:
            if self._open is None:
                raise RuntimeError("no sensing is open")
            parts, self._open = self._open, None
            clouds = [pts for _, pts in parts if len(pts)]
            if clouds:
                origin = parts[0][0]
                cloud = np.concatenate(clouds) - self._origin
                self.tree.insertPointCloud(
                    np.ascontiguousarray(cloud),
                    np.ascontiguousarray(origin - self._origin),
                    self.max_range_m,
                )
            self.updates += 1
            self._raster = None

    # ------------------------------------------------------------ the grid's view
    @property
    def data(self) -> np.ndarray:
        """The tree as int16 evidence over the grid (read-only; rebuilt after each sensing)."""
        with self._lock:
            if self._raster is None:
                self._raster = self._rasterise()
                self._raster.flags.writeable = False
            return self._raster

    def _rasterise(self) -> np.ndarray:
        dims = np.array(self.spec.dims)
        out = np.zeros(self.spec.dims, dtype=np.int16)
        cell = self.spec.cell_size
        small_c, small_v = [], []
        for leaf in self.tree.begin_leafs():
            c = np.asarray(leaf.getCoordinate(), dtype=np.float64)
            size = float(leaf.getSize())
            value = round(float(leaf.current_node.getLogOdds()) * EVIDENCE_SCALE)
            k = max(1, round(size / cell))
            lo = np.rint((c - size / 2) / cell).astype(np.int64)
            if k == 1:
                small_c.append(lo)
                small_v.append(value)
                continue
            a, b = np.maximum(lo, 0), np.minimum(lo + k, dims)
            if (b > a).all():
                out[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = value
        if small_c:
            ijk = np.asarray(small_c)
            v = np.asarray(small_v, dtype=np.int16)
            inside = ((ijk >= 0) & (ijk < dims)).all(axis=1)
            ijk, v = ijk[inside], v[inside]
            out[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = v
        return out

    def region_cells(self, min_corner, max_corner) -> tuple[tuple[int, int, int], np.ndarray]:
        lo = np.asarray(min_corner, dtype=np.float64).reshape(3)
        hi = np.asarray(max_corner, dtype=np.float64).reshape(3)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError("region corners must be finite")
        if (hi < lo).any():
            raise ValueError(f"region max corner {hi} is below its min corner {lo}")
        dims = np.array(self.spec.dims)
        a = np.clip(self.spec.world_to_cell(lo[None])[0], 0, dims)
        b = np.clip(np.ceil(self.spec.to_cell_units(hi[None])[0]).astype(np.int64), 0, dims)
        b = np.maximum(a, b)
        view = self.data[a[0] : b[0], a[1] : b[1], a[2] : b[2]].copy()
        return (int(a[0]), int(a[1]), int(a[2])), view

    def copy(self) -> OctomapGrid:
        """A frozen view for the node's rerun logging: the raster, not the tree."""
        view = _Raster(self.spec, self.data.copy(), self.updates, self.last_stamp_ns)
        return view  # type: ignore[return-value]

    @property
    def memory_bytes(self) -> int:
        return int(self.tree.memoryUsage())

    def counts(self, occ_thresh=None, free_thresh=None) -> dict[str, int]:
        return _Raster(self.spec, self.data, self.updates, 0).counts()

    def leaves(self) -> int:
        return int(self.tree.getNumLeafNodes())

    def close(self) -> None:
        pass


class _Raster:
    """A snapshot of an OctomapGrid's raster with the few EvidenceGrid queries the node's views
    use (classified as OctoMap does)."""

    scale = EVIDENCE_SCALE

    def __init__(self, spec: GridSpec, data: np.ndarray, updates: int, last_stamp_ns: int):
        self.spec, self.data, self.updates, self.last_stamp_ns = spec, data, updates, last_stamp_ns

    def classify(self, occ_thresh=None, free_thresh=None) -> np.ndarray:
        out = np.zeros(self.spec.dims, dtype=np.int8)
        out[self.data >= CLASSIFY_UNITS[0]] = 1
        out[self.data <= CLASSIFY_UNITS[1]] = -1
        return out

    def counts(self, occ_thresh=None, free_thresh=None) -> dict[str, int]:
        c = self.classify()
        occ, free = int((c == 1).sum()), int((c == -1).sum())
        return {"occupied": occ, "free": free, "unknown": int(c.size - occ - free)}
