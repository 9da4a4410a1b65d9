"""Continuous localization: each frame's local grid (its evidence and the last few frames', placed by
odometry) registered to the map around the odometry prediction from the last estimate.

With `fuse` (the default) the track is a Kalman filter on (x, y, yaw): the prediction carries the
last estimate's covariance plus the odometry's error model over the distance driven; a converged
registration (its curvature covariance times `covariance_scale`) is fused with it; a registration
whose innovation fails the `gate` (chi-square, 3 dof) is rejected and the frame propagated with
odometry. z, roll and pitch come from the registration (held near the prior by the refinement)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stereogrid.geometry import check_rigid, invert, rot_z, yaw_of
from stereogrid.grid import SensorModel
from stereogrid.localize.local import FrameEvidence, LocalGridBuilder, LocalGridConfig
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
    # the filter (see the module docstring); off: each converged registration is the estimate
    fuse: bool = True
    # odometry error model, one standard deviation per metre driven (translation as a fraction of
    # the distance, heading in degrees), with a floor per frame so a standing robot's estimate
    # does not freeze
    odom_sigma_frac: float = 0.02
    odom_sigma_deg_per_m: float = 0.5
    odom_floor_m: float = 0.002
    odom_floor_deg: float = 0.05
    # the refinement's covariance treats every sample as independent; neighbouring samples read
    # the same map cells and share their errors. Measured on the taught pass itself (office seed 0
    # frames against the seed-0 map, single-frame local grids refined from the true pose): mean
    # normalised error squared 8.5 on 3 dof, so the covariance is about 3 times too small
    covariance_scale: float = 3.0
    # and however well the samples agree, a registration on a lattice of cells is not trusted
    # below this standard deviation (cells) in x and y: that of a uniform error over one cell; in
    # yaw, that much at the occupied samples' rms distance from the rig
    min_sigma_cells: float = 1.0 / math.sqrt(12.0)
    gate: float = 16.27  # chi-square 3 dof, 99.9 %
    # after this many frames in a row propagated with odometry because their registration failed
    # the gate, the next converged registration restarts the track (the odometry, not the map,
    # may be what went wrong: a slip, or an error model that is too optimistic)
    max_gated: int = 2
    # one frame per local grid: the newest frame sits at the prediction, so the one before sits
    # where the odometry step puts it relative to the newest (in both place_with modes), and a
    # step of the office's drift (2 % and 0.25 deg over 0.5 m) misplaces it by about half a cell,
    # more than its evidence adds (see the localize README)
    local: LocalGridConfig = field(default_factory=lambda: LocalGridConfig(frames=1))
    search: SearchConfig = field(default_factory=SearchConfig)
    # a lighter disagreement penalty than a registration from afar: an occupied sample in map free
    # space is penalised by lam, and the front of a sample's range smear lies in the free space
    # that nearer views of the map saw, so lam pushes the local surface away from the rig (a
    # forward bias: office seed 0 frames against their own map, from the true pose, +0.32 cm
    # at lam 0.5, +0.09 cm at 0.25). The search keeps 0.5 (it only has to pick the basin)
    refine: RefineConfig = field(default_factory=lambda: RefineConfig(lam=0.25))

    def validate(self) -> None:
        if not (math.isfinite(self.window_m) and self.window_m >= 0):
            raise ValueError(f"window_m must be >= 0, got {self.window_m!r}")
        if not (math.isfinite(self.window_deg) and 0 <= self.window_deg <= 180):
            raise ValueError(f"window_deg must lie in [0, 180], got {self.window_deg!r}")
        if self.place_with not in ("estimates", "odometry"):
            raise ValueError(
                f"place_with must be 'estimates' or 'odometry', got {self.place_with!r}"
            )
        for name in ("odom_sigma_frac", "odom_sigma_deg_per_m", "odom_floor_m", "odom_floor_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.covariance_scale) and self.covariance_scale > 0):
            raise ValueError(f"covariance_scale must be > 0, got {self.covariance_scale!r}")
        if not (math.isfinite(self.min_sigma_cells) and self.min_sigma_cells >= 0):
            raise ValueError(f"min_sigma_cells must be >= 0, got {self.min_sigma_cells!r}")
        if not self.gate > 0:
            raise ValueError(f"gate must be > 0, got {self.gate!r}")
        if self.max_gated < 0:
            raise ValueError(f"max_gated must be >= 0, got {self.max_gated!r}")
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
    # the filter's (x, y, yaw) covariance after this frame (m^2, rad^2; inf: unknown), and
    # whether the registration was fused (False: not converged, gated out, or no filter)
    track_covariance: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.inf))
    fused: bool = False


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
        initial_covariance=None,
    ):
        if not isinstance(pyramid, MapPyramid):
            raise ValueError(f"pyramid must be a MapPyramid, got {type(pyramid).__name__}")
        if pyramid.empty:
            raise ValueError("the map is empty: it holds no evidence to localize against")
        self.config = config or ContinuousConfig()
        self.config.validate()
        self.pyramid = pyramid
        self.builder = LocalGridBuilder(model, pyramid.cell_size, self.config.local)
        self.initial = None if initial is None else check_rigid(initial, "initial pose")
        self.initial_covariance = _check_cov3(initial_covariance)
        self.track_covariance: np.ndarray | None = None  # (x, y, yaw) of last_estimate
        self.gated = 0  # frames in a row whose registration failed the gate
        self.last_estimate: np.ndarray | None = None
        self.last_odometry: np.ndarray | None = None
        self.history: list[Estimate] = []

    def set_map(self, pyramid: MapPyramid) -> None:
        if pyramid.cell_size != self.pyramid.cell_size:
            raise ValueError(
                f"new map cells are {pyramid.cell_size} m, the local grids use {self.pyramid.cell_size} m"
            )
        self.pyramid = pyramid

    def reset(self, pose=None, covariance=None) -> None:
        """Forget the track and the buffered frames (relocalization); the next frame starts from
        pose (or its odometry), with the (x, y, yaw) covariance given (default: unknown, the first
        registration is taken as it is)."""
        self.initial = None if pose is None else check_rigid(pose, "pose")
        self.initial_covariance = _check_cov3(covariance)
        self.track_covariance = None
        self.gated = 0
        self.last_estimate = None
        self.last_odometry = None
        self.builder.clear()

    def predict(self, T_odom: np.ndarray) -> np.ndarray:
        if self.last_estimate is None:
            return self.initial.copy() if self.initial is not None else T_odom.copy()
        return self.last_estimate @ invert(self.last_odometry) @ T_odom

    def predict_covariance(self, T_odom: np.ndarray) -> np.ndarray | None:
        """The (x, y, yaw) covariance of predict(T_odom): the last one moved along the odometry
        increment, plus the odometry error model over its length (None: unknown)."""
        c = self.config
        if self.last_estimate is None:
            return None if self.initial_covariance is None else self.initial_covariance.copy()
        if self.track_covariance is None:
            return None
        D = invert(self.last_odometry) @ T_odom
        dist = float(np.linalg.norm(D[:3, 3]))
        moved = self.predict(T_odom)[:2, 3] - self.last_estimate[:2, 3]
        F = np.eye(3)
        F[0, 2], F[1, 2] = -moved[1], moved[0]
        st = max(c.odom_sigma_frac * dist, c.odom_floor_m)
        sy = math.radians(max(c.odom_sigma_deg_per_m * dist, c.odom_floor_deg))
        return F @ self.track_covariance @ F.T + np.diag([st * st, st * st, sy * sy])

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
        P_pred = self.predict_covariance(T_odom)
        if c.place_with == "estimates":
            frame = frame.moved(prior @ invert(T_odom))  # odometry world -> map, at the prediction
        self.builder.add(frame)
        _, cloud = self.builder.build()
        reg = None
        pose, score, cov, ok = prior, 0.0, np.full((6, 6), np.inf), False
        P, fused = P_pred, False
        if cloud.n_occupied >= c.min_occupied:
            reg = register(
                self.pyramid, cloud, prior, window_m=c.window_m, window_deg=c.window_deg,
                search=c.search, refine=c.refine,
            )  # fmt: skip
            score = reg.score
            if reg.converged:
                if c.fuse:
                    occ = cloud.occupied_points[:, :2]
                    lever = float(np.sqrt((occ * occ).sum(axis=1).mean()))
                    floor = c.min_sigma_cells * self.pyramid.cell_size
                    restart = self.gated >= c.max_gated
                    out = _fuse(
                        prior, None if restart else P_pred, reg.pose, reg.covariance, c, floor,
                        lever,
                    )  # fmt: skip
                    self.gated = 0 if out is not None else self.gated + 1
                    if out is not None:
                        pose, P = out
                        cov, ok, fused = _with_track(reg.covariance, P), True, True
                else:
                    pose, cov, ok = reg.pose, reg.covariance, True
        if c.place_with == "estimates":
            self.builder.frames[-1] = frame.moved(pose @ invert(prior))
        self.last_estimate = pose
        self.last_odometry = T_odom
        self.track_covariance = P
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
            track_covariance=np.full((3, 3), np.inf) if P is None else P.copy(),
            fused=fused,
        )
        self.history.append(est)
        return est


def _check_cov3(C) -> np.ndarray | None:
    if C is None:
        return None
    a = np.asarray(C, dtype=np.float64)
    if a.shape != (3, 3) or not np.isfinite(a).all() or not np.allclose(a, a.T):
        raise ValueError("an (x, y, yaw) covariance must be a finite symmetric 3 x 3 array")
    if np.linalg.eigvalsh(a).min() <= 0:
        raise ValueError("an (x, y, yaw) covariance must be positive definite")
    return a.copy()


_TRACK = [0, 1, 5]  # x, y in world axes; yaw about the rig's z (level rig: world z)


def _with_track(cov6: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The registration's 6 x 6 covariance with its (x, y, yaw) block replaced by the filter's
    (and that block's correlation with z, roll and pitch dropped)."""
    out = np.array(cov6, dtype=np.float64)
    out[_TRACK, :] = 0.0
    out[:, _TRACK] = 0.0
    out[np.ix_(_TRACK, _TRACK)] = P
    return out


