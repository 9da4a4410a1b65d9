"""The synthetic world as a source: the office (and its moving-object and fisheye variants) and the
lab, rendered with exact ground truth and the camera effects of a real rig.

Everything random (textures, placement errors, noise, gain/offset) comes from the seed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from stereogrid import geometry
from stereogrid.camera import worlds
from stereogrid.camera.rig import GroundTruth, SourceError, StereoPair
from stereogrid.camera.scene import Scene
from stereogrid.geometry import StereoRig

SCENES = ("office", "lab", "office_moving", "office_fisheye", "floor")


@dataclass(frozen=True)
class SimConfig:
    scene: str = "office"  # office, lab, office_moving, office_fisheye, floor
    # the floor's route (worlds.FLOOR_ROUTES: long, robot1, robot2; "" = long) and its pose step
    route: str = ""
    route_step_m: float = worlds.FLOOR_STEP_M
    seed: int = 0
    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    baseline_m: float = 0.156
    camera_height_m: float | None = None  # None: the scene's (office and floor 1.25, lab 0.75)
    tilt_deg: float | None = None  # None: the scene's (office 14 down, lab 0, floor 8)
    frames: int | None = None  # None: every pose of the scene
    # hand-placement error between the odometry (nominal) pose and the true one
    placement_error_m: float = 0.01
    placement_error_deg: float = 1.0
    # Odometry drift (0 = off): the published pose is dead reckoning from the nominal route, each
    # step's translation off by this fraction of its length in one seeded direction of the rig's
    # xy plane (so the position error grows by that share of the distance travelled) and its
    # heading turned by this many degrees per metre (sign seeded). The truth is unchanged.
    odometry_drift_fraction: float = 0.0
    odometry_drift_deg_per_m: float = 0.0
    # camera effects
    noise_sigma: float = 1.0  # grey levels
    gain_difference: float = 0.04  # right gain = 1 + U(-d, d) relative to the left
    offset_difference: float = 4.0  # right offset = U(-d, d) grey levels
    exposure: float = 300.0  # grey level of radiance 1
    vertical_shift_px: float = 0.0  # right image content this many rows lower (e.g. 0.75)
    fisheye: str = ""  # "", "equidistant" or "polynomial" (office_fisheye defaults to equidistant)
    fisheye_hfov_deg: float = 100.0
    vignetting: float = 0.35  # fisheye brightness fall-off at the image corner
    # anti-aliasing: k × k rays per pixel (odd k; 1 = one ray through the pixel centre). Ground
    # truth stays that of the pixel centre.
    supersample: int = 1
    # the office's floor: "weak" (the default) or "textured" (worlds.CARPETS, camera README)
    carpet: str = "weak"
    frame_period_ns: int = 1_000_000_000
    start_ns: int = 1_600_000_000_000_000_000


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *stream])


def _drifts(cfg: SimConfig) -> bool:
    return cfg.odometry_drift_fraction > 0 or cfg.odometry_drift_deg_per_m > 0


def _distances(poses: list[np.ndarray]) -> np.ndarray:
    """Distance travelled along the route up to each pose (metres; 0 at the first)."""
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in itertools.pairwise(poses)]
    return np.concatenate([[0.0], np.cumsum(steps)])


def _drifted(nominal: list[np.ndarray], cfg: SimConfig) -> list[np.ndarray]:
    """Dead reckoning along the nominal route: every increment, measured in the rig frame it
    starts from, gains frac x its length along a seeded rig-frame direction, and a turn of
    deg_per_m x its length (seeded sign). Integrating increments, not offsetting poses, keeps
    the odometry self-consistent the way a real robot's is: the heading error turns every later
    step."""
    rng = _rng(cfg.seed, 4)
    a = rng.uniform(0.0, 2.0 * math.pi)
    u = np.array([math.cos(a), math.sin(a), 0.0])
    turn = math.radians(cfg.odometry_drift_deg_per_m) * (1.0 if rng.uniform() < 0.5 else -1.0)
    out = [nominal[0].copy()]
    for prev, cur in itertools.pairwise(nominal):
        D = geometry.invert(prev) @ cur
        d = float(np.linalg.norm(D[:3, 3]))
        D[:3, 3] += cfg.odometry_drift_fraction * d * u
        D[:3, :3] = geometry.rot_z(turn * d) @ D[:3, :3]
        out.append(out[-1] @ D)
    return out


class SimSource:
    """A rendered sequence: `rig`, `scene`, `len()`, `[i]` (rendered on demand), iteration."""

    kind = "sim"

    def __init__(self, config: SimConfig | None = None, **overrides):
        cfg = replace(config or SimConfig(), **overrides)
        if cfg.scene not in SCENES:
            raise SourceError(f"sim scene {cfg.scene!r} is unknown (known: {', '.join(SCENES)})")
        if cfg.width < 16 or cfg.height < 16:
            raise SourceError(
                f"sim image size {cfg.width}×{cfg.height} is too small (16 px at least)"
            )
        if cfg.baseline_m <= 0:
            raise SourceError("sim baseline must be positive")
        if cfg.supersample < 1 or cfg.supersample % 2 == 0:
            raise SourceError(f"sim supersample must be an odd number >= 1, got {cfg.supersample}")
        if cfg.carpet not in worlds.CARPETS:
            raise SourceError(
                f"sim carpet {cfg.carpet!r} is unknown (known: {', '.join(worlds.CARPETS)})"
            )
        for name, hi in (("odometry_drift_fraction", 1.0), ("odometry_drift_deg_per_m", 90.0)):
            v = getattr(cfg, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= hi):
                raise SourceError(f"sim {name} must be a finite number in [0, {hi:g}], got {v!r}")
        if cfg.scene == "office_fisheye" and not cfg.fisheye:
            cfg = replace(cfg, fisheye="equidistant")
        if cfg.route and (cfg.scene != "floor" or cfg.route not in worlds.FLOOR_ROUTES):
            known = ", ".join(worlds.FLOOR_ROUTES)
            raise SourceError(
                f"sim route {cfg.route!r} is unknown (the floor scene has routes: {known}; "
                "the other scenes have one route each)"
            )
        if not (isinstance(cfg.route_step_m, (int, float)) and 0.05 <= cfg.route_step_m <= 5):
            raise SourceError(f"sim route_step_m must lie in [0.05, 5] m, got {cfg.route_step_m!r}")
        self.config = cfg
        base = cfg.scene if cfg.scene in ("lab", "floor") else "office"
        self.name = f"sim:{cfg.scene}"
        if base == "lab":
            scene, nominal = worlds.lab(cfg.seed), worlds.lab_poses()
        elif base == "floor":
            scene = worlds.floor(cfg.seed)
            nominal = worlds.floor_route(cfg.route or "long", cfg.seed, cfg.route_step_m)
        else:
            scene, nominal = worlds.office(cfg.seed, cfg.carpet), worlds.office_poses()
        height = (
            cfg.camera_height_m
            if cfg.camera_height_m is not None
            else (0.75 if base == "lab" else 1.25)
        )
        tilt = (
            cfg.tilt_deg if cfg.tilt_deg is not None else {"lab": 0.0, "floor": 8.0}.get(base, 14.0)
        )
        if cfg.frames is not None:
            if cfg.frames < 1:
                raise SourceError("sim frames must be at least 1")
            nominal = [nominal[i % len(nominal)] for i in range(cfg.frames)]
        nominal = [n.copy() for n in nominal]
        for n in nominal:
            n[2, 3] = height
        self.distance_m = _distances(nominal)
        self.poses_odometry = _drifted(nominal, cfg) if _drifts(cfg) else nominal
        rng = _rng(cfg.seed, 1)
        self.poses_truth = []
        for T in nominal:
            r = cfg.placement_error_m * math.sqrt(rng.uniform())
            a = rng.uniform(0, 2 * math.pi)
            dyaw = math.radians(cfg.placement_error_deg) * rng.uniform(-1, 1)
            dpitch, droll = (
                math.radians(cfg.placement_error_deg) * 0.2 * rng.uniform(-1, 1) for _ in range(2)
            )
            E = geometry.transform(
                geometry.rot_z(dyaw) @ geometry.rot_y(dpitch) @ geometry.rot_x(droll),
                (r * math.cos(a), r * math.sin(a), 0.0),
            )
            T_true = geometry.transform(t=T[:3, 3]) @ E @ geometry.transform(T[:3, :3])
            self.poses_truth.append(T_true)
        # the rig
        rect = geometry.pinhole(cfg.width, cfg.height, cfg.hfov_deg)
        T_rig_left = geometry.camera_in_rig(math.radians(tilt))
        rig_id = f"sim_{base}"
        calibration_id = f"sim_{cfg.scene}_{cfg.width}x{cfg.height}_s{cfg.seed}"
        if cfg.fisheye:
            raw = geometry.fisheye(cfg.width, cfg.height, cfg.fisheye_hfov_deg, cfg.fisheye)
            self._left_model = raw
            self._right_model = raw
            self.rig = StereoRig(
                width=cfg.width,
                height=cfg.height,
                fx=rect.fx,
                fy=rect.fy,
                cx=rect.cx,
                cy=rect.cy,
                baseline_m=cfg.baseline_m,
                T_rig_left=T_rig_left,
                rectified=False,
                left_model=raw,
                right_model=raw,
                T_left_right=geometry.transform(t=(cfg.baseline_m, 0, 0)),
                R_rect_left=np.eye(3),
                R_rect_right=np.eye(3),
                vertical_shift_px=0.0,
                rig_id=rig_id,
                calibration_id=calibration_id,
                method="sim_truth",
            )
        else:
            self.rig = StereoRig(
                width=cfg.width,
                height=cfg.height,
                fx=rect.fx,
                fy=rect.fy,
                cx=rect.cx,
                cy=rect.cy,
                baseline_m=cfg.baseline_m,
                T_rig_left=T_rig_left,
                rectified=True,
                vertical_shift_px=cfg.vertical_shift_px,
                rig_id=rig_id,
                calibration_id=calibration_id,
                method="sim_truth",
            )
            self._left_model = self.rig.rectified_camera("left")
            self._right_model = self.rig.rectified_camera("right")
        self._motion = worlds.office_motion(len(nominal)) if cfg.scene == "office_moving" else None
        self._base_scene = scene
        self.scene = scene.with_views(self.rig, self.poses_truth)
        if self._motion is not None:
            # the moving variant's src.scene is the world at the last frame; scene_at(i) gives any frame
            self.scene = self.scene_at(len(nominal) - 1).with_views(self.rig, self.poses_truth)
        # per-camera photometric difference (fixed for the run)
        prng = _rng(cfg.seed, 2)
        self.gain = (1.0, 1.0 + cfg.gain_difference * prng.uniform(-1, 1))
        self.offset = (0.0, cfg.offset_difference * prng.uniform(-1, 1))
        self._vignette = {}

    # ---------------------------------------------------------------- sequence protocol
    def __len__(self) -> int:
        return len(self.poses_odometry)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i: int) -> StereoPair:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} is outside 0..{n - 1}")
        i %= n
        return self.render_pair(i)

    def scene_at(self, i: int) -> Scene:
        """The world at frame i (differs from frame to frame only in the moving variant)."""
        if self._motion is None:
            return self.scene
        return self._base_scene.moved("chair_2", self._motion[i]).with_views(
            self.rig, self.poses_truth
        )

    # ---------------------------------------------------------------- rendering
    def camera_poses(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """True T_world_left, T_world_right of frame i (raw camera frames for a fisheye rig)."""
        T_world_left = self.poses_truth[i] @ self.rig.T_rig_left
        return T_world_left, T_world_left @ geometry.transform(t=(self.rig.baseline_m, 0, 0))

    def render_pair(self, i: int) -> StereoPair:
        cfg = self.config
        scene = self.scene_at(i)
        T_wl, T_wr = self.camera_poses(i)
        zl, rl = self._render(scene, T_wl, self._left_model)
        zr, rr = self._render(scene, T_wr, self._right_model)
        rng = _rng(cfg.seed, 3, i)
        left = self._expose(rl, 0, rng)
        right = self._expose(rr, 1, rng)
        if cfg.fisheye:
            gt = GroundTruth(depth_left=zl, depth_right=zr)
        else:
            fb = np.float32(self.rig.fx * self.rig.baseline_m)
            with np.errstate(divide="ignore", invalid="ignore"):
                gt = GroundTruth(
                    disparity_left=fb / zl, depth_left=zl, disparity_right=fb / zr, depth_right=zr
                )
        return StereoPair(
            index=i,
            stamp_ns=cfg.start_ns + i * cfg.frame_period_ns,
            left=left,
            right=right,
            T_world_rig=self.poses_odometry[i].copy(),
            T_world_rig_truth=self.poses_truth[i].copy(),
            gt=gt,
            name=f"{i:06d}",
        )

    def rectified_truth(self, i: int) -> GroundTruth:
        """Ground truth of frame i in the rig's rectified pinhole geometry (for a fisheye rig: what
        its images show after rectification with R_rect = identity)."""
        scene = self.scene_at(i)
        T_wl, T_wr = self.camera_poses(i)
        zl, _, _ = scene.render(T_wl, self.rig.rectified_camera("left"), shade=False)
        zr, _, _ = scene.render(T_wr, self.rig.rectified_camera("right"), shade=False)
        fb = np.float32(self.rig.fx * self.rig.baseline_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            return GroundTruth(
                disparity_left=fb / zl, depth_left=zl, disparity_right=fb / zr, depth_right=zr
            )

    def _render(
        self, scene: Scene, T_world_cam: np.ndarray, model
    ) -> tuple[np.ndarray, np.ndarray]:
        k = self.config.supersample
        if k == 1:
            z, rad, _ = scene.render(T_world_cam, model)
            return z, rad
        z, rad, _ = scene.render(T_world_cam, model.scaled(k))
        H, W = model.height, model.width
        rad = rad[: H * k, : W * k].reshape(H, k, W, k).mean(axis=(1, 3), dtype=np.float32)
        # the centre sub-ray of each pixel goes through the pixel centre: its depth is the truth
        return np.ascontiguousarray(z[k // 2 :: k, k // 2 :: k][:H, :W]), rad

    def _vignetting(self, which: int) -> np.ndarray | None:
        if not self.config.fisheye or self.config.vignetting <= 0:
            return None
        if which not in self._vignette:
            model = self._left_model if which == 0 else self._right_model
            rays, ok = model.pixel_rays()
            theta = np.arccos(np.clip(np.nan_to_num(rays[..., 2]), -1, 1))
            corner = float(np.nanmax(np.where(ok, theta, np.nan)))
            self._vignette[which] = (1.0 - self.config.vignetting * (theta / corner) ** 2).astype(
                np.float32
            )
        return self._vignette[which]

    def _expose(self, radiance: np.ndarray, which: int, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        img = radiance * np.float32(cfg.exposure * self.gain[which]) + np.float32(
            self.offset[which]
        )
        v = self._vignetting(which)
        if v is not None:
            img = img * v
        if cfg.noise_sigma > 0:
            img = img + rng.normal(0.0, cfg.noise_sigma, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def sim_source(scene: str = "office", seed: int = 0, **options) -> SimSource:
    return SimSource(SimConfig(scene=scene, seed=seed), **options)
