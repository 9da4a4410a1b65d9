"""Map pyramids: shrunken copies of an evidence grid for coarse-to-fine registration.

The map's int16 log-odds evidence becomes two fields kept apart, both in [0, 1]:

    occ  = ramp(evidence from occ_lo to occ_hi)      positive evidence: occupied
    free = ramp(-evidence from free_lo to free_hi)   negative evidence: empty

The occupied field gets a shoulder: each cell is at least `shoulder` times its largest neighbour,
so a one-cell-thin surface keeps its peak but gains a basin a cell wider on each side.

Level h of the pyramid has cells 2^h map cells wide (the same origin). Each level keeps, per field,
the **mean** of the cells below it (the field seen at that resolution: scores, score surfaces,
coarse refinement). For branch and bound the occupied field also has a **max** pyramid (a bound: no
cell below is larger), pooled in x and y only, since the search never moves the rig in z; each of
its levels is dilated by one cell in x and y (the `bound tables`): a search node covering 2^h
translations on each axis moves a point across at most two level-h cells per axis.

A pyramid is built once from a grid and then updated in place from snapshots of regions: only
the cells above the changed box are recomputed, at every level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.grid import EVIDENCE_SCALE
from stereogrid.localize import _kernels as K


@dataclass(frozen=True)
class FieldConfig:
    """How map evidence (log-odds, nats) becomes the occupied and free fields."""

    occ_lo: float = 0.0  # evidence at which occ starts above 0
    occ_hi: float = 2.0  # evidence at which occ reaches 1 (p = 0.88)
    free_lo: float = 0.0  # -evidence at which free starts above 0
    free_hi: float = 1.0  # -evidence at which free reaches 1 (p = 0.27)
    shoulder: float = 0.5  # occupied cells lend this fraction of their value to their neighbours

    def validate(self) -> None:
        for name in ("occ_lo", "occ_hi", "free_lo", "free_hi"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"field config {name} must be a finite number >= 0, got {v!r}")
        if not self.occ_hi > self.occ_lo:
            raise ValueError(f"need occ_hi > occ_lo, got {self.occ_lo} .. {self.occ_hi}")
        if not (math.isfinite(self.shoulder) and 0 <= self.shoulder < 1):
            raise ValueError(f"shoulder must lie in [0, 1), got {self.shoulder!r}")
        if not self.free_hi > self.free_lo:
            raise ValueError(f"need free_hi > free_lo, got {self.free_lo} .. {self.free_hi}")


def _evidence(evidence, name="evidence") -> np.ndarray:
    a = np.asarray(evidence)
    if a.ndim != 3:
        raise ValueError(f"{name} must be a 3D array of cells, got shape {a.shape}")
    if a.dtype != np.int16:
        if a.dtype.kind not in "iu":
            raise ValueError(f"{name} must hold integer evidence units (int16), got {a.dtype}")
        if a.size and (a.min() < -32768 or a.max() > 32767):
            raise ValueError(f"{name} holds values outside the int16 range")
        a = a.astype(np.int16)
    return np.ascontiguousarray(a)


def level_dims(dims: tuple[int, int, int], h: int) -> tuple[int, int, int]:
    return tuple(max(1, -(-d // (1 << h))) for d in dims)


class MapPyramid:
    """The occupied and free fields of a map at every level, with their branch-and-bound tables.

    Attributes: spec (level 0), levels, evidence (int16 copy), occ_raw (before the shoulder),
    occ_mean[h], free_mean[h], occ_max[h] (x, y pooled) and the packed bound tables (bound_occ, bound_offset,
    bound_dims) that the search kernel reads.
    """

    def __init__(
        self,
        spec: GridSpec,
        evidence,
        *,
        config: FieldConfig | None = None,
        levels: int | None = None,
        map_id: str = "",
        scale: float = EVIDENCE_SCALE,
    ):
        if not isinstance(spec, GridSpec):
            raise ValueError(f"spec must be a GridSpec, got {type(spec).__name__}")
        ev = _evidence(evidence)
        if ev.shape != spec.dims:
            raise ValueError(f"evidence has shape {ev.shape} but the spec's dims are {spec.dims}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"evidence scale must be a positive number, got {scale!r}")
        self.config = config or FieldConfig()
        self.config.validate()
        most = max(1, math.ceil(math.log2(max(spec.dims))) + 1)
        if levels is None:
            levels = most
        if not (1 <= int(levels) <= most):
            raise ValueError(f"levels must lie in 1..{most} for dims {spec.dims}, got {levels!r}")
        self.spec = spec
        self.levels = int(levels)
        self.map_id = map_id
        self.scale = float(scale)
        self.updates = 0
        self.evidence = ev.copy()
        self.dims = [level_dims(spec.dims, h) for h in range(self.levels)]
        self.occ_raw = np.zeros(spec.dims, np.float32)  # before softening
        self.occ_mean = [np.zeros(d, np.float32) for d in self.dims]
        self.free_mean = [np.zeros(d, np.float32) for d in self.dims]
        # the bound pyramid: occupied max pooled over x and y only (z at full resolution)
        nz = spec.dims[2]
        self.bound_level_dims = [(*level_dims(spec.dims, h)[:2], nz) for h in range(self.levels)]
        self.occ_max = [self.occ_mean[0]] + [
            np.zeros(d, np.float32) for d in self.bound_level_dims[1:]
        ]
        bdims = [(d[0] + 1, d[1] + 1, d[2]) for d in self.bound_level_dims]
        sizes = [int(np.prod(b)) for b in bdims]
        self.bound_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.bound_dims = np.array(bdims, dtype=np.int64)
        self.bound_occ = np.zeros(int(sum(sizes)), np.float32)
        self._bound_views = [
            self.bound_occ[o : o + s].reshape(b)
            for o, s, b in zip(self.bound_offset, sizes, bdims, strict=True)
        ]
        self._rebuild((0, spec.dims[0], 0, spec.dims[1], 0, spec.dims[2]))

    # ------------------------------------------------------------ construction
    @classmethod
    def from_grid(cls, grid, **kwargs) -> MapPyramid:
        """From a stereogrid.grid.EvidenceGrid (or anything with .spec and int16 .data)."""
        return cls(grid.spec, grid.data, **kwargs)

    @property
    def cell_size(self) -> float:
        return self.spec.cell_size

    def cell(self, h: int) -> float:
        return self.spec.cell_size * (1 << h)

    @property
    def nbytes(self) -> int:
        n = self.evidence.nbytes + self.bound_occ.nbytes + self.occ_raw.nbytes
        for h in range(self.levels):
            n += self.occ_mean[h].nbytes + self.free_mean[h].nbytes
            if h:
                n += self.occ_max[h].nbytes
        return int(n)

    def counts(self) -> dict[str, int]:
        """Cells with any occupied / free evidence at level 0."""
        return {
            "occupied": int((self.occ_mean[0] > 0).sum()),
            "free": int((self.free_mean[0] > 0).sum()),
        }

    @property
    def empty(self) -> bool:
        return not bool((self.evidence != 0).any())

    # ------------------------------------------------------------ updates
    def update(self, evidence, offset=(0, 0, 0)) -> tuple[int, ...]:
        """Fold a snapshot of a region (its evidence, placed at cell offset) into the pyramid and
        recompute only what lies above it. Returns the level-0 box (i0, i1, j0, j1, k0, k1)."""
        ev = _evidence(evidence, "snapshot evidence")
        off = np.asarray(offset, dtype=np.int64).reshape(-1)
        if off.shape != (3,) or (off < 0).any():
            raise ValueError(f"snapshot offset must be three cell indices >= 0, got {offset!r}")
        hi = off + np.array(ev.shape)
        if (hi > np.array(self.spec.dims)).any():
            raise ValueError(
                f"snapshot region {ev.shape} at offset {tuple(off)} does not fit the map's dims "
                f"{self.spec.dims}"
            )
        box = (int(off[0]), int(hi[0]), int(off[1]), int(hi[1]), int(off[2]), int(hi[2]))
        if ev.size == 0:
            return box
        self.evidence[box[0] : box[1], box[2] : box[3], box[4] : box[5]] = ev
        self._rebuild(box)
        self.updates += 1
        return box

    def _rebuild(self, box) -> None:
        c = self.config
        s = self.scale
        d0 = self.spec.dims
        b = np.array(box, dtype=np.int64)
        K.fields_from_evidence(
            self.evidence, c.occ_lo * s, c.occ_hi * s, c.free_lo * s, c.free_hi * s,
            self.occ_raw, self.free_mean[0], b,
        )  # fmt: skip
        # softening reaches one cell beyond the changed box
        b = np.array(
            [max(b[0] - 1, 0), min(b[1] + 1, d0[0]), max(b[2] - 1, 0), min(b[3] + 1, d0[1]),
             max(b[4] - 1, 0), min(b[5] + 1, d0[2])],
            dtype=np.int64,
        )  # fmt: skip
        if c.shoulder > 0:
            K.soften(self.occ_raw, self.occ_mean[0], float(c.shoulder), b)
        else:
            sl = np.s_[b[0] : b[1], b[2] : b[3], b[4] : b[5]]
            self.occ_mean[0][sl] = self.occ_raw[sl]
        self._dilate(0, b)
        bm = b.copy()  # box of the bound pyramid (z never pooled)
        for h in range(1, self.levels):
            d = self.dims[h]
            b = np.array(
                [
                    b[0] // 2, min(d[0], -(-b[1] // 2)),
                    b[2] // 2, min(d[1], -(-b[3] // 2)),
                    b[4] // 2, min(d[2], -(-b[5] // 2)),
                ],
                dtype=np.int64,
            )  # fmt: skip
            K.pool2(self.occ_mean[h - 1], self.occ_mean[h], False, b)
            K.pool2(self.free_mean[h - 1], self.free_mean[h], False, b)
            bd = self.bound_level_dims[h]
            bm = np.array(
                [bm[0] // 2, min(bd[0], -(-bm[1] // 2)), bm[2] // 2, min(bd[1], -(-bm[3] // 2)),
                 bm[4], bm[5]],
                dtype=np.int64,
            )  # fmt: skip
            K.pool2_xy(self.occ_max[h - 1], self.occ_max[h], bm)
            self._dilate(h, bm)

    def _dilate(self, h: int, b: np.ndarray) -> None:
        # out cell (I + 1) depends on src cells I and I + 1: src rows [i0, i1) reach out [i0, i1 + 1)
        d = self.bound_level_dims[h]
        ob = np.array(
            [b[0], min(d[0] + 1, b[1] + 1), b[2], min(d[1] + 1, b[3] + 1), b[4], b[5]],
            dtype=np.int64,
        )
        K.dilate_xy(self.occ_max[h], self._bound_views[h], ob)