def _fuse(prior, P_pred, T_reg, cov_reg, c: ContinuousConfig, floor_m: float, lever_m: float):
    """The registration fused with the prediction on (x, y, yaw): (pose, covariance), or None when
    the innovation fails the gate. An unknown prediction (P_pred None) takes the registration. The
    registration's standard deviations are at least floor_m in x and y and floor_m / lever_m in
    yaw."""
    R = c.covariance_scale * cov_reg[np.ix_(_TRACK, _TRACK)]
    R = (R + R.T) / 2
    if not (np.isfinite(R).all() and np.linalg.eigvalsh(R).min() > 0):
        return None
    floor = np.array([floor_m, floor_m, floor_m / max(lever_m, 1e-6)]) ** 2
    R += np.diag(np.maximum(floor - np.diag(R), 0.0))
    if P_pred is None:
        return T_reg, R
    dyaw = (yaw_of(T_reg) - yaw_of(prior) + math.pi) % (2 * math.pi) - math.pi
    innov = np.array([T_reg[0, 3] - prior[0, 3], T_reg[1, 3] - prior[1, 3], dyaw])
    S = P_pred + R
    if float(innov @ np.linalg.solve(S, innov)) > c.gate:
        return None
    K = P_pred @ np.linalg.inv(S)
    corr = K @ innov
    pose = T_reg.copy()
    pose[:3, :3] = rot_z(float(corr[2] - dyaw)) @ T_reg[:3, :3]
    pose[0, 3] = prior[0, 3] + corr[0]
    pose[1, 3] = prior[1, 3] + corr[1]
    P = (np.eye(3) - K) @ P_pred
    return pose, (P + P.T) / 2
