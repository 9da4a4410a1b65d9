"""Default rectification of a raw rig (pure numpy + OpenCV remap): rotations that make the two
cameras parallel with the baseline along x, a common pinhole model, and lookup maps.

The calibrate service refines this; sources use it to describe a raw rig's rectified geometry.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereogrid.camera.lens import CameraModel
from stereogrid.camera.rig import StereoPair, StereoRig


def stereo_rectification(
    left: CameraModel, right: CameraModel, T_left_right: np.ndarray, hfov_deg: float | None = None
):
    """(R_rect_left, R_rect_right, rectified pinhole model, baseline_m) for two raw cameras, with
    T_left_right the right camera's pose in the left camera frame."""
    T = np.asarray(T_left_right, dtype=np.float64)
    c = T[:3, 3]
    baseline = float(np.linalg.norm(c))
    if baseline <= 0:
        raise ValueError("the two cameras are at the same place (zero baseline)")
    e1 = c / baseline
    z_mean = np.array([0.0, 0.0, 1.0]) + T[:3, 2]
    e2 = np.cross(z_mean, e1)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    R1 = np.stack([e1, e2, e3])  # p_rect = R1 p_left
    R2 = R1 @ T[:3, :3]  # p_rect = R2 p_right
    w, h = left.width, left.height
    if hfov_deg is None:
        if left.model in ("pinhole", "radtan"):
            f = min(left.fx, right.fx)
        else:
            hf = min(left.hfov_deg, right.hfov_deg)
            hfov = min(0.8 * hf, 100.0) if math.isfinite(hf) else 90.0
            f = (w / 2.0) / math.tan(math.radians(hfov) / 2.0)
    else:
        f = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    rect = CameraModel(w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0)
    return R1, R2, rect, baseline


def rectify_maps(rig: StereoRig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cv2.remap maps (left x, left y, right x, right y), float32 rig.height × rig.width; -1 where
    a rectified pixel has no source pixel."""
    if rig.rectified:
        raise ValueError("rig is already rectified")
    out = []
    for model, R, which in (
        (rig.left_model, rig.R_rect_left, "left"),
        (rig.right_model, rig.R_rect_right, "right"),
    ):
        cam = rig.rectified_camera(which)
        rays, _ = cam.pixel_rays()
        raw = rays.reshape(-1, 3) @ np.asarray(R)  # R^T r for each row r
        uv, ok = model.project(raw)
        uv = np.where(ok[:, None], uv, -1.0)
        inside = (
            (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= model.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= model.height - 0.5)
        )
        uv[~inside] = -1.0
        out.append(uv[:, 0].reshape(cam.height, cam.width).astype(np.float32))
        out.append(uv[:, 1].reshape(cam.height, cam.width).astype(np.float32))
    return tuple(out)


def rectify_pair(rig: StereoRig, pair: StereoPair, maps=None) -> tuple[np.ndarray, np.ndarray]:
    """The pair's images remapped into the rig's rectified geometry (bilinear, 0 outside)."""
    if rig.rectified:
        return pair.left, pair.right
    lx, ly, rx, ry = maps if maps is not None else rectify_maps(rig)
    left = cv2.remap(
        pair.left, lx, ly, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    right = cv2.remap(
        pair.right, rx, ry, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    return left, right
