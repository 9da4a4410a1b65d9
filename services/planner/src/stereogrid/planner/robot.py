"""The robot's shape as voxel templates at a map's cell size, one per heading.

A RobotShape is boxes and vertical cylinders in the robot frame (x forward, y left, z up, metres,
z = 0 on the ground), each with an occupancy probability, or a voxel grid read from a file.
`RobotShape.templates(cell_size)` rasterizes it for `n_headings` headings about z: voxel (di, dj, dk)
holds the mean occupancy over sub-samples of the cell at that offset from the anchor cell, the robot's
origin at the anchor cell's centre in x and y and at the bottom of the ground layer in z. A pose is
placed at the cell holding its (x, y) and at the nearest template heading, so placement is
quantized to half a cell and half a heading step.

Templates are stored by column: each (di, dj) column is one run of voxels along z (z is the map's
fastest axis, so a run is contiguous in memory). For the coarse-to-fine bounds each heading also
holds, for every pyramid level l and every phase of the anchor inside a 2^l block, the robot's
occupancy mass summed over each 2^l x 2^l block of columns.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereogrid.planner import _kernels as K

_EMPTY7 = np.zeros((0, 7), dtype=np.float64)
_EMPTY6 = np.zeros((0, 6), dtype=np.float64)
_NO_VOX = np.zeros((1, 1, 1), dtype=np.float32)
N_HEADINGS = 64  # templates: headings over the full turn
LEVELS = 4  # templates: coarse-to-fine pyramid levels above the voxels


def _finite(name: str, a: np.ndarray) -> None:
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or infinite values")


@dataclass(frozen=True)
class RobotShape:
    """boxes (B, 7): min xyz, max xyz, probability; cylinders (C, 6): base centre xyz, radius,
    height, probability; or voxels (a, b, c) probabilities with voxel_origin (robot-frame position of
    voxel (0, 0, 0)'s corner) and voxel_size."""

    boxes: np.ndarray = field(default_factory=lambda: _EMPTY7)
    cylinders: np.ndarray = field(default_factory=lambda: _EMPTY6)
    voxels: np.ndarray | None = None
    voxel_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    voxel_size: float = 0.0
    name: str = "robot"

    def __post_init__(self) -> None:
        boxes = (
            np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7)
            if np.size(self.boxes)
            else _EMPTY7
        )
        cyls = (
            np.asarray(self.cylinders, dtype=np.float64).reshape(-1, 6)
            if np.size(self.cylinders)
            else _EMPTY6
        )
        _finite("robot boxes", boxes)
        _finite("robot cylinders", cyls)
        if (boxes[:, 3:6] <= boxes[:, 0:3]).any():
            raise ValueError("every robot box needs max_corner > min_corner on all three axes")
        if (cyls[:, 3] <= 0).any() or (cyls[:, 4] <= 0).any():
            raise ValueError("every robot cylinder needs a positive radius and height")
        probs = np.concatenate([boxes[:, 6], cyls[:, 5]])
        if ((probs <= 0) | (probs > 1)).any():
            raise ValueError("robot primitive probabilities must lie in (0, 1]")
        if self.voxels is not None:
            vox = np.asarray(self.voxels, dtype=np.float32)
            if vox.ndim != 3 or min(vox.shape) < 1:
                raise ValueError(f"robot voxels must be a 3D array, got shape {vox.shape}")
            _finite("robot voxels", vox)
            if ((vox < 0) | (vox > 1)).any():
                raise ValueError("robot voxel probabilities must lie in [0, 1]")
            if not (vox > 0).any():
                raise ValueError("robot voxel grid is empty (no cell above 0)")
            if not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
                raise ValueError(f"voxel_size must be positive, got {self.voxel_size!r}")
            vo = np.asarray(self.voxel_origin, dtype=np.float64).reshape(-1)
            if vo.shape != (3,) or not np.isfinite(vo).all():
                raise ValueError("voxel_origin must be three finite numbers")
            object.__setattr__(self, "voxels", np.ascontiguousarray(vox))
            object.__setattr__(self, "voxel_origin", tuple(float(v) for v in vo))
        elif len(boxes) + len(cyls) == 0:
            raise ValueError("a robot shape needs at least one box, cylinder or a voxel grid")
        object.__setattr__(self, "boxes", np.ascontiguousarray(boxes))
        object.__setattr__(self, "cylinders", np.ascontiguousarray(cyls))

    # ------------------------------------------------------------ construction
    @classmethod
    def box(cls, length: float, width: float, height: float, clearance: float = 0.05,
            probability: float = 1.0, name: str = "box") -> RobotShape:  # fmt: skip
        """A box centred on the robot origin in x and y, from `clearance` to `clearance + height`."""
        return cls(
            boxes=np.array(
                [
                    [
                        -length / 2,
                        -width / 2,
                        clearance,
                        length / 2,
                        width / 2,
                        clearance + height,
                        probability,
                    ]
                ]
            ),
            name=name,
        )

    @classmethod
    def load(cls, path) -> RobotShape:
        """A voxel file: .npz with `probability` (a, b, c) in [0, 1], `voxel_size` (m) and `origin`
        (robot-frame position of voxel (0, 0, 0)'s corner)."""
        path = Path(path)
        if not path.exists():
            raise ValueError(f"robot voxel file {path} does not exist")
        try:
            with np.load(path) as f:
                vox = f["probability"]
                size = float(f["voxel_size"])
                origin = tuple(np.asarray(f["origin"], dtype=np.float64).reshape(3))
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(
                f"robot voxel file {path} needs probability, voxel_size and origin: {exc}"
            ) from None
        return cls(voxels=vox, voxel_origin=origin, voxel_size=size, name=path.stem)

    def save(self, path, cell_size: float) -> None:
        """Write the shape as a voxel file at cell_size (heading 0)."""
        t = self.templates(cell_size, n_headings=1)
        dense = t.dense(0)
        np.savez_compressed(
            path,
            probability=dense,
            voxel_size=cell_size,
            origin=np.array(
                [
                    (-t.radius_cells - 0.5) * cell_size,
                    (-t.radius_cells - 0.5) * cell_size,
                    t.kz0 * cell_size,
                ]
            ),
        )

    # ------------------------------------------------------------ geometry
    def extent(self) -> tuple[float, float, float]:
        """(xy radius about the origin, z min, z max) in metres."""
        rad, zlo, zhi = 0.0, math.inf, -math.inf
        b = self.boxes
        if len(b):
            corners = np.stack(
                [
                    np.maximum(np.abs(b[:, 0]), np.abs(b[:, 3])),
                    np.maximum(np.abs(b[:, 1]), np.abs(b[:, 4])),
                ],
                axis=1,
            )
            rad = max(rad, float(np.hypot(corners[:, 0], corners[:, 1]).max()))
            zlo, zhi = min(zlo, float(b[:, 2].min())), max(zhi, float(b[:, 5].max()))
        c = self.cylinders
        if len(c):
            rad = max(rad, float((np.hypot(c[:, 0], c[:, 1]) + c[:, 3]).max()))
            zlo = min(zlo, float(c[:, 2].min()))
            zhi = max(zhi, float((c[:, 2] + c[:, 4]).max()))
        if self.voxels is not None:
            occ = np.argwhere(self.voxels > 0)
            lo = np.asarray(self.voxel_origin) + occ.min(axis=0) * self.voxel_size
            hi = np.asarray(self.voxel_origin) + (occ.max(axis=0) + 1) * self.voxel_size
            cx = np.array([lo[0], hi[0]])
            cy = np.array([lo[1], hi[1]])
            rad = max(rad, float(np.hypot(np.abs(cx).max(), np.abs(cy).max())))
            zlo, zhi = min(zlo, float(lo[2])), max(zhi, float(hi[2]))
        return rad, zlo, zhi

    def key(self) -> str:
        h = hashlib.sha1()
        for a in (self.boxes, self.cylinders):
            h.update(np.ascontiguousarray(a).tobytes())
        if self.voxels is not None:
            h.update(self.voxels.tobytes())
            h.update(np.asarray([*self.voxel_origin, self.voxel_size]).tobytes())
        return h.hexdigest()

    def footprint(self, cell_size: float) -> RobotShape:
        """The shape flattened to its plan view: one layer of cells at the ground (for 2D checks)."""
        if self.voxels is not None:
            flat = self.voxels.max(axis=2, keepdims=True)
            return RobotShape(
                voxels=flat, voxel_origin=(*self.voxel_origin[:2], 0.0),
                voxel_size=self.voxel_size, name=f"{self.name}_2d",
            )  # fmt: skip
        b = self.boxes.copy()
        b[:, 2], b[:, 5] = 0.0, cell_size
        c = self.cylinders.copy()
        c[:, 2], c[:, 4] = 0.0, cell_size
        return RobotShape(boxes=b, cylinders=c, name=f"{self.name}_2d")

    # ------------------------------------------------------------ templates
    def templates(self, cell_size: float, n_headings: int = N_HEADINGS, levels: int = LEVELS,
                  subsamples: tuple[int, int] = (4, 2)) -> RobotTemplates:  # fmt: skip
        cs = float(cell_size)
        if not (math.isfinite(cs) and cs > 0):
            raise ValueError(f"cell_size must be positive, got {cell_size!r}")
        if not (isinstance(n_headings, (int, np.integer)) and 1 <= n_headings <= 1024):
            raise ValueError(f"n_headings must be an integer in 1..1024, got {n_headings!r}")
        if not (isinstance(levels, (int, np.integer)) and 0 <= levels <= 8):
            raise ValueError(f"levels must be an integer in 0..8, got {levels!r}")
        sxy, sz = (int(v) for v in subsamples)
        if sxy < 1 or sz < 1:
            raise ValueError("subsamples must be positive")
        rad, zlo, zhi = self.extent()
        if zlo < 0:
            raise ValueError(f"the robot reaches {zlo:.3f} m, below the ground (z = 0)")
        if not max(rad, zhi) / cs < 1e6:  # a tiny cell (1e-313 m, found by tests/properties)
            raise ValueError(  # made the cell counts infinite
                f"robot of {max(rad, zhi):.3g} m is too large for cells of {cs:.3g} m"
            )
        R = math.ceil(rad / cs) + 1
        kz0 = math.floor(zlo / cs)
        nzr = max(1, math.ceil(zhi / cs) - kz0)
        W = 2 * R + 1
        if W * W * nzr * n_headings > 400_000_000:
            raise ValueError(
                f"robot of {W} x {W} x {nzr} cells at {n_headings} headings is too large"
            )
        out = np.zeros((n_headings, W, W, nzr), dtype=np.float32)
        if self.voxels is not None:
            K.rasterize(1, _EMPTY7, _EMPTY6, self.voxels, np.asarray(self.voxel_origin),
                        self.voxel_size, cs, n_headings, R, kz0, nzr, sxy, sz, out)  # fmt: skip
        else:
            K.rasterize(0, self.boxes, self.cylinders, _NO_VOX, np.zeros(3), 1.0, cs,
                        n_headings, R, kz0, nzr, sxy, sz, out)  # fmt: skip
        return RobotTemplates.from_dense(out, cs, R, kz0, levels, name=self.name, key=self.key(),
                                         radius_m=rad)  # fmt: skip


