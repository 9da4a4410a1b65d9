"""GridSpec: where a regular grid of cubic cells sits in the world.

Cell (i, j, k) spans origin + [i, i+1) * cell_size along x (and likewise j along y, k along z):
`origin` is the world position of the corner of cell (0, 0, 0), world is right-handed with z up,
metres. Arrays over a grid are indexed [i, j, k] (x, y, z), C order, so z is the fastest axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BYTES_PER_CELL = 2  # the dense evidence grid stores one int16 per cell


@dataclass(frozen=True)
class GridSpec:
    origin: tuple[float, float, float]
    cell_size: float
    dims: tuple[int, int, int]

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in np.asarray(self.origin, dtype=np.float64).reshape(-1))
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"grid origin must be three finite numbers, got {self.origin!r}")
        size = float(self.cell_size)
        if not math.isfinite(size) or size <= 0:
            raise ValueError(f"grid cell_size must be a positive number of metres, got {size!r}")
        dims = tuple(int(v) for v in self.dims)
        if len(dims) != 3 or any(d < 1 for d in dims):
            raise ValueError(f"grid dims must be three positive integers, got {self.dims!r}")
        if any(d > 65535 for d in dims):
            raise ValueError(f"grid dims {dims} exceed 65535 cells on an axis")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "cell_size", size)
        object.__setattr__(self, "dims", dims)

    # ------------------------------------------------------------ construction
    @classmethod
    def from_extent(
        cls, min_corner: tuple[float, float, float], size_m: tuple[float, float, float], cell_size
    ) -> GridSpec:
        """The grid of cell_size cells covering a box of size_m metres from min_corner."""
        dims = tuple(max(1, round(float(s) / float(cell_size))) for s in size_m)
        return cls(tuple(min_corner), float(cell_size), dims)

    # ------------------------------------------------------------ sizes
    @property
    def n_cells(self) -> int:
        return self.dims[0] * self.dims[1] * self.dims[2]

    @property
    def size_m(self) -> tuple[float, float, float]:
        return tuple(d * self.cell_size for d in self.dims)

    @property
    def min_corner(self) -> np.ndarray:
        return np.array(self.origin)

    @property
    def max_corner(self) -> np.ndarray:
        return np.array(self.origin) + np.array(self.dims) * self.cell_size

    @property
    def diagonal_m(self) -> float:
        return float(np.linalg.norm(np.array(self.dims) * self.cell_size))

    def memory_bytes(self, bytes_per_cell: int = BYTES_PER_CELL) -> int:
        """Bytes of the dense evidence array (int16 cells by default)."""
        return self.n_cells * int(bytes_per_cell)

    # ------------------------------------------------------------ transforms
    def to_cell_units(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) as continuous cell coordinates: cell (i, j, k) spans [i, i+1)..."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            return (p - np.asarray(self.origin)) / self.cell_size
        # column by column, in place: the same two operations per value as the broadcast above,
        # without numpy's three-long inner loop (a ray insert's hot path)
        g = np.empty_like(p)
        for a in range(3):
            np.subtract(p[:, a], self.origin[a], out=g[:, a])
        g /= self.cell_size
        return g

    def world_to_cell(self, points: np.ndarray) -> np.ndarray:
        """Integer cell indices (N, 3) of world points; points outside give indices outside dims."""
        return np.floor(self.to_cell_units(points)).astype(np.int64)

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """World position (N, 3) of the centres of integer cells (N, 3)."""
        c = np.asarray(cells, dtype=np.float64)
        return np.asarray(self.origin) + (c + 0.5) * self.cell_size

    def contains_cell(self, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells)
        return np.all((c >= 0) & (c < np.asarray(self.dims)), axis=-1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each world point (N, 3) lies inside the grid."""
        return self.contains_cell(self.world_to_cell(points))

    def axis_coords(self, axis: int) -> np.ndarray:
        """World coordinates of the cell centres along one axis."""
        return self.origin[axis] + (np.arange(self.dims[axis]) + 0.5) * self.cell_size

    # ------------------------------------------------------------ plain data
    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "cell_size": self.cell_size, "dims": list(self.dims)}

    @classmethod
    def from_dict(cls, data: dict) -> GridSpec:
        try:
            return cls(tuple(data["origin"]), float(data["cell_size"]), tuple(data["dims"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"grid spec {data!r} lacks origin, cell_size or dims: {exc}") from None

    def describe(self) -> str:
        sx, sy, sz = self.size_m
        mb = self.memory_bytes() / 2**20
        return (
            f"{self.dims[0]} x {self.dims[1]} x {self.dims[2]} cells of {self.cell_size * 100:.3g} cm "
            f"over {sx:.3g} x {sy:.3g} x {sz:.3g} m: {self.n_cells:,} cells, {mb:.1f} MiB"
        )


# The grids the issue names (the report's, the lab, the chair close-up, an outdoor scale).
EXAMPLES: dict[str, GridSpec] = {
    "report_office": GridSpec((0.0, -3.0, 0.0), 6.0 / 256, (256, 256, 64)),
    "lab": GridSpec((0.0, -4.0, 0.0), 0.03125, (256, 256, 64)),
    "chair_1m3": GridSpec((0.0, 0.0, 0.0), 1.0 / 128, (128, 128, 128)),
    "outdoor_80m": GridSpec((-40.0, -40.0, -1.0), 0.2, (400, 400, 30)),
}
