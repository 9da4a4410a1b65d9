"""Continuous localization: each frame's local grid (its evidence and the last few frames', placed by
odometry) registered to the map around the odometry prediction from the last estimate."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stereogrid.grid import SensorModel
from stereogrid.localize.local import FrameEvidence, LocalGridBuilder, LocalGridConfig
from stereogrid.localize.poses import check_pose, invert
from stereogrid.localize.pyramid import MapPyramid
from stereogrid.localize.search import RefineConfig, Registration, SearchConfig, register


@dataclass(frozen=True)
class ContinuousConfig:
    window_m: float = 0.25  # search window about the odometry prediction
    window_deg: float = 6.0
    min_occupied: int = 40  # a local grid with fewer occupied samples is not registered
    # where the older frames of a local grid sit: "estimates" (their corrected poses, so that
    # odometry drift within the window does not smear the local grid) or "odometry" (as measured)
    place_with: str = "estimates"
    local: LocalGridConfig = field(default_factory=LocalGridConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)

    def validate(self) -> None:
        if not (math.isfinite(self.window_m) and self.window_m >= 0):
            raise ValueError(f"window_m must be >= 0, got {self.window_m!r}")
        if not (math.isfinite(self.window_deg) and 0 <= self.window_deg <= 180):
            raise ValueError(f"window_deg must lie in [0, 180], got {self.window_deg!r}")
        if self.place_with not in ("estimates", "odometry"):
            raise ValueError(
                f"place_with must be 'estimates' or 'odometry', got {self.place_with!r}"
            )
        self.local.validate()
        self.search.validate()
        self.refine.validate()


@dataclass
class Estimate:
    frame_index: int
    stamp_ns: int
    prior: np.ndarray
    pose: np.ndarray
    odometry: np.ndarray
    score: float
    covariance: np.ndarray
    converged: bool
    registration: Registration | None
    local_points: int
    ms: float


class ContinuousLocalizer:
    """Feed frames (their evidence placed by odometry) in order; get a pose estimate for each.

    The prior of a frame is the last estimate moved by the odometry since then
    (T_est_prev inv(T_odom_prev) T_odom); the first frame's prior is `initial` (default: its
    odometry). A registration that does not converge leaves the prior as the estimate. The local
    grid holds the last N frames, the older ones at their estimates (place_with="estimates") or
    where odometry put them relative to the newest ("odometry")."""

    def __init__(
        self,
        pyramid: MapPyramid,
        model: SensorModel,
        config: ContinuousConfig | None = None,
        initial=None,
    ):
        if not isinstance(pyramid, MapPyramid):
            raise ValueError(f"pyramid must be a MapPyramid, got {type(pyramid).__name__}")
        if pyramid.empty:
            raise ValueError("the map is empty: it holds no evidence to localize against")
        self.config = config or ContinuousConfig()
        self.config.validate()
        self.pyramid = pyramid
        self.builder = LocalGridBuilder(model, pyramid.cell_size, self.config.local)
        self.initial = None if initial is None else check_pose(initial, "initial pose")
        self.last_estimate: np.ndarray | None = None
        self.last_odometry: np.ndarray | None = None
        self.history: list[Estimate] = []

    def set_map(self, pyramid: MapPyramid) -> None:
        if pyramid.cell_size != self.pyramid.cell_size:
            raise ValueError(
                f"new map cells are {pyramid.cell_size} m, the local grids use {self.pyramid.cell_size} m"
            )
        self.pyramid = pyramid

    def reset(self, pose=None) -> None:
        """Forget the track and the buffered frames (relocalization); the next frame starts from
        pose (or its odometry)."""
        self.initial = None if pose is None else check_pose(pose, "pose")
        self.last_estimate = None
        self.last_odometry = None
        self.builder.clear()

    def predict(self, T_odom: np.ndarray) -> np.ndarray:
        if self.last_estimate is None:
            return self.initial.copy() if self.initial is not None else T_odom.copy()
        return self.last_estimate @ invert(self.last_odometry) @ T_odom

    def correction(self) -> np.ndarray:
        """T_world_odom: what maps odometry poses onto the map (identity before the first frame)."""
        if self.last_estimate is None:
            return np.eye(4)
        return self.last_estimate @ invert(self.last_odometry)

    def step(self, frame: FrameEvidence) -> Estimate:
        t = time.perf_counter()
        c = self.config
        T_odom = frame.T_world_rig
        prior = self.predict(T_odom)
        if c.place_with == "estimates":
            frame = frame.moved(prior @ invert(T_odom))  # odometry world -> map, at the prediction
        self.builder.add(frame)
        _, cloud = self.builder.build()
        reg = None
        pose, score, cov, ok = prior, 0.0, np.full((6, 6), np.inf), False
        if cloud.n_occupied >= c.min_occupied:
            reg = register(
                self.pyramid, cloud, prior, window_m=c.window_m, window_deg=c.window_deg,
                search=c.search, refine=c.refine,
            )  # fmt: skip
            if reg.converged:
                pose, score, cov, ok = reg.pose, reg.score, reg.covariance, True
            else:
                score = reg.score
        if c.place_with == "estimates":
            self.builder.frames[-1] = frame.moved(pose @ invert(prior))
        self.last_estimate = pose
        self.last_odometry = T_odom
        est = Estimate(
            frame_index=frame.frame_index,
            stamp_ns=frame.stamp_ns,
            prior=prior,
            pose=pose,
            odometry=T_odom,
            score=float(score),
            covariance=cov,
            converged=ok,
            registration=reg,
            local_points=len(cloud),
            ms=(time.perf_counter() - t) * 1e3,
        )
        self.history.append(est)
        return est
