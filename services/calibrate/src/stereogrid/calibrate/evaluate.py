"""Accuracy of calibrations against ground truth (synthetic spot targets) and against real data
(row alignment of rectified real pairs). Pure: numpy, OpenCV and the other core modules."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from stereogrid.calibrate import flatfish
from stereogrid.calibrate.calibration import Calibration
from stereogrid.calibrate.maps import rectification_maps
from stereogrid.calibrate.spots import catalogue
from stereogrid.camera.targets import SpotTarget, render_spot_target, render_spot_target_pair
from stereogrid.geometry import CameraModel, fisheye

SIM_LENSES = ((30.0, 30.0), (60.0, 60.0), (90.0, 90.0), (120.0, 100.0))  # (lens, rectified) hfov


@dataclass
class SimResult:
    lens_hfov_deg: float
    rect_hfov_deg: float
    oa_err_px: float
    radial_rms_px: float  # scatter of pixel radius about the polynomial at the optimum
    random_centre_rms_px: float  # the same scatter about the centre spot (the report's C plot)
    model_rms_px: float  # model against the true spot images
    rect_rms_px: float  # rectified spots against the ideal grid
    fov_err_deg: float
    spots: int
    seconds: float


def true_points(truth: SpotTarget) -> np.ndarray:
    """Camera-frame 3D positions of the target's spot centres."""
    pts = np.concatenate(
        [truth.spot_coords * truth.spacing_m, np.zeros((len(truth.spot_coords), 1))], axis=1
    )
    return (truth.T_cam_target[:3, :3] @ pts.T).T + truth.T_cam_target[:3, 3]


def ideal_grid(ff: flatfish.FlatfishCamera, coords: np.ndarray) -> np.ndarray:
    """Where spot coordinates belong in the rectified image of a camera looking perpendicular at
    the pattern through its aim point: a square grid, rows along the pixel rows."""
    rect = ff.rectified
    k = rect.fx * ff.spacing_m / ff.distance_m
    return np.stack(
        [rect.cx + k * (coords[:, 0] - ff.aim[0]), rect.cy + k * (coords[:, 1] - ff.aim[1])], axis=1
    )


def rectified_grid_residuals(
    rect_image: np.ndarray,
    ff: flatfish.FlatfishCamera,
    coords: np.ndarray,
    truth: SpotTarget | None = None,
):
    """Spots found in a rectified target image matched to their ideal places: (ideal (M, 2),
    found (M, 2), spot coordinates (M, 2)). Ideal: the square grid of a perpendicular view through
    the aim point; with `truth`, the true spot centres seen by the rectified pinhole (for patterns
    that are not perpendicular, whose rectified image is a perspective grid)."""
    cat, _ = catalogue(rect_image, ff_params_for_rectified(ff))
    if truth is None:
        ideal = ideal_grid(ff, coords)
    else:
        ideal, ok = ff.rectified.project(true_points(truth) @ ff.R_rect.T)
        ideal = np.where(ok[:, None], ideal, -1e6)
    spacing_px = ff.rectified.fx * ff.spacing_m / ff.distance_m
    tree = cKDTree(cat.xy)
    d, idx = tree.query(ideal, k=1)
    ok = d < 0.3 * spacing_px
    return ideal[ok], cat.xy[idx[ok]], coords[ok]


def ff_params_for_rectified(ff: flatfish.FlatfishCamera):
    from stereogrid.calibrate.spots import SpotParams

    spacing_px = ff.rectified.fx * ff.spacing_m / ff.distance_m
    return SpotParams(r_min=max(1.5, 0.1 * spacing_px), r_max=max(3.0, 0.45 * spacing_px))


def true_fov_deg(ff: flatfish.FlatfishCamera, truth_camera: CameraModel) -> float:
    """The angle, through the true lens, between the rays of the rectified centre row's two ends."""
    rect = ff.rectified
    uv = np.array([[-0.5, rect.cy], [rect.width - 0.5, rect.cy]])
    rays, _ = rect.unproject(uv)
    raw = rays @ ff.R_rect  # R^T r
    px, ok = ff.model.project(raw)
    if not ok.all():
        return float("nan")
    true_rays, ok = truth_camera.unproject(px)
    if not ok.all():
        return float("nan")
    return math.degrees(math.acos(float(np.clip(true_rays[0] @ true_rays[1], -1, 1))))


