"""Local perception grids: the evidence of the last few frames, placed by their odometry, thrown
into a small grid in the current rig frame (the grid service's own sensor model and ray code)."""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from stereogrid.geometry import GridSpec, check_rigid, invert
from stereogrid.grid import EvidenceGrid, SensorModel, Thresholds
from stereogrid.localize.cloud import LocalCloud, cloud_from_grid


@dataclass
class FrameEvidence:
    """One stereo pair's hypotheses in the world frame they were triangulated in (odometry)."""

    endpoints: np.ndarray  # (N, 3)
    left_origin: np.ndarray  # (3,)
    right_origin: np.ndarray  # (3,)
    weights: np.ndarray  # (N,) in [0, 1]
    disparities: np.ndarray  # (N,) > 0 px
    T_world_rig: np.ndarray  # the pose they were placed with
    stamp_ns: int = 0
    frame_index: int = 0

    def __post_init__(self):
        p = np.asarray(self.endpoints, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        w = np.asarray(self.weights, dtype=np.float64).reshape(-1)
        d = np.asarray(self.disparities, dtype=np.float64).reshape(-1)
        if w.shape != (n,) or d.shape != (n,):
            raise ValueError(f"weights and disparities need one value per endpoint ({n})")
        for name, a in (("endpoints", p), ("weights", w), ("disparities", d)):
            if not np.isfinite(a).all():
                raise ValueError(f"frame evidence {name} hold NaN or infinite values")
        lo = np.asarray(self.left_origin, dtype=np.float64).reshape(3)
        ro = np.asarray(self.right_origin, dtype=np.float64).reshape(3)
        if not (np.isfinite(lo).all() and np.isfinite(ro).all()):
            raise ValueError("frame evidence camera origins must be finite")
        self.endpoints, self.weights, self.disparities = p, w, d
        self.left_origin, self.right_origin = lo, ro
        self.T_world_rig = check_rigid(self.T_world_rig, "frame T_world_rig")

    def __len__(self) -> int:
        return len(self.endpoints)

    @classmethod
    def from_evidence3d(cls, ev, T_world_rig, stamp_ns: int = 0, frame_index: int = 0):
        """From stereogrid.stereo.Evidence3D (triangulated with T_world_rig)."""
        return cls(
            ev.endpoints, ev.left_origin, ev.right_origin, ev.weight, ev.disparity,
            T_world_rig, stamp_ns, frame_index,
        )  # fmt: skip

    def moved(self, T_new_old: np.ndarray) -> FrameEvidence:
        """The same evidence expressed in another frame: p_new = T_new_old p_old."""
        T = np.asarray(T_new_old)
        R, t = T[:3, :3], T[:3, 3]
        return FrameEvidence(
            self.endpoints @ R.T + t, R @ self.left_origin + t, R @ self.right_origin + t,
            self.weights, self.disparities, T @ self.T_world_rig, self.stamp_ns, self.frame_index,
        )  # fmt: skip


@dataclass(frozen=True)
class LocalGridConfig:
    """The local grid's box in the rig frame (x forward, y left, z up; metres) and its samples."""

    frames: int = 2  # the last N frames go into a local grid
    x_range: tuple[float, float] = (-0.5, 8.0)
    y_range: tuple[float, float] = (-4.0, 4.0)
    z_range: tuple[float, float] = (-1.5, 0.5)
    cell_size: float | None = None  # None: the map's
    rays: str = "thin"  # one cell wide: the positive evidence stays concentrated at the endpoint
    # the cells sampled as occupied and as free (the grid's classification, grid.Thresholds)
    thresholds: Thresholds = field(default_factory=Thresholds)
    free_weight: float = 0.05
    free_stride: int = 2

    def validate(self) -> None:
        if self.frames < 1:
            raise ValueError("local grid frames must be at least 1")
        for name in ("x_range", "y_range", "z_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"local grid {name} must be finite with min < max, got {lo, hi}")
        if self.rays not in ("fat", "thin"):
            raise ValueError(f"rays must be 'fat' or 'thin', got {self.rays!r}")

    def spec(self, cell_size: float) -> GridSpec:
        c = self.cell_size or cell_size
        lo = (self.x_range[0], self.y_range[0], self.z_range[0])
        size = (
            self.x_range[1] - self.x_range[0],
            self.y_range[1] - self.y_range[0],
            self.z_range[1] - self.z_range[0],
        )
        return GridSpec.from_extent(lo, size, c)


def local_grid(
    frames: list[FrameEvidence],
    T_world_rig: np.ndarray,
    model: SensorModel,
    spec: GridSpec,
    *,
    rays: str = "fat",
) -> EvidenceGrid:
    """An evidence grid (spec in the rig frame at T_world_rig) of the frames' evidence, each frame
    one sensing, placed relative to T_world_rig by the poses they were triangulated with."""
    T = check_rigid(T_world_rig, "T_world_rig")
    T_rig_world = invert(T)
    grid = EvidenceGrid(spec)
    for f in frames:
        if len(f) == 0:
            continue
        g = f.moved(T_rig_world)
        grid.insert_stereo(
            g.left_origin, g.right_origin, g.endpoints, np.clip(g.weights, 0, 1),
            g.disparities, model, rays=rays,
        )  # fmt: skip
    return grid


class LocalGridBuilder:
    """Keeps the last N frames' evidence and makes the local grid and its samples for the newest."""

    def __init__(self, model: SensorModel, cell_size: float, config: LocalGridConfig | None = None):
        self.config = config or LocalGridConfig()
        self.config.validate()
        if not isinstance(model, SensorModel):
            raise ValueError(f"model must be a SensorModel, got {type(model).__name__}")
        self.model = model
        self.spec = self.config.spec(cell_size)
        self.frames: collections.deque[FrameEvidence] = collections.deque(maxlen=self.config.frames)
        self.last_grid: EvidenceGrid | None = None

    def add(self, frame: FrameEvidence) -> None:
        self.frames.append(frame)

    def clear(self) -> None:
        self.frames.clear()

    def build(self) -> tuple[EvidenceGrid, LocalCloud]:
        """The local grid at the newest frame's (odometry) pose and its registration samples."""
        if not self.frames:
            raise ValueError("no frames yet: add a frame before building a local grid")
        c = self.config
        grid = local_grid(
            list(self.frames), self.frames[-1].T_world_rig, self.model, self.spec, rays=c.rays
        )
        self.last_grid = grid
        cloud = cloud_from_grid(
            grid.spec, grid.data, occ_thresh=c.thresholds.occupied, free_thresh=c.thresholds.free,
            free_weight=c.free_weight, free_stride=c.free_stride,
        )  # fmt: skip
        return grid, cloud
