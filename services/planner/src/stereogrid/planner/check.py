"""Collision probability of a robot at poses and along paths, coarse to fine or dense.

At a pose, P = 1 - prod(1 - p_map * p_robot) over the cells the robot's voxels overlap, computed as
S = sum log(1 - p_map * p_robot), P = 1 - exp(S).

Coarse to fine (method "c2f"): for the robot's height band the map is max-pooled over z per column
and then over 2^l x 2^l blocks of columns. Because every term is <= 0 and log(1 - p r) >= r log(1 - p),
sum over blocks of (robot mass in the block) * log(1 - max p of the block) is a lower bound of S at
every level, so a pose whose coarsest bound lies below the threshold is certified conflict-free
without looking further. Only poses whose bound crosses the threshold go down a level; at the column
level, columns whose bound is negligible keep it and the others are summed exactly per voxel, which
gives both a lower and an upper bound of S. A pose is exact where neither bound decides it
(`exact=True` asks for the exact value whenever a pose is not certified below the threshold).

Dense (method "dense"): every voxel at every pose, no pyramid: the brute-force reference.

Verdicts compare S with log(1 - threshold) with a relative slack of 1e-9 on the conservative side,
so the coarse-to-fine verdict cannot miss a conflict that the dense sum (added in another order) finds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.geometry.path2d import Path, sample_path
from stereogrid.planner import _kernels as K
from stereogrid.planner.cmap import CollisionMap
from stereogrid.planner.robot import RobotTemplates

KIND_UPPER, KIND_EXACT, KIND_LOWER, KIND_NONE = (
    K.KIND_UPPER,
    K.KIND_EXACT,
    K.KIND_LOWER,
    K.KIND_NONE,
)
_MODES = {("c2f", False): 0, ("c2f", True): 1, ("dense", False): 2, ("dense", True): 2}


@dataclass
class PoseChecks:
    """Per pose: probability (exact, or the bound that decided it), kind (KIND_*), the pyramid level
    that decided it (0 = columns / voxels), whether it is a conflict."""

    poses: np.ndarray
    probabilities: np.ndarray
    log_free: np.ndarray
    kind: np.ndarray
    level: np.ndarray
    threshold: float
    first_conflict: int

    @property
    def conflict(self) -> np.ndarray:
        t = _t_log(self.threshold)
        return (self.kind == KIND_LOWER) | (
            (self.kind == KIND_EXACT) & (self.log_free <= t + _slack(t))
        )

    @property
    def collision_free(self) -> bool:
        return self.first_conflict < 0

    @property
    def max_probability(self) -> float:
        ok = self.kind != KIND_NONE
        return float(self.probabilities[ok].max()) if ok.any() else 0.0

    @property
    def evaluated(self) -> int:
        return int((self.kind != KIND_NONE).sum())


@dataclass
class PathCheckResult(PoseChecks):
    segment: np.ndarray | None = None


def _t_log(threshold: float) -> float:
    return -math.inf if threshold >= 1.0 else math.log1p(-threshold)


def _slack(t_log: float) -> float:
    return 1e-9 * (1.0 + abs(t_log)) if math.isfinite(t_log) else 0.0


def validate_threshold(threshold: float) -> float:
    thr = float(threshold)
    if not (math.isfinite(thr) and 0.0 < thr <= 1.0):
        raise ValueError(f"threshold must lie in (0, 1], got {threshold!r}")
    return thr


class Checker:
    """A robot's templates bound to a collision map: checks poses and paths."""

    def __init__(
        self, cmap: CollisionMap, templates: RobotTemplates, *, spacing: float | None = None
    ):
        if not isinstance(cmap, CollisionMap):
            raise ValueError(f"cmap must be a CollisionMap, got {type(cmap).__name__}")
        if not isinstance(templates, RobotTemplates):
            raise ValueError(f"templates must be RobotTemplates, got {type(templates).__name__}")
        self.cmap = cmap
        self.t = templates
        self.band = cmap.band(templates)
        cs = cmap.spec.cell_size
        self.spacing = cs if spacing is None else float(spacing)
        if not (math.isfinite(self.spacing) and 0 < self.spacing <= cs * (1 + 1e-9)):
            raise ValueError(f"pose spacing must lie in (0, cell size {cs}], got {spacing!r}")
        self.radius = max(templates.radius_m, cs)
        self.cols_per_heading = max(1.0, (len(templates.col_m)) / templates.n_headings)
        self._core: Checker | bool | None = None
        self._lo = cmap.spec.min_corner[:2]
        self._hi = cmap.spec.max_corner[:2]

    def core(self) -> Checker | None:
        """A checker of the robot's heading-independent core (see RobotTemplates.core): where it
        conflicts, the robot conflicts at every heading. Cached; None when the core is empty."""
        if self._core is None:
            c = self.t.core()
            self._core = Checker(self.cmap, c, spacing=self.spacing) if c is not None else False
        return self._core or None

    # ------------------------------------------------------------ poses
    def _inside_fast(self, p: np.ndarray) -> bool:
        """All of the finite poses p inside the grid (four comparisons on the extremes)."""
        if len(p) == 0:
            return True
        lo, hi = self._lo, self._hi
        mn = p[:, :2].min(axis=0)
        mx = p[:, :2].max(axis=0)
        return bool(mn[0] >= lo[0] and mn[1] >= lo[1] and mx[0] < hi[0] and mx[1] < hi[1])

    def validate_poses(self, poses) -> np.ndarray:
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim == 1 and p.shape == (3,):
            p = p[None]
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses must be an (N, 3) array of x, y, yaw, got shape {p.shape}")
        bad = ~np.isfinite(p).all(axis=1)
        if bad.any():
            raise ValueError(f"{int(bad.sum())} of {len(p)} poses hold NaN or infinite values "
                             f"(first: pose {int(np.argmax(bad))})")  # fmt: skip
        inside = self.cmap.inside(p[:, :2])
        if not inside.all():
            q = int(np.argmax(~inside))
            lo = self.cmap.spec.min_corner[:2]
            hi = self.cmap.spec.max_corner[:2]
            raise ValueError(
                f"{int((~inside).sum())} of {len(p)} poses lie outside the grid "
                f"[{lo[0]:g}, {hi[0]:g}) x [{lo[1]:g}, {hi[1]:g}); first: pose {q} at "
                f"({p[q, 0]:.3f}, {p[q, 1]:.3f})"
            )
        return np.ascontiguousarray(p)

    def eps_col(self, t_log: float) -> float:
        if not math.isfinite(t_log):
            return 1e-12
        return 0.1 * abs(t_log) / self.cols_per_heading

    def _run(self, poses, threshold, method, exact, stop_at_first, out=None):
        if (method, bool(exact)) not in _MODES:
            raise ValueError(f"method must be 'c2f' or 'dense', got {method!r}")
        thr = validate_threshold(threshold)
        mode = _MODES[(method, bool(exact))]
        t = _t_log(thr)
        n = len(poses)
        s = np.zeros(n, dtype=np.float64)
        kind = np.full(n, KIND_NONE, dtype=np.int8)
        level = np.zeros(n, dtype=np.int8)
        tp, b, m = self.t, self.band, self.cmap
        ox, oy = m.spec.origin[0], m.spec.origin[1]
        first = K.check_poses(
            poses, ox, oy, m.spec.cell_size, mode, bool(stop_at_first), t, _slack(t),
            self.eps_col(t), m.L, m.p, m.prior, m.kg,
            tp.col_start, tp.col_di, tp.col_dj, tp.col_k0, tp.col_n, tp.col_rs, tp.col_m, tp.r,
            b.band, b.lv_off, b.lv_ny, b.pad, b.levels,
            tp.c_base, tp.c_start, tp.c_ci, tp.c_cj, tp.c_m, tp.n_headings, s, kind, level,
        )  # fmt: skip
        prob = -np.expm1(s)
        prob[kind == KIND_NONE] = np.nan
        return s, prob, kind, level, int(first), thr

    def check_poses(self, poses, threshold: float, *, method: str = "c2f", exact: bool = False,
                    stop_at_first: bool = False) -> PoseChecks:  # fmt: skip
        p = self.validate_poses(poses)
        s, prob, kind, level, first, thr = self._run(p, threshold, method, exact, stop_at_first)
        return PoseChecks(p, prob, s, kind, level, thr, first)

    def probability(self, pose, *, method: str = "dense") -> float:
        """The exact collision probability of one pose."""
        r = self.check_poses(np.asarray(pose, dtype=np.float64).reshape(1, 3), 1.0,
                             method=method, exact=True)  # fmt: skip
        return float(r.probabilities[0])

    # ------------------------------------------------------------ paths
    def sample(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(path, Path):
            raise ValueError(f"path must be a Path, got {type(path).__name__}")
        return sample_path(path, self.spacing, self.radius)

    def check_path(self, path: Path, threshold: float, *, method: str = "c2f", exact: bool = False,
                   stop_at_first: bool = False) -> PathCheckResult:  # fmt: skip
        """The swept volume of the robot along the path: every sampled pose's collision probability,
        its maximum and the first pose at or above the threshold."""
        poses, seg = self.sample(path)  # finite: the path was validated
        p = poses if self._inside_fast(poses) else self.validate_poses(poses)
        s, prob, kind, level, first, thr = self._run(p, threshold, method, exact, stop_at_first)
        return PathCheckResult(p, prob, s, kind, level, thr, first, seg)

    def driven(self, poses) -> Checker:
        """This robot on the map with its swept body along `poses` ((N, 3) x, y, yaw in the order
        driven, straight between them) carved free: the volume it has occupied holds nothing."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        p = p[self.cmap.inside(p[:, :2])]  # outside the map there is nothing to carve
        if len(p) == 0:
            return self
        sampled = self.sample(Path.through(p))[0] if len(p) > 1 else p
        sampled = sampled[self.cmap.inside(sampled[:, :2])]
        cells, occupancy, _ = self.swept_volume(sampled)
        return Checker(self.cmap.carved(cells[occupancy > 0]), self.t, spacing=self.spacing)

    # ------------------------------------------------------------ swept volume
    def swept_volume(self, poses, probabilities=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cells (M, 3) the robot overlaps along the poses, max robot occupancy per cell, max
        collision probability of the poses that cover each cell) — for display."""
        p = self.validate_poses(poses)
        cs = self.cmap.spec.cell_size
        o = np.asarray(self.cmap.spec.origin)
        anchors = np.floor((p[:, :2] - o[:2]) / cs).astype(np.int64)
        hs = np.array([self.t.heading_index(y) for y in p[:, 2]])
        probs = (
            np.zeros(len(p))
            if probabilities is None
            else np.nan_to_num(np.asarray(probabilities, dtype=np.float64), nan=0.0)
        )
        cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        cells, occ, pr = [], [], []
        for q in range(len(p)):
            h = int(hs[q])
            if h not in cache:
                cache[h] = self.t.voxels(h)
            off, r = cache[h]
            c = off.copy()
            c[:, 0] += anchors[q, 0]
            c[:, 1] += anchors[q, 1]
            c[:, 2] += self.cmap.kg
            cells.append(c)
            occ.append(r)
            pr.append(np.full(len(r), probs[q]))
        if not cells:
            return np.zeros((0, 3), np.int64), np.zeros(0), np.zeros(0)
        c = np.concatenate(cells)
        dims = np.asarray(self.cmap.dims)
        keep = np.all((c >= 0) & (c < dims), axis=1)
        c, r, q = c[keep], np.concatenate(occ)[keep], np.concatenate(pr)[keep]
        lin = np.ravel_multi_index(c.T, tuple(dims))
        uniq, inv = np.unique(lin, return_inverse=True)
        rmax = np.zeros(len(uniq))
        pmax = np.zeros(len(uniq))
        np.maximum.at(rmax, inv, r)
        np.maximum.at(pmax, inv, q)
        return np.stack(np.unravel_index(uniq, tuple(dims)), axis=1), rmax, pmax


@dataclass
class TruthCheck:
    """A plan's swept volume against a ground-truth occupancy grid."""

    meets_obstacle: bool  # some sampled pose's robot volume holds a truly occupied cell
    first_conflict: int  # index into poses of the first such pose, -1 when none
    max_probability: float  # at the truth's certainty: ~1 where the robot meets an obstacle
    poses: np.ndarray  # (N, 3) the sampled poses of the path


def truth_map(
    occupied: np.ndarray, spec: GridSpec, *, ground_z: float | None = None
) -> CollisionMap:
    """A ground-truth occupancy grid (bool, spec's dims) as a CollisionMap: its occupied cells
    at the truth's certainty, every other cell, seen or not, truly free."""
    occupied = np.asarray(occupied, dtype=bool)
    if occupied.shape != tuple(spec.dims):
        raise ValueError(f"occupied has shape {occupied.shape}, the spec {tuple(spec.dims)}")
    p = np.where(occupied, np.float32(0.999), np.float32(1e-6)).astype(np.float32)
    return CollisionMap(p, spec, unknown_prior=0.5, ground_z=ground_z)


def check_against_truth(waypoints, shape, occupied: np.ndarray, spec: GridSpec, *,
                        ground_z: float | None = None, n_headings: int = 64,
                        levels: int = 3) -> TruthCheck:  # fmt: skip
    """Whether the robot `shape`, driven straight through `waypoints` ((N, 3) x, y, yaw, as a Plan
    holds them), meets a cell of `occupied` (bool, spec's dims; e.g. a sim scene's exact
    ground_truth_grid): every other cell, seen or not, is truly free here."""
    cmap = truth_map(occupied, spec, ground_z=ground_z)
    pts = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("a plan with no poses has no swept volume to check")
    ch = Checker(cmap, shape.templates(spec.cell_size, n_headings, levels))
    if len(pts) == 1:
        r = ch.check_poses(pts, 0.5, exact=True)
        return TruthCheck(not r.collision_free, int(r.first_conflict), r.max_probability, pts)
    r = ch.check_path(Path.through(pts), 0.5, exact=True)
    return TruthCheck(
        not r.collision_free, int(r.first_conflict), float(r.max_probability), r.poses
    )