def sim_camera(
    lens_hfov: float,
    rect_hfov: float,
    *,
    noise_sigma: float = 1.0,
    roll_rad: float = 0.02,
    aim: tuple[float, float] = (0.3, -0.2),
    distance_m: float = 2.0,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    params: flatfish.FlatfishParams | None = None,
):
    """Render a spot target through a known fish-eye, calibrate it, and score the result."""
    import time

    cam = fisheye(size[0], size[1], lens_hfov)
    img, truth = render_spot_target(
        cam, distance_m, roll_rad=roll_rad, aim=aim, noise_sigma=noise_sigma, seed=seed
    )
    t0 = time.perf_counter()
    ff = flatfish.calibrate_camera(
        img,
        distance_m=distance_m,
        spacing_m=truth.spacing_m,
        hfov_deg=rect_hfov,
        aim=aim,
        params=params,
    )
    seconds = time.perf_counter() - t0
    return score_camera(ff, img, truth, lens_hfov, rect_hfov, seconds), ff, img, truth


def score_camera(
    ff, img, truth: SpotTarget, lens_hfov, rect_hfov, seconds, truth_grid=False
) -> SimResult:
    cam = truth.camera
    oa = math.hypot(ff.fit.axis[0] - cam.cx, ff.fit.axis[1] - cam.cy)
    pred, okp = ff.model.project(true_points(truth))
    ok = okp & np.isfinite(truth.spot_px[:, 0])
    model_rms = float(np.sqrt(np.mean(np.sum((pred[ok] - truth.spot_px[ok]) ** 2, axis=1))))
    cal = flatfish.camera_calibration(ff)
    maps = rectification_maps(cal)
    rect, _ = maps.remap(img, img)
    ideal, found, _ = rectified_grid_residuals(
        rect, ff, truth.spot_coords, truth if truth_grid else None
    )
    rect_rms = (
        float(np.sqrt(np.mean(np.sum((ideal - found) ** 2, axis=1))))
        if len(ideal)
        else float("nan")
    )
    fov = true_fov_deg(ff, cam)
    return SimResult(
        lens_hfov,
        rect_hfov,
        oa,
        ff.fit.scatter_rms_px,
        ff.random_scatter[2],
        model_rms,
        rect_rms,
        abs(fov - rect_hfov),
        len(ff.grid.px),
        seconds,
    )


def sim_stereo(
    lens_hfov: float = 90.0,
    rect_hfov: float = 90.0,
    baseline_m: float = 0.12,
    distance_m: float = 2.0,
    roll_rad: float = 0.015,
    seed: int = 0,
) -> tuple[float, float, Calibration]:
    """A flatfish rig from a rendered pair: (rms dy of matched rectified spots, baseline error m,
    the calibration)."""
    cam = fisheye(640, 480, lens_hfov)
    aim = (0.2, 0.1)
    img_l, img_r, tl, tr = render_spot_target_pair(
        cam, cam, baseline_m, distance_m, roll_rad=roll_rad, aim=aim, seed=seed
    )
    cal, L, R = flatfish.calibrate_rig(
        img_l,
        img_r,
        distance_m=distance_m,
        spacing_m=tl.spacing_m,
        hfov_deg=rect_hfov,
        aim_left=tl.aim,
        aim_right=tr.aim,
    )
    rl, rr = rectification_maps(cal).remap(img_l, img_r)
    _il, fl, cl = rectified_grid_residuals(rl, L, tl.spot_coords)
    _ir, fr, cr = rectified_grid_residuals(rr, R, tr.spot_coords)
    common = {tuple(c): i for i, c in enumerate(cl)}
    dys = [fl[common[tuple(c)], 1] - fr[j, 1] for j, c in enumerate(cr) if tuple(c) in common]
    dy = float(np.sqrt(np.mean(np.square(dys)))) if dys else float("nan")
    return dy, abs(cal.rig.baseline_m - baseline_m), cal


