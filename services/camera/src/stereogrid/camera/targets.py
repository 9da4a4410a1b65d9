"""flatfish calibration targets: a square array of dark spots on a light background (15 to 35
spacings wide, spacing about twice the spot diameter) plus the half-offset centre spot, seen
perpendicular at a known distance through a known lens. Returns the image and the truth (the lens
parameters and every spot's true pixel position) that calibration must recover.

Spot coordinates follow the report: the centre spot is [0, 0], its lower-right neighbour of the
array [0.5, 0.5], the one below that [0.5, 1.5] (x right, y down, in spacings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid import geometry
from stereogrid.geometry import CameraModel


@dataclass
class SpotTarget:
    camera: CameraModel  # the true lens (its parameters are what calibration recovers)
    distance_m: float  # lens to pattern, along the optical axis
    spacing_m: float
    diameter_m: float
    spacings: int  # pattern width in spacings
    aim: tuple[float, float]  # where the optical axis meets the pattern, in spacings
    roll_rad: float  # rotation of the pattern about the optical axis
    T_cam_target: np.ndarray  # target frame (x right, y down, z away) in the camera frame
    spot_coords: np.ndarray  # (N, 2) spot coordinates in spacings (centre spot first)
    spot_px: np.ndarray  # (N, 2) true image positions of the spot centres (NaN: not imaged)


def spot_coordinates(spacings: int) -> np.ndarray:
    """(N, 2) coordinates of every spot, the centre spot first."""
    if not 15 <= spacings <= 35:
        raise ValueError(f"a flatfish pattern is 15 to 35 spacings wide, got {spacings}")
    half = spacings / 2.0
    ks = np.arange(-math.floor(half), math.ceil(half)) + 0.5
    ks = ks[np.abs(ks) <= half]
    gx, gy = np.meshgrid(ks, ks)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return np.concatenate([np.zeros((1, 2)), grid])


def render_spot_target(
    camera: CameraModel,
    distance_m: float = 1.0,
    *,
    spacings: int = 25,
    spacing_m: float | None = None,
    diameter_ratio: float = 0.5,
    aim: tuple[float, float] = (0.0, 0.0),
    roll_rad: float = 0.0,
    supersample: int = 3,
    dark: float = 40.0,
    light: float = 210.0,
    noise_sigma: float = 1.0,
    vignetting: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, SpotTarget]:
    """The uint8 image of a spot pattern through `camera`, and its truth.

    The pattern is perpendicular to the optical axis at distance_m; spacing_m defaults to the
    value that makes the pattern fill the field of view (110 % of its width at that distance).
    """
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"target distance must be positive, got {distance_m}")
    if not 0.1 <= diameter_ratio <= 0.9:
        raise ValueError(f"spot diameter / spacing must be 0.1..0.9, got {diameter_ratio}")
    if supersample < 1:
        raise ValueError("supersample must be at least 1")
    coords = spot_coordinates(spacings)
    if spacing_m is None:
        hf = camera.hfov_deg if math.isfinite(camera.hfov_deg) else 90.0
        width = 2 * distance_m * math.tan(math.radians(min(hf, 150.0)) / 2)
        spacing_m = 1.1 * width / spacings
    s = float(spacing_m)
    radius = 0.5 * diameter_ratio * s
    half_extent = spacings / 2.0 * s
    c, sn = math.cos(roll_rad), math.sin(roll_rad)
    # target frame in camera frame: target (X, Y) → camera (R(X - aim)), z = distance
    Rz = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
    t_aim = Rz @ np.array([-aim[0] * s, -aim[1] * s, 0.0]) + np.array([0, 0, distance_m])
    T_cam_target = geometry.transform(Rz, t_aim)

    H, W = camera.height, camera.width
    n = supersample
    offs = (np.arange(n) + 0.5) / n - 0.5
    acc = np.zeros((H, W), dtype=np.float64)
    u0, v0 = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    valid = np.zeros((H, W), dtype=bool)
    for dv in offs:
        for du in offs:
            rays, ok = camera.unproject(np.stack([(u0 + du).ravel(), (v0 + dv).ravel()], axis=1))
            with np.errstate(invalid="ignore", divide="ignore"):
                scale = distance_m / rays[:, 2]
            P = rays * scale[:, None] - t_aim  # camera frame relative to the target origin
            XY = P @ Rz  # into target axes (R^T p)
            X, Y = XY[:, 0], XY[:, 1]
            ok &= rays[:, 2] > 1e-6
            gx = np.floor(X / s) + 0.5
            gy = np.floor(Y / s) + 0.5
            in_pattern = (np.abs(gx) * s <= half_extent) & (np.abs(gy) * s <= half_extent)
            d_grid = np.hypot(X - gx * s, Y - gy * s)
            d_centre = np.hypot(X, Y)
            spot = ((d_grid <= radius) & in_pattern) | (d_centre <= radius)
            val = np.where(spot, dark, light)
            val = np.where(ok, val, 0.0)
            acc += val.reshape(H, W)
            valid |= ok.reshape(H, W)
    img = acc / (n * n)
    if vignetting > 0:
        rays, ok = camera.pixel_rays()
        theta = np.arccos(np.clip(np.nan_to_num(rays[..., 2], nan=1.0), -1, 1))
        img *= 1.0 - vignetting * (theta / max(float(theta.max()), 1e-9)) ** 2
    if noise_sigma > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise_sigma, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    truth = spot_truth(
        camera, coords, spacings, s, 2 * radius, distance_m, aim, roll_rad, T_cam_target
    )
    return img, truth


def spot_truth(
    camera: CameraModel,
    coords: np.ndarray,
    spacings: int,
    spacing_m: float,
    diameter_m: float,
    distance_m: float,
    aim: tuple[float, float],
    roll_rad: float,
    T_cam_target: np.ndarray,
) -> SpotTarget:
    """The truth of a rendered pattern: every spot centre's image position (NaN when unseen)."""
    pts = np.concatenate([coords * spacing_m, np.zeros((len(coords), 1))], axis=1)
    P_cam = (T_cam_target[:3, :3] @ pts.T).T + T_cam_target[:3, 3]
    uv, ok = camera.project(P_cam)
    W, H = camera.width, camera.height
    inside = (
        ok & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
    )
    uv[~inside] = np.nan
    return SpotTarget(
        camera,
        float(distance_m),
        spacing_m,
        diameter_m,
        spacings,
        (float(aim[0]), float(aim[1])),
        float(roll_rad),
        T_cam_target,
        coords,
        uv,
    )


def render_spot_target_pair(
    left: CameraModel, right: CameraModel, baseline_m: float, distance_m: float = 1.0, **kw
) -> tuple[np.ndarray, np.ndarray, SpotTarget, SpotTarget]:
    """The pattern seen by both cameras of a rig: the two aim points are one baseline apart."""
    img_l, truth_l = render_spot_target(left, distance_m, **kw)
    kw_r = dict(kw)
    kw_r["spacing_m"] = truth_l.spacing_m
    aim = kw.get("aim", (0.0, 0.0))
    kw_r["aim"] = (aim[0] + baseline_m / truth_l.spacing_m, aim[1])
    kw_r["seed"] = kw.get("seed", 0) + 1
    img_r, truth_r = render_spot_target(right, distance_m, **kw_r)
    return img_l, img_r, truth_l, truth_r
