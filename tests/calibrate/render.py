"""Planar targets (chessboards, circle grids) rendered through any CameraModel at a pose: the
exact views the OpenCV-target tests calibrate from."""

from __future__ import annotations

import cv2
import numpy as np

from stereogrid.calibrate.standard import Target
from stereogrid.geometry import CameraModel

PX = 40  # canvas pixels per target unit


def canvas(target: Target, margin: float = 1.5) -> tuple[np.ndarray, float]:
    """The target drawn on a white canvas; returns (canvas, origin offset in units)."""
    cols, rows, s = target.cols, target.rows, target.spacing
    if target.kind == "chessboard":
        w, h = (cols + 1) * s + 2 * margin, (rows + 1) * s + 2 * margin
    elif target.kind == "circle_grid":
        w, h = (cols - 1) * s + 2 * margin, (rows - 1) * s + 2 * margin
    else:
        w, h = (2 * cols - 1) * s + 2 * margin, (rows - 1) * s + 2 * margin
    img = np.full((int(h * PX), int(w * PX)), 235, np.uint8)
    if target.kind == "chessboard":
        # inner corner (0, 0) sits at (margin + s, margin + s)
        for r in range(rows + 1):
            for c in range(cols + 1):
                if (r + c) % 2 == 0:
                    x0, y0 = (margin + c * s) * PX, (margin + r * s) * PX
                    cv2.rectangle(
                        img,
                        (round(x0), round(y0)),
                        (round(x0 + s * PX) - 1, round(y0 + s * PX) - 1),
                        20,
                        -1,
                    )
        origin = margin + s
    else:
        for p in target.object_points():
            cx, cy = (margin + p[0]) * PX, (margin + p[1]) * PX
            cv2.circle(
                img,
                (round(cx * 16), round(cy * 16)),
                round(0.3 * s * PX * 16),
                20,
                -1,
                cv2.LINE_AA,
                4,
            )
        origin = margin
    return img, origin


_RAYS: dict = {}


def render(camera: CameraModel, target: Target, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The view of the target plane (target frame: x right, y down, z into the plane) whose pose
    in the camera frame is (R, t); inner corner / first circle at the target origin."""
    img, origin = canvas(target)
    if camera not in _RAYS:
        _RAYS[camera] = camera.pixel_rays()
    rays, ok = _RAYS[camera]
    d = rays.reshape(-1, 3) @ R  # R^T d
    o = -R.T @ t
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = -o[2] / d[:, 2]
    P = d * lam[:, None] + o
    good = ok.reshape(-1) & (lam > 0)
    mx = (
        np.where(good, (P[:, 0] + origin) * PX - 0.5, -1)
        .astype(np.float32)
        .reshape(camera.height, camera.width)
    )
    my = (
        np.where(good, (P[:, 1] + origin) * PX - 0.5, -1)
        .astype(np.float32)
        .reshape(camera.height, camera.width)
    )
    # a little blur on the canvas stands in for the optics
    src = cv2.GaussianBlur(img, (0, 0), 0.8 * PX / 20)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=235)
    return out


def poses(n: int, distance: float, seed: int = 0, spread: float = 0.35, centre=(4.0, 2.5)):
    """n varied target poses in front of a camera (target centre near the optical axis)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        rv = rng.uniform(-spread, spread, 3) * np.array([1, 1, 0.3])
        R, _ = cv2.Rodrigues(rv)
        c = np.array([*centre, 0.0])
        t = (
            np.array(
                [rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.6), distance * rng.uniform(0.9, 1.2)]
            )
            - R @ c
        )
        out.append((R, t))
    return out
