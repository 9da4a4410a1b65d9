"""CollisionMap: an occupancy-probability grid prepared for swept-volume collision checks.

Input: probabilities float (nx, ny, nz) in [0, 1] and the grid's GridSpec. Unknown cells (those in
`unknown`, by default those whose probability is exactly 0.5, i.e. log-odds 0: no evidence) and
everything outside the grid take `unknown_prior`. A cell of probability 1 has log(1 - p) = -inf:
any robot voxel on it makes P = 1 exactly (the kernels never form 0 * inf: robot masses are > 0).

Prepared per map: p (float32) and L = log(1 - p) (float64). Prepared per map and robot height band
(`band(templates)`, cached): B0[i, j] = max p over the robot's layers in column (i, j), padded by
the robot's radius with the prior, and its 2D max-pooled pyramid B_l (2^l x 2^l blocks), stored as
log(1 - B). These give the conservative bounds of the coarse-to-fine check.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.planner import _kernels as K
from stereogrid.planner.robot import RobotTemplates


@dataclass
class Band:
    """The padded band map and its pyramid, flat: level l is band[lv_off[l]:] with lv_nx[l] x
    lv_ny[l] entries, row-major. Values are log(1 - max p)."""

    k_lo: int
    k_hi: int
    pad: int
    levels: int
    band: np.ndarray
    lv_off: np.ndarray
    lv_nx: np.ndarray
    lv_ny: np.ndarray

    def level(self, lv: int) -> np.ndarray:
        a = int(self.lv_off[lv])
        return self.band[a : a + int(self.lv_nx[lv] * self.lv_ny[lv])].reshape(
            int(self.lv_nx[lv]), int(self.lv_ny[lv])
        )


# The occupancy probability a cell without evidence counts with (the planner's default).
UNKNOWN_PRIOR = 0.5


class CollisionMap:
    def __init__(
        self,
        probability: np.ndarray,
        spec: GridSpec,
        *,
        unknown_prior: float = UNKNOWN_PRIOR,
        unknown: np.ndarray | None = None,
        ground_z: float | None = None,
    ):
        if not isinstance(spec, GridSpec):
            raise ValueError(f"spec must be a GridSpec, got {type(spec).__name__}")
        p = np.asarray(probability)
        if p.shape != spec.dims:
            raise ValueError(f"probability grid has shape {p.shape}, the spec says {spec.dims}")
        if p.dtype.kind != "f":
            raise ValueError(f"probability grid must be floating point, got {p.dtype}")
        if not np.isfinite(p).all():
            raise ValueError(
                f"probability grid holds {int((~np.isfinite(p)).sum())} NaN or infinite values"
            )
        if p.size and (p.min() < 0 or p.max() > 1):
            raise ValueError("probabilities must lie in [0, 1]")
        prior = float(unknown_prior)
        if not (math.isfinite(prior) and 0.0 <= prior <= 1.0):
            raise ValueError(f"unknown_prior must lie in [0, 1], got {unknown_prior!r}")
        if unknown is None:
            unknown = p == 0.5
        else:
            unknown = np.asarray(unknown, dtype=bool)
            if unknown.shape != spec.dims:
                raise ValueError(f"unknown mask has shape {unknown.shape}, expected {spec.dims}")
        self.spec = spec
        self.prior = float(np.float32(prior))
        p32 = np.where(unknown, np.float32(self.prior), p).astype(np.float32)
        self.p = np.ascontiguousarray(p32)
        with np.errstate(divide="ignore"):
            self.L = np.log1p(-self.p.astype(np.float64))
        self.unknown = np.ascontiguousarray(unknown)
        self.unknown_fraction = float(unknown.mean()) if unknown.size else 0.0
        gz = spec.origin[2] if ground_z is None else float(ground_z)
        if not math.isfinite(gz):
            raise ValueError(f"ground_z must be finite, got {ground_z!r}")
        self.ground_z = gz
        self.kg = round((gz - spec.origin[2]) / spec.cell_size)
        self._bands: dict[tuple, Band] = {}
        self._lock = threading.Lock()

    def carved(self, cells: np.ndarray) -> CollisionMap:
        """A copy with `cells` ((M, 3) indices inside the grid) free: where the robot's own body
        has been, nothing else stands (its start pose is never in conflict with itself)."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
        if len(c) and (np.any(c < 0) or np.any(c >= np.asarray(self.dims))):
            raise ValueError("carved cells must lie inside the grid")
        p = self.p.copy()
        unknown = self.unknown.copy()
        p[c[:, 0], c[:, 1], c[:, 2]] = 0.0
        unknown[c[:, 0], c[:, 1], c[:, 2]] = False
        return CollisionMap(p, self.spec, unknown_prior=self.prior, unknown=unknown,
                            ground_z=self.ground_z)  # fmt: skip

    # ------------------------------------------------------------ construction helpers
    @classmethod
    def from_log_odds(cls, log_odds: np.ndarray, spec: GridSpec, **kw) -> CollisionMap:
        """From log-odds (0 = unknown)."""
        lo = np.asarray(log_odds, dtype=np.float64)
        if not np.isfinite(lo).all():
            raise ValueError("log-odds hold NaN or infinite values")
        p = (1.0 / (1.0 + np.exp(-np.clip(lo, -700, 700)))).astype(np.float32)
        return cls(p, spec, unknown=lo == 0, **kw)

    @classmethod
    def from_evidence(
        cls, evidence: np.ndarray, spec: GridSpec, scale: float, **kw
    ) -> CollisionMap:
        """From integer evidence (log-odds = value / scale; 0 = no evidence)."""
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"evidence scale must be positive, got {scale!r}")
        ev = np.asarray(evidence)
        return cls.from_log_odds(ev.astype(np.float64) / scale, spec, **kw)

    # ------------------------------------------------------------ queries
    @property
    def dims(self) -> tuple[int, int, int]:
        return self.spec.dims

    def inside(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.floor((xy - np.asarray(self.spec.origin[:2])) / self.spec.cell_size)
        return (c[:, 0] >= 0) & (c[:, 1] >= 0) & (c[:, 0] < self.dims[0]) & (c[:, 1] < self.dims[1])

    def band(self, t: RobotTemplates) -> Band:
        """The band map and pyramid for a robot's height band (cached per band, pad and levels)."""
        if abs(t.cell_size - self.spec.cell_size) > 1e-12 * self.spec.cell_size:
            raise ValueError(
                f"robot templates are at {t.cell_size} m cells, the map at {self.spec.cell_size} m"
            )
        k_lo, k_hi = t.k_band
        k_lo += self.kg
        k_hi += self.kg
        pad = t.radius_cells + 1
        key = (k_lo, k_hi, pad, t.levels)
        with self._lock:
            got = self._bands.get(key)
            if got is not None:
                return got
        nx, ny, _ = self.dims
        b0 = np.empty((nx + 2 * pad, ny + 2 * pad), dtype=np.float32)
        K.band_max(self.p, k_lo, k_hi, np.float32(self.prior), pad, b0)
        levels = [b0]
        for _ in range(t.levels):
            src = levels[-1]
            out = np.empty(((src.shape[0] + 1) // 2, (src.shape[1] + 1) // 2), dtype=np.float32)
            K.max_pool2(src, out)
            levels.append(out)
        offs = np.zeros(len(levels), dtype=np.int64)
        for i in range(1, len(levels)):
            offs[i] = offs[i - 1] + levels[i - 1].size
        with np.errstate(divide="ignore"):
            flat = np.concatenate([np.log1p(-lv.astype(np.float64)).reshape(-1) for lv in levels])
        band = Band(
            k_lo, k_hi, pad, t.levels, np.ascontiguousarray(flat), offs,
            np.array([lv.shape[0] for lv in levels], dtype=np.int64),
            np.array([lv.shape[1] for lv in levels], dtype=np.int64),
        )  # fmt: skip
        with self._lock:
            if len(self._bands) > 16:
                self._bands.pop(next(iter(self._bands)))
            self._bands[key] = band
        return band

    def projected(self, z_lo: float, z_hi: float) -> CollisionMap:
        """The 2D occupancy map a planar planner sees, as a one-layer map: each column's largest
        probability over its known cells with world z in [z_lo, z_hi) (a column with no known cell
        there stays unknown and takes the prior)."""
        cs, oz = self.spec.cell_size, self.spec.origin[2]
        a = max(0, math.floor((z_lo - oz) / cs))
        b = min(self.dims[2], math.ceil((z_hi - oz) / cs))
        if b <= a:
            raise ValueError(f"z range [{z_lo}, {z_hi}) holds no layer of the map")
        known = ~self.unknown[:, :, a:b]
        flat = np.where(known, self.p[:, :, a:b], np.float32(0)).max(axis=2, keepdims=True)
        unknown = ~known.any(axis=2, keepdims=True)
        spec = GridSpec(
            (self.spec.origin[0], self.spec.origin[1], self.ground_z), cs,
            (self.dims[0], self.dims[1], 1),
        )  # fmt: skip
        return CollisionMap(flat.astype(np.float32), spec, unknown_prior=self.prior,
                            unknown=unknown)  # fmt: skip