def _column_order(di: np.ndarray, dj: np.ndarray) -> np.ndarray:
    """Spread columns so that early ones cover the whole footprint: every 4th first, then 2nd..."""

    def rank(v):
        v = v & 3
        return np.where(v == 0, 0, np.where(v == 2, 1, 2))

    return np.lexsort((dj, di, rank(dj), rank(di)))


@dataclass
class RobotTemplates:
    """Column templates for n headings (see the module text). All arrays are C-contiguous."""

    cell_size: float
    n_headings: int
    radius_cells: int  # R: every column offset lies within [-R, R]
    kz0: int  # lowest template layer above the ground layer
    nz: int  # template layers
    levels: int
    col_start: np.ndarray  # (nh + 1,) int64
    col_di: np.ndarray  # int32
    col_dj: np.ndarray
    col_k0: np.ndarray  # first layer of the run, relative to the ground layer
    col_n: np.ndarray
    col_rs: np.ndarray  # int64 start of the run in r
    col_m: np.ndarray  # float64 occupancy mass of the column
    r: np.ndarray  # float64 voxel occupancy
    c_base: np.ndarray  # (levels + 1,) int64: first template index of each level
    c_start: np.ndarray  # int64
    c_ci: np.ndarray  # int32 block offsets
    c_cj: np.ndarray
    c_m: np.ndarray  # float64 block mass
    name: str = "robot"
    key: str = ""
    radius_m: float = 0.0
    _core: object = field(default=None, repr=False, compare=False)

    def core(self) -> RobotTemplates | None:
        """One template holding, per voxel, the least occupancy over all headings: it lies inside
        the robot at every heading, so its collision probability bounds every heading's from
        below (None when no voxel is common to all headings). Cached."""
        if self._core is None:
            m = self.dense(0)
            for h in range(1, self.n_headings):
                np.minimum(m, self.dense(h), out=m)
            try:
                self._core = RobotTemplates.from_dense(
                    m[None], self.cell_size, self.radius_cells, self.kz0, self.levels,
                    name=f"{self.name}_core", key=f"{self.key}_core", radius_m=self.radius_m,
                )  # fmt: skip
            except ValueError:
                self._core = False
        return self._core or None

    @property
    def k_band(self) -> tuple[int, int]:
        """Layers [lo, hi) relative to the ground layer that some column touches."""
        return int(self.col_k0.min()), int((self.col_k0 + self.col_n).max())

    @property
    def voxels_per_heading(self) -> float:
        return float(len(self.r) / self.n_headings)

    def heading_index(self, yaw: float) -> int:
        return int(K.heading_index(float(yaw), self.n_headings))

    def heading_yaw(self, h: int) -> float:
        return 2.0 * math.pi * h / self.n_headings

    def voxels(self, h: int) -> tuple[np.ndarray, np.ndarray]:
        """(offsets (M, 3) di, dj, dk relative to the anchor and ground layer, occupancy (M,))."""
        a, b = int(self.col_start[h]), int(self.col_start[h + 1])
        n = self.col_n[a:b].astype(np.int64)
        di = np.repeat(self.col_di[a:b], n)
        dj = np.repeat(self.col_dj[a:b], n)
        starts = np.repeat(self.col_k0[a:b].astype(np.int64), n)
        within = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        dk = starts + within
        rs = np.repeat(self.col_rs[a:b], n) + within
        r = self.r[rs]
        keep = r > 0
        return np.stack([di, dj, dk], axis=1)[keep], r[keep]

    def dense(self, h: int) -> np.ndarray:
        off, r = self.voxels(h)
        R = self.radius_cells
        out = np.zeros((2 * R + 1, 2 * R + 1, self.nz), dtype=np.float32)
        out[off[:, 0] + R, off[:, 1] + R, off[:, 2] - self.kz0] = r
        return out

    @classmethod
    def from_dense(cls, dense: np.ndarray, cs: float, R: int, kz0: int, levels: int,
                   name: str = "robot", key: str = "", radius_m: float = 0.0) -> RobotTemplates:  # fmt: skip
        nh, _W, _, nzr = dense.shape
        occ = dense > 0
        if not occ.any():
            raise ValueError(
                f"the robot covers no cell at cell size {cs} m (is it smaller than a cell?)"
            )
        starts, di_l, dj_l, k0_l, n_l, rs_l, m_l, r_parts = [0], [], [], [], [], [], [], []
        r_total = 0
        for h in range(nh):
            o = occ[h]
            has = o.any(axis=2)
            first = np.argmax(o, axis=2)
            last = nzr - 1 - np.argmax(o[:, :, ::-1], axis=2)
            a_idx, b_idx = np.nonzero(has)
            di = (a_idx - R).astype(np.int32)
            dj = (b_idx - R).astype(np.int32)
            order = _column_order(di, dj)
            a_idx, b_idx, di, dj = a_idx[order], b_idx[order], di[order], dj[order]
            f = first[a_idx, b_idx]
            n = (last[a_idx, b_idx] - f + 1).astype(np.int32)
            # ragged gather of the runs
            tot = int(n.sum())
            within = np.arange(tot) - np.repeat(np.cumsum(n) - n, n)
            rr = dense[h][np.repeat(a_idx, n), np.repeat(b_idx, n), np.repeat(f, n) + within]
            rr = rr.astype(np.float64)
            rs = (r_total + np.cumsum(n) - n).astype(np.int64)
            m = np.add.reduceat(rr, np.cumsum(n) - n) if len(n) else np.zeros(0)
            r_total += tot
            di_l.append(di)
            dj_l.append(dj)
            k0_l.append((f + kz0).astype(np.int32))
            n_l.append(n)
            rs_l.append(rs)
            m_l.append(m)
            r_parts.append(rr)
            starts.append(starts[-1] + len(n))
        t = cls(
            cell_size=cs, n_headings=nh, radius_cells=R, kz0=kz0, nz=nzr, levels=levels,
            col_start=np.asarray(starts, dtype=np.int64),
            col_di=np.ascontiguousarray(np.concatenate(di_l)),
            col_dj=np.ascontiguousarray(np.concatenate(dj_l)),
            col_k0=np.ascontiguousarray(np.concatenate(k0_l)),
            col_n=np.ascontiguousarray(np.concatenate(n_l)),
            col_rs=np.ascontiguousarray(np.concatenate(rs_l)),
            col_m=np.ascontiguousarray(np.concatenate(m_l)),
            r=np.ascontiguousarray(np.concatenate(r_parts)),
            c_base=np.zeros(levels + 1, dtype=np.int64), c_start=np.zeros(1, dtype=np.int64),
            c_ci=np.zeros(0, dtype=np.int32), c_cj=np.zeros(0, dtype=np.int32),
            c_m=np.zeros(0, dtype=np.float64), name=name, key=key, radius_m=radius_m,
        )  # fmt: skip
        t._build_coarse()
        return t

    def _build_coarse(self) -> None:
        """Block masses for every level, heading and anchor phase: entry offsets are block
        offsets from the anchor's block, ((phase + d) >> l)."""
        nh, L = self.n_headings, self.levels
        base = np.zeros(L + 1, dtype=np.int64)
        total = 0
        for lv in range(1, L + 1):
            base[lv] = total
            total += nh * 4**lv
        counts = np.zeros(total, dtype=np.int64)
        ci_parts, cj_parts, m_parts, idx_parts = [], [], [], []
        for lv in range(1, L + 1):
            side = 1 << lv
            ph = np.arange(side)
            for h in range(nh):
                a, b = int(self.col_start[h]), int(self.col_start[h + 1])
                di = self.col_di[a:b].astype(np.int64)
                dj = self.col_dj[a:b].astype(np.int64)
                m = self.col_m[a:b]
                ci = (ph[:, None] + di[None, :]) >> lv  # (side, ncol)
                cj = (ph[:, None] + dj[None, :]) >> lv
                lo_i, lo_j = int(ci.min()), int(cj.min())
                span_i, span_j = int(ci.max()) - lo_i + 1, int(cj.max()) - lo_j + 1
                # key over (px, py, ci, cj)
                key = (
                    ((ph[:, None, None] * side + ph[None, :, None]) * span_i
                     + (ci[:, None, :] - lo_i)) * span_j + (cj[None, :, :] - lo_j)
                )  # fmt: skip
                mass = np.broadcast_to(m[None, None, :], key.shape)
                sums = np.bincount(key.reshape(-1), weights=mass.reshape(-1),
                                   minlength=side * side * span_i * span_j)  # fmt: skip
                nz = np.nonzero(sums > 0)[0]
                phase = nz // (span_i * span_j)
                rest = nz % (span_i * span_j)
                idx = base[lv] + h * side * side + phase
                idx_parts.append(idx)
                ci_parts.append((rest // span_j + lo_i).astype(np.int32))
                cj_parts.append((rest % span_j + lo_j).astype(np.int32))
                m_parts.append(sums[nz])
        if total:
            idx = np.concatenate(idx_parts)
            order = np.argsort(idx, kind="stable")
            np.add.at(counts, idx, 1)
            self.c_ci = np.ascontiguousarray(np.concatenate(ci_parts)[order])
            self.c_cj = np.ascontiguousarray(np.concatenate(cj_parts)[order])
            self.c_m = np.ascontiguousarray(np.concatenate(m_parts)[order])
        self.c_base = base
        self.c_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