# ------------------------------------------------------------------------------ real pairs


def matched_dy(left: np.ndarray, right: np.ndarray, max_dy: float = 30.0, valid=None) -> np.ndarray:
    """|dy| of SIFT matches (ratio test, mutual) between two images; pairs with |dy| > max_dy or
    non-positive disparity are dropped as mismatches."""
    sift = cv2.SIFT_create(nfeatures=3000)
    ml = None if valid is None else valid[0].astype(np.uint8) * 255
    mr = None if valid is None else valid[1].astype(np.uint8) * 255
    kl, dl = sift.detectAndCompute(left, ml)
    kr, dr = sift.detectAndCompute(right, mr)
    if dl is None or dr is None or len(kl) < 2 or len(kr) < 2:
        return np.zeros(0)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(dl, dr, k=2)
    back = {m.queryIdx: m.trainIdx for m in bf.match(dr, dl)}
    dy = []
    for pair in fwd:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance > 0.75 * n.distance or back.get(m.trainIdx) != m.queryIdx:
            continue
        pl, pr = kl[m.queryIdx].pt, kr[m.trainIdx].pt
        d = pl[1] - pr[1]
        if abs(d) <= max_dy and pl[0] - pr[0] > -1.0:
            dy.append(abs(d))
    return np.array(dy)


def render_tilted_spot_target(
    camera: CameraModel,
    distance_m: float,
    *,
    tilt_deg: tuple[float, float] = (0.0, 0.0),
    roll_rad: float = 0.0,
    aim: tuple[float, float] = (0.0, 0.0),
    spacings: int = 25,
    diameter_ratio: float = 0.5,
    supersample: int = 2,
    noise_sigma: float = 1.0,
    seed: int = 0,
) -> tuple[np.ndarray, SpotTarget]:
    """A flatfish pattern whose plane is turned by tilt_deg (about the camera x then y axes, at the
    point `aim` where the optical axis meets it, distance_m away): the set-up error the report's
    first-order corrections face. Same truth fields as camera.targets.render_spot_target."""
    from stereogrid import geometry
    from stereogrid.camera.targets import spot_coordinates, spot_truth

    coords = spot_coordinates(spacings)
    hf = camera.hfov_deg if math.isfinite(camera.hfov_deg) else 90.0
    s = 1.1 * 2 * distance_m * math.tan(math.radians(min(hf, 150.0)) / 2) / spacings
    radius = 0.5 * diameter_ratio * s
    ax, ay = (math.radians(v) for v in tilt_deg)
    R = geometry.rot_y(ay) @ geometry.rot_x(ax) @ geometry.rot_z(roll_rad)  # target axes in camera
    t = np.array([0, 0, distance_m]) - R @ np.array([aim[0] * s, aim[1] * s, 0.0])
    T_cam_target = geometry.transform(R, t)
    H, W = camera.height, camera.width
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    u0, v0 = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    acc = np.zeros((H, W))
    o = -R.T @ t
    half = spacings / 2.0 * s
    for dv in offs:
        for du in offs:
            rays, ok = camera.unproject(np.stack([(u0 + du).ravel(), (v0 + dv).ravel()], axis=1))
            d = rays @ R  # R^T r
            with np.errstate(invalid="ignore", divide="ignore"):
                lam = -o[2] / d[:, 2]
            P = d * lam[:, None] + o
            X, Y = P[:, 0], P[:, 1]
            ok &= lam > 0
            gx, gy = np.floor(X / s) + 0.5, np.floor(Y / s) + 0.5
            inside = (np.abs(gx) * s <= half) & (np.abs(gy) * s <= half)
            spot = ((np.hypot(X - gx * s, Y - gy * s) <= radius) & inside) | (
                np.hypot(X, Y) <= radius
            )
            acc += np.where(ok, np.where(spot, 40.0, 210.0), 0.0).reshape(H, W)
    img = acc / supersample**2
    if noise_sigma > 0:
        img = img + np.random.default_rng(seed).normal(0, noise_sigma, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    truth = spot_truth(
        camera, coords, spacings, s, 2 * radius, distance_m, aim, roll_rad, T_cam_target
    )
    return img, truth
